"""VMM-2's settings and noise covariances, declared and checked by :mod:`uahl.config`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from uahl.config import Config, Constraints, Interval, Options, positive
from uahl.errors import ConfigError
from uahl.physics.vmm2.measurement import MEASUREMENTS, Measurement
from uahl.signals import SAMPLE_RATE_HZ

_SYM3 = ("q", "r", "p0")


@dataclass(frozen=True)
class Vmm2Noise(Config):
    """Q, R and the initial P0 as symmetric 2×2 matrices stored (11, 12, 22), SI units.

    State/measurement order [β (rad), ψ̇ (rad/s)]; Q is per filter step. ``procedure``
    records how the values were obtained (see :mod:`uahl.physics.noise`).
    """

    q: tuple[float, float, float]
    r: tuple[float, float, float]
    p0: tuple[float, float, float]
    procedure: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        for name in _SYM3:
            try:
                m11, m12, m22 = (float(x) for x in getattr(self, name))
            except (TypeError, ValueError):
                raise ConfigError(
                    f"Vmm2Noise.{name} must be three numbers (11, 12, 22), "
                    f"got {getattr(self, name)!r}"
                ) from None
            object.__setattr__(self, name, (m11, m12, m22))
        super().__post_init__()

    def _check(self) -> None:
        for name in _SYM3:
            m11, m12, m22 = getattr(self, name)
            if not (m11 > 0 and m22 > 0 and m11 * m22 - m12 * m12 > 0):
                raise ConfigError(
                    f"Vmm2Noise.{name} must be positive definite, got {m11, m12, m22}"
                )

    @classmethod
    def prior(cls) -> Vmm2Noise:
        """Values from sensor data sheets only (before any estimation from data).

        R_ψψ: yaw-rate noise σ 0.3 °/s (data sheet, docs/physics.md "Vehicle parameters");
        R_ββ: a 1° rough measurement; Q: 0.1° and 0.5 °/s per step.
        Used only when no fitted model is given.
        """
        d = math.pi / 180
        return cls(
            q=((0.1 * d) ** 2, 0.0, (0.5 * d) ** 2),
            r=((1.0 * d) ** 2, 0.0, (0.3 * d) ** 2),
            p0=((1.0 * d) ** 2, 0.0, (0.3 * d) ** 2),
            procedure={"method": "prior from sensor data sheets, not estimated"},
        )

    def with_q(self, q: tuple[float, float, float]) -> Vmm2Noise:
        """The same R, P0 and record with another Q."""
        return Vmm2Noise(q=q, r=self.r, p0=self.p0, procedure=self.procedure)

    @staticmethod
    def matrix(m: tuple[float, float, float]) -> np.ndarray:
        return np.array([[m[0], m[1]], [m[1], m[2]]])


@dataclass(frozen=True)
class Vmm2Config(Config):
    """Settings of VMM-2 besides the vehicle parameters and the noise."""

    measurement: Measurement = "steady_state"
    """Default chosen by validation MAE (docs/physics.md)."""
    v_min: float = 2.0
    """m/s; below it the kinematic relation is held instead of dividing by v
    (docs/physics.md, "Design decisions")."""
    dt: float = 1.0 / SAMPLE_RATE_HZ
    """s, the sample period Q was fitted at (a recording at another rate gets its own)."""

    measurement_gain: float = 1.0
    """g of ``"paper_fitted"``: β̃ = g·β̃_paper + b (fitted on the training split)."""
    measurement_offset: float = 0.0
    """b of ``"paper_fitted"`` (rad)."""

    adaptive_tau: float = 0.5
    """s, time constant of the running mean of the innovations' NIS that scales P_ββ into
    δ_vm2_adaptive (docs/physics.md, "δ_vm2_adaptive")."""

    _constraints: ClassVar[Constraints] = {
        "adaptive_tau": [positive()],
        "measurement": [Options(MEASUREMENTS)],
        "v_min": [positive()],
        "dt": [positive()],
        "measurement_gain": [Interval(float, None, None)],
        "measurement_offset": [Interval(float, None, None)],
    }
