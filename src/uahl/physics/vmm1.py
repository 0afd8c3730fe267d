"""VMM-1: the kinematic single-track model (paper Eq. 4-5) and its uncertainty (Eq. 10).

    θ_A = (θ_sw − θ_0) / r_s                             (θ_0: steering-wheel offset)
    β_vm1 = atan(l_r / l · tan θ_A)                     (Eq. 4)
    ψ̇_vm1 = v · tan θ_A / l                              (Eq. 5)
    δ_vm1 = |ψ̇_vm1 − ψ̇_obd|                             (Eq. 10, absolute value: docs/physics.md)

v is the vehicle speed from the wheel speeds (the speedometer over-reads; docs/physics.md,
"Design decisions"), taken as
the mean of the four wheel speeds, the same v_x the paper uses in Eq. 6. Every function
here is elementwise, so it works on whole recordings (arrays) and on single samples
(floats) alike; :class:`Vmm1` adds the one-sample-at-a-time ``update(sample)`` form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uahl.errors import DataError
from uahl.physics.params import VehicleParams
from uahl.signals import (
    I_STEERING,
    I_WHEEL_FL,
    I_WHEEL_FR,
    I_WHEEL_RL,
    I_WHEEL_RR,
    I_WHEELS,
    I_YAW_RATE,
    N_INPUTS,
)


def vehicle_speed(inputs: np.ndarray) -> np.ndarray:
    """v in m/s: mean of the four wheel speeds of ``inputs`` (..., 9), :mod:`uahl.signals` order."""
    inputs = np.asarray(inputs, dtype=np.float64)
    return 0.25 * (
        inputs[..., I_WHEEL_FL]
        + inputs[..., I_WHEEL_FR]
        + inputs[..., I_WHEEL_RL]
        + inputs[..., I_WHEEL_RR]
    )


def wheel_speeds_consistent(inputs: np.ndarray) -> np.ndarray:
    """Samples where the wheel speeds give the vehicle speed: no spinning or locked wheel.

    All four wheel speeds within 15 % (+0.5 m/s) of their mean, the mean below 70 m/s.
    Used to keep wheel spin/lock (or a spun-round vehicle) out of fits and noise estimates.
    """
    x = np.asarray(inputs, dtype=np.float64)
    wheels = x[..., list(I_WHEELS)]
    v = wheels.mean(axis=-1)
    spread = np.max(np.abs(wheels - v[..., None]), axis=-1)
    return (v < 70.0) & (spread <= 0.15 * np.abs(v) + 0.5)


def ackermann_angle(steering_wheel_angle, params: VehicleParams):
    """θ_A = (θ_sw − θ_0) / r_s in rad (Eq. 5, right; θ_0 the identified steering offset)."""
    return (steering_wheel_angle - params.steering_offset) / params.steering_ratio


def kinematic_sideslip(theta_a, params: VehicleParams):
    """β of the kinematic model, atan(l_r/l · tan θ_A) (Eq. 4)."""
    return np.arctan(params.lr / params.wheelbase * np.tan(theta_a))


def kinematic_yaw_rate(theta_a, speed, params: VehicleParams):
    """ψ̇ of the kinematic model, v · tan θ_A / l (Eq. 5)."""
    return speed * np.tan(theta_a) / params.wheelbase


@dataclass(frozen=True)
class Vmm1Output:
    """VMM-1 estimates, SI: β (rad), ψ̇ (rad/s) and δ_vm1 = |ψ̇_vm1 − ψ̇_obd| (rad/s)."""

    beta: np.ndarray
    yaw_rate: np.ndarray
    delta: np.ndarray


def vmm1(inputs: np.ndarray, params: VehicleParams) -> Vmm1Output:
    """Run VMM-1 on inputs of shape (..., 9) (one recording (N, 9), a batch (B, T, 9))."""
    inputs = np.asarray(inputs, dtype=np.float64)
    if inputs.shape[-1] != N_INPUTS:
        raise DataError(f"inputs must have {N_INPUTS} channels last, got shape {inputs.shape}")
    theta_a = ackermann_angle(inputs[..., I_STEERING], params)
    yaw = kinematic_yaw_rate(theta_a, vehicle_speed(inputs), params)
    return Vmm1Output(
        beta=kinematic_sideslip(theta_a, params),
        yaw_rate=yaw,
        delta=np.abs(yaw - inputs[..., I_YAW_RATE]),
    )


class Vmm1:
    """One-sample-at-a-time VMM-1 for the streaming sensor (same numbers as :func:`vmm1`).

    The per-sample path uses plain floats and :mod:`math` only, so it is cheap and maps
    one-to-one to embedded code.
    """

    __slots__ = ("_lr_over_l", "_inv_l", "_inv_rs", "_offset")

    def __init__(self, params: VehicleParams) -> None:
        self._lr_over_l = params.lr / params.wheelbase
        self._inv_l = 1.0 / params.wheelbase
        self._inv_rs = 1.0 / params.steering_ratio
        self._offset = params.steering_offset

    def update(self, sample) -> tuple[float, float, float]:
        """One CAN sample (9 SI values, :mod:`uahl.signals` order) → (β_vm1, ψ̇_vm1, δ_vm1)."""
        tan_a = math.tan((sample[I_STEERING] - self._offset) * self._inv_rs)
        speed = 0.25 * (
            sample[I_WHEEL_FL] + sample[I_WHEEL_FR] + sample[I_WHEEL_RL] + sample[I_WHEEL_RR]
        )
        yaw = speed * tan_a * self._inv_l
        return math.atan(self._lr_over_l * tan_a), yaw, abs(yaw - sample[I_YAW_RATE])
