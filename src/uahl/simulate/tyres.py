"""Tyre forces: Pacejka Magic Formula, combined slip and first-order lateral relaxation.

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

import numpy as np

from uahl.simulate.config import TyreParams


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
