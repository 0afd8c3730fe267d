"""VMM-2's rough sideslip measurement β̃ (the first entry of z = [β̃, ψ̇_obd], Eq. 7).

Variants (:data:`MEASUREMENTS`):

* ``"paper"`` — Eq. 6 exactly as printed: v_x = mean of the four wheel speeds,
  v_y = (v_fr − v_fl + v_rr − v_rl)/2, β̃ = atan(v_y / v_x) (β̃ = 0 when v_x ≤ 0.1 m/s,
  where the quotient is undefined). This difference is ψ̇·track, not a lateral velocity
  (docs/physics.md, "Eq. 6 as printed"), so β̃ is a scaled curvature; its noise variance
  R_ββ is correspondingly large.
* ``"paper_fitted"`` — Eq. 6 with a gain and an offset fitted on the training split,
  β̃ = g·atan(v_y/v_x) + b (:func:`fit_paper_gain`): the same signal on β's scale.
* ``"steady_state"`` — the single-track steady-state pseudo-measurement
  β_ss = l_r·ψ̇/v − m·l_f·a_y/(l·C_r) (rear slip angle from the rear axle force
  m·l_f·a_y/l), and the kinematic β (Eq. 4) below ``v_min``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from uahl.physics.params import VehicleParams
from uahl.physics.vmm1 import ackermann_angle, vehicle_speed
from uahl.signals import (
    I_LAT_ACC,
    I_STEERING,
    I_WHEEL_FL,
    I_WHEEL_FR,
    I_WHEEL_RL,
    I_WHEEL_RR,
    I_YAW_RATE,
)

Measurement = Literal["paper", "steady_state", "paper_fitted"]
MEASUREMENTS: tuple[str, ...] = ("paper", "steady_state", "paper_fitted")
VX_MIN_PAPER = 0.1  # m/s; below it atan(v_y/v_x) of Eq. 6 is undefined → β̃ = 0


def rough_beta_paper(inputs: np.ndarray) -> np.ndarray:
    """β̃ of Eq. 6 exactly as printed (rad), for inputs (..., 9)."""
    x = np.asarray(inputs, dtype=np.float64)
    vx = 0.25 * (x[..., I_WHEEL_FL] + x[..., I_WHEEL_FR] + x[..., I_WHEEL_RL] + x[..., I_WHEEL_RR])
    vy = 0.5 * (x[..., I_WHEEL_FR] - x[..., I_WHEEL_FL] + x[..., I_WHEEL_RR] - x[..., I_WHEEL_RL])
    ok = vx > VX_MIN_PAPER
    return np.where(ok, np.arctan(vy / np.where(ok, vx, 1.0)), 0.0)


def rough_beta_steady_state(
    inputs: np.ndarray, params: VehicleParams, v_min: float = 2.0
) -> np.ndarray:
    """β_ss = l_r·ψ̇/v − m·l_f·a_y/(l·C_r) (rad); the kinematic β (Eq. 4) below ``v_min``."""
    x = np.asarray(inputs, dtype=np.float64)
    v = vehicle_speed(x)
    slow = np.flatnonzero(v < v_min)
    v.flat[slow] = 1.0
    beta = params.lr * x[..., I_YAW_RATE] / v
    beta -= (params.mass * params.lf / (params.wheelbase * params.cornering_stiffness_rear)) * x[
        ..., I_LAT_ACC
    ]
    if slow.size:
        theta = ackermann_angle(x[..., I_STEERING].flat[slow], params)
        beta.flat[slow] = np.arctan(params.lr / params.wheelbase * np.tan(theta))
    return beta


def rough_beta(
    inputs: np.ndarray,
    params: VehicleParams,
    measurement: Measurement,
    v_min: float,
    gain: float = 1.0,
    offset: float = 0.0,
):
    """β̃ of the named variant (rad); ``gain``, ``offset`` are those of ``"paper_fitted"``."""
    if measurement == "paper":
        return rough_beta_paper(inputs)
    if measurement == "paper_fitted":
        return gain * rough_beta_paper(inputs) + offset
    return rough_beta_steady_state(inputs, params, v_min)


def fit_paper_gain(inputs: np.ndarray, beta: np.ndarray, use: np.ndarray) -> tuple[float, float]:
    """(g, b) of β ≈ g·β̃_paper + b by least squares on the samples ``use`` (training split).

    Eq. 6's β̃ is a scaled curvature (docs/physics.md, "Eq. 6 as printed"); the fit puts it
    on β's scale. Fewer than 10 usable samples or no spread in β̃: (1, 0), Eq. 6 itself.
    """
    x = rough_beta_paper(inputs)[use]
    y = np.asarray(beta, dtype=np.float64)[use]
    if x.size < 10 or np.std(x) == 0.0:
        return 1.0, 0.0
    g, b = np.polyfit(x, y, 1)
    return float(g), float(b)
