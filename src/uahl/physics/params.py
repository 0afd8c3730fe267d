"""Vehicle parameters as data (one object, Smart Fortwo defaults).

Used by the vehicle motion models, the identification and, as the true vehicle, by
the simulator. SI throughout. Values and their sources: docs/physics.md, "Vehicle
parameters".
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, fields, replace
from typing import ClassVar

from uahl.atomic import read_json, write_text_atomic
from uahl.config import Config, Constraints, Interval, positive
from uahl.errors import ConfigError


@dataclass(frozen=True)
class VehicleParams(Config):
    """Single-track / two-track geometry and inertia of the vehicle.

    Defaults: Smart Fortwo (453) with driver and measurement equipment.
    """

    mass: float = 950.0
    """m, kg (900-1000 kg with driver and sensors)."""
    yaw_inertia: float = 750.0
    """I_z, kg m^2 (about m l_f l_r)."""
    wheelbase: float = 1.873
    """l, m (published, 453)."""
    lr: float = 0.75
    """l_r, CoG to rear axle, m (40/60 weight split)."""
    track_front: float = 1.469
    track_rear: float = 1.430
    cog_height: float = 0.55
    cornering_stiffness_front: float = 55_000.0
    """C_f per axle, N/rad."""
    cornering_stiffness_rear: float = 110_000.0
    """C_r per axle, N/rad."""
    steering_ratio: float = 20.5
    """r_s, steering wheel angle / road wheel angle (about 20-21 on the real sample)."""
    wheel_radius: float = 0.285
    """Dynamic rolling radius, m."""
    steering_offset: float = 0.0
    """θ_0, rad at the steering wheel: the reading when driving straight; the models use
    θ_A = (θ_sw − θ_0)/r_s. Identified with r_s (``uahl identify``)."""

    _constraints: ClassVar[Constraints] = {
        **{
            name: [positive()]
            for name in (
                "mass",
                "yaw_inertia",
                "wheelbase",
                "lr",
                "track_front",
                "track_rear",
                "cog_height",
                "cornering_stiffness_front",
                "cornering_stiffness_rear",
                "steering_ratio",
                "wheel_radius",
            )
        },  # fmt: skip
        "steering_offset": [Interval(float, None, None)],
    }

    def __post_init__(self) -> None:
        for f in fields(self):  # JSON ints (950) become floats; other types fail the check
            value = getattr(self, f.name)
            if isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, f.name, float(value))
        super().__post_init__()

    def _check(self) -> None:
        if self.lr >= self.wheelbase:
            raise ConfigError(
                f"VehicleParams.lr ({self.lr}) must be smaller than the wheelbase "
                f"({self.wheelbase})"
            )

    @property
    def lf(self) -> float:
        """l_f, CoG to front axle, m."""
        return self.wheelbase - self.lr

    def understeer_gradient(self) -> float:
        """K_us in rad/(m/s^2) of the linear single-track model."""
        return (
            self.mass
            / self.wheelbase
            * (self.lr / self.cornering_stiffness_front - self.lf / self.cornering_stiffness_rear)
        )

    def with_(self, **changes: float) -> VehicleParams:
        return replace(self, **changes)

    def save(self, path: str | os.PathLike) -> None:
        """Write as JSON atomically (temp file + rename)."""
        write_text_atomic(path, json.dumps({"vehicle_params": self.to_dict()}, indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> VehicleParams:
        data = read_json(path, what="vehicle parameters")
        return cls.from_dict(data.get("vehicle_params", data), source=str(path))


SMART_FORTWO = VehicleParams()
