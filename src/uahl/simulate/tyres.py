"""Tyre parameters (:class:`TyreParams`) and forces: Pacejka Magic Formula, combined slip and
first-order lateral relaxation.

All functions are elementwise on numpy arrays (any shape; the vehicle model passes
``(4, n_scenarios)``), so one call serves every wheel of every scenario.

- Pure slip: ``F = D sin(C atan(Bx − E (Bx − atan Bx)))`` with ``D = μ F_z`` and
  ``B = K / (C D)``, so that the slope at zero slip is the stiffness ``K`` (facts file).
- Lateral stiffness ``K_y``: the axle's linear cornering stiffness of ``VehicleParams``
  shared by its two tyres, degressive in the load; with both wheels at static load the
  axle's slope is exactly ``C_f`` / ``C_r``, i.e. the linear single-track model.
- Combined slip: MF 5.2-style cosine weights ``G_yκ = cos(atan(B_yκ κ))`` (C = 1) (braking and
  rear-wheel-drive traction reduce the side force) and ``G_xα``, then the resultant is
  clipped to the friction circle ``μ F_z`` so no weighting choice can exceed friction.
- Relaxation: ``α̇ = |v_x| / σ (α_ss − α)``, integrated exactly over one step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from uahl.config import Config, Constraints, Interval, positive


@dataclass(frozen=True)
class TyreParams(Config):
    """Pacejka Magic Formula (pure slip) + cosine combined-slip weights + relaxation.

    Values are typical passenger-car tyre values (facts file: C ≈ 1.3–1.5, relaxation
    length 0.3–0.5 m). The lateral stiffness is not a free parameter: it is the axle's
    linear cornering stiffness of :class:`VehicleParams`, split over the two tyres and
    scaled with the vertical load.
    """

    c_lat: float = 1.4
    """C_y, lateral shape factor (peak-to-sliding ratio sin(C·π/2) ≈ 0.81)."""
    e_lat: float = -0.6
    """E_y, lateral curvature; negative puts the peak at a realistic 6–9° slip angle."""
    c_long: float = 1.65
    """C_x, longitudinal shape factor (Pacejka's typical value)."""
    e_long: float = -0.5
    """E_x, longitudinal curvature (peak near 10–12 % slip)."""
    long_stiffness_per_load: float = 16.0
    """K_x / F_z: longitudinal slip stiffness per unit load, 1 (≈ 15–20 for car tyres)."""
    load_sensitivity_mu: float = 0.08
    """Relative drop of μ per unit relative load increase (μ falls slightly with F_z)."""
    load_sensitivity_stiffness: float = 0.2
    """Degressive cornering stiffness: K_y = C_α f (1 − ε (f − 1)), f = F_z / F_z0."""
    combined_b_lat: float = 10.0
    """B of G_yκ = cos(C atan(B κ)): 10 halves F_y near 17 % slip."""
    combined_b_long: float = 10.0
    """B of G_xα = cos(C atan(B α))."""
    relaxation_length: float = 0.4
    """σ, m: first-order lateral relaxation α̇ = |v|/σ (α_ss − α)."""
    rolling_resistance: float = 0.012
    """f_r, rolling resistance torque f_r F_z R."""

    _constraints: ClassVar[Constraints] = {
        **{name: [positive()] for name in (
            "c_lat", "c_long", "long_stiffness_per_load", "combined_b_lat", "combined_b_long",
            "relaxation_length")},
        "e_lat": [Interval(float, -2.0, 1.0, closed="neither")],
        "e_long": [Interval(float, -2.0, 1.0, closed="neither")],
        "load_sensitivity_mu": [Interval(float, 0.0, 1.0, closed="both")],
        "load_sensitivity_stiffness": [Interval(float, 0.0, 1.0, closed="both")],
        "rolling_resistance": [Interval(float, 0.0, 0.1, closed="both")],
    }


def magic_formula(slip: np.ndarray, stiffness: np.ndarray, peak: np.ndarray,
                  c: float | np.ndarray, e: float | np.ndarray) -> np.ndarray:
    """Pure-slip Magic Formula force for slip (rad or 1), slope ``stiffness`` at 0."""
    b = stiffness / (c * np.maximum(peak, 1e-6))
    bx = b * slip
    return peak * np.sin(c * np.arctan(bx - e * (bx - np.arctan(bx))))


def effective_friction(mu: np.ndarray, fz: np.ndarray, fz0: np.ndarray,
                       tyre: TyreParams) -> np.ndarray:
    """Load-sensitive friction coefficient μ (1 − ε_μ (F_z − F_z0)/F_z0)."""
    return mu * (1.0 - tyre.load_sensitivity_mu * (fz - fz0) / fz0)


def cornering_stiffness(c_alpha0: np.ndarray, fz: np.ndarray, fz0: np.ndarray,
                        tyre: TyreParams) -> np.ndarray:
    """Degressive K_y(F_z) = C_α0 f (1 − ε (f − 1)), f = F_z/F_z0 (slope 1 − ε at f = 1)."""
    f = fz / fz0
    return c_alpha0 * np.maximum(f * (1.0 - tyre.load_sensitivity_stiffness * (f - 1.0)), 0.0)


def combined_forces(
    alpha: np.ndarray,
    kappa: np.ndarray,
    fz: np.ndarray,
    mu: np.ndarray,
    c_alpha0: np.ndarray,
    fz0: np.ndarray,
    tyre: TyreParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Longitudinal and lateral tyre force (wheel frame, N) and the peak force μF_z.

    ``alpha`` is the (relaxed) slip angle, positive giving a positive (leftward) force;
    ``kappa`` the longitudinal slip (ωR − v)/v.
    """
    peak = effective_friction(mu, fz, fz0, tyre) * fz
    k_y = cornering_stiffness(c_alpha0, fz, fz0, tyre)
    fy0 = magic_formula(alpha, k_y, peak, tyre.c_lat, tyre.e_lat)
    fx0 = magic_formula(kappa, tyre.long_stiffness_per_load * fz, peak,
                        tyre.c_long, tyre.e_long)
    # cos(atan(x)) = 1/sqrt(1 + x²): the same weight without two transcendental calls.
    bk = tyre.combined_b_lat * kappa
    ba = tyre.combined_b_long * alpha
    fy = fy0 / np.sqrt(1.0 + bk * bk)
    fx = fx0 / np.sqrt(1.0 + ba * ba)
    # Friction circle: the weights above are empirical; the resultant may never exceed μF_z.
    scale = np.minimum(1.0, peak / np.maximum(np.sqrt(fx * fx + fy * fy), 1e-9))
    return fx * scale, fy * scale, peak


def relax(alpha: np.ndarray, alpha_ss: np.ndarray, speed: np.ndarray, dt: float,
          relaxation_length: float) -> np.ndarray:
    """One exact step of α̇ = |v|/σ (α_ss − α) with α_ss held over the step."""
    return alpha_ss + (alpha - alpha_ss) * np.exp(-np.abs(speed) * dt / relaxation_length)
