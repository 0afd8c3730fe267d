"""VMM-2 one sample at a time (the streaming sensor): floats and :mod:`math` only."""

from __future__ import annotations

import math

from uahl.physics.params import VehicleParams
from uahl.physics.vmm2 import filter as kf
from uahl.physics.vmm2.config import Vmm2Config, Vmm2Noise
from uahl.physics.vmm2.discretisation import model_constants, zoh_scalar
from uahl.physics.vmm2.measurement import VX_MIN_PAPER
from uahl.signals import (
    I_LAT_ACC,
    I_STEERING,
    I_WHEEL_FL,
    I_WHEEL_FR,
    I_WHEEL_RL,
    I_WHEEL_RR,
    I_YAW_RATE,
)


class Vmm2Stream:
    """One-sample-at-a-time VMM-2 for the streaming sensor.

    ``update(sample)`` takes one CAN sample (9 SI values, :mod:`uahl.signals` order) and returns
    (β_vm2, ψ̇_vm2, δ_vm2 = P_ββ); :attr:`delta_adaptive` then holds δ_vm2_adaptive. It
    gives the same numbers as :meth:`Vmm2.run` (tested;
    both against :mod:`uahl.physics.vmm2.filter`).
    """

    __slots__ = (
        "_k", "_dt", "_vmin", "_lr_l", "_inv_l", "_inv_rs", "_offset", "_ss_a", "_ss_lr",
        "_paper", "_gain", "_bias",
        "_q", "_r", "_p0", "_a_nis", "s1", "s2", "p11", "p12", "p22", "started", "nis_mean",
        "delta_adaptive",
    )  # fmt: skip

    def __init__(self, params: VehicleParams, config: Vmm2Config, noise: Vmm2Noise) -> None:
        """The numbers of a :class:`~uahl.physics.vmm2.model.Vmm2` (its ``stream()``)."""
        p, cfg = params, config
        self._k = model_constants(p)
        self._dt, self._vmin = cfg.dt, cfg.v_min
        self._lr_l, self._inv_l, self._inv_rs = (
            p.lr / p.wheelbase,
            1.0 / p.wheelbase,
            1.0 / p.steering_ratio,
        )
        self._offset = p.steering_offset
        self._ss_lr = p.lr
        self._ss_a = p.mass * p.lf / (p.wheelbase * p.cornering_stiffness_rear)
        self._paper = cfg.measurement in ("paper", "paper_fitted")
        fitted = cfg.measurement == "paper_fitted"
        self._gain = cfg.measurement_gain if fitted else 1.0
        self._bias = cfg.measurement_offset if fitted else 0.0
        self._q, self._r, self._p0 = noise.q, noise.r, noise.p0
        self._a_nis = cfg.dt / (cfg.adaptive_tau + cfg.dt)
        self.reset()

    def reset(self) -> None:
        self.s1 = self.s2 = self.p11 = self.p12 = self.p22 = 0.0
        self.started = False
        self.nis_mean = 2.0  # E[NIS] of a consistent filter (dim z)
        self.delta_adaptive = 0.0
        """δ_vm2_adaptive (rad²) of the last sample (:meth:`Vmm2.delta_adaptive`)."""

    def _measurement(self, sample, v: float, theta: float) -> float:
        """β̃ of the configured variant (:mod:`.measurement`)."""
        if self._paper:
            fl, fr, rl, rr = (sample[i] for i in (I_WHEEL_FL, I_WHEEL_FR, I_WHEEL_RL, I_WHEEL_RR))
            paper = math.atan(0.5 * (fr - fl + rr - rl) / v) if v > VX_MIN_PAPER else 0.0
            return self._gain * paper + self._bias
        if v >= self._vmin:
            return self._ss_lr * sample[I_YAW_RATE] / v - self._ss_a * sample[I_LAT_ACC]
        return math.atan(self._lr_l * math.tan(theta))

    def _transition(self, v: float, theta: float) -> tuple[float, ...]:
        """Φ and u of the step ending at this sample (the kinematic hold below v_min)."""
        if v >= self._vmin:
            f11, f12, f21, f22, g1, g2 = zoh_scalar(v, self._k, self._dt)
            return f11, f12, f21, f22, g1 * theta, g2 * theta
        tan_a = math.tan(theta)
        return 0.0, 0.0, 0.0, 0.0, math.atan(self._lr_l * tan_a), v * tan_a * self._inv_l

    def update(self, sample) -> tuple[float, float, float]:
        v = 0.25 * (
            sample[I_WHEEL_FL] + sample[I_WHEEL_FR] + sample[I_WHEEL_RL] + sample[I_WHEEL_RR]
        )
        yaw = sample[I_YAW_RATE]
        theta = (sample[I_STEERING] - self._offset) * self._inv_rs
        z1 = self._measurement(sample, v, theta)
        if not self.started:
            self.started = True
            out = kf.first(z1, yaw, self._p0, self._r)
        else:
            out = kf.step(
                self.s1, self.s2, self.p11, self.p12, self.p22,
                *self._transition(v, theta), z1, yaw, self._q, self._r,
            )  # fmt: skip
        self.s1, self.s2, self.p11, self.p12, self.p22 = out[:5]
        a = self._a_nis
        self.nis_mean = a * out.mahalanobis2 + (1.0 - a) * self.nis_mean
        self.delta_adaptive = self.p11 * max(1.0, 0.5 * self.nis_mean)
        return self.s1, self.s2, self.p11
