"""Vehicle presets as data: the Smart Fortwo of ReV-StED and cars of other classes.

A preset is the simulated car (:class:`SimVehicle`: geometry, inertia, tyres, steering,
drivetrain) plus where its sensors sit (:class:`SensorParams` positions), so that the same
benchmark can be generated for another vehicle (``uahl simulate --vehicle NAME``) — the
paper's future work is the transfer to other vehicles. Parameter sources per preset are in
docs/simulate.md ("Vehicle presets"); values marked (est.) there are class-typical
engineering estimates, not published figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from uahl.errors import ConfigError
from uahl.physics.params import VehicleParams
from uahl.signals import DEG, G
from uahl.simulate.config import (
    TYRE_HALF_WIDTH,
    BenchmarkConfig,
    SensorParams,
    SimVehicle,
    TyreParams,
)

__all__ = ["VEHICLES", "VehiclePreset", "benchmark_config", "lock_for_turning_circle",
           "vehicle_preset"]


@dataclass(frozen=True)
class VehiclePreset:
    """One car: its simulator parameters and its sensors' mounting positions (m, CoG frame)."""

    name: str
    description: str
    vehicle: SimVehicle
    correvit_position: tuple[float, float, float]
    acc_sensor_position: tuple[float, float, float]
    imu_position: tuple[float, float, float]

    def sensors(self, base: SensorParams | None = None) -> SensorParams:
        """``base`` (default: the nominal CAN sensors) with this car's mounting positions."""
        return replace(base if base is not None else SensorParams(),
                       correvit_position=self.correvit_position,
                       acc_sensor_position=self.acc_sensor_position,
                       imu_position=self.imu_position)


def lock_for_turning_circle(wheelbase: float, track_front: float, diameter: float) -> float:
    """The mean road-wheel angle at full lock, rad, that gives a data sheet's kerb-to-kerb
    turning ``diameter`` (m): the inverse of :attr:`SimVehicle.turning_circle`."""
    r_outer = 0.5 * diameter - TYRE_HALF_WIDTH
    if r_outer <= wheelbase:
        raise ConfigError(f"a {diameter} m turning circle is too small for a {wheelbase} m "
                          "wheelbase")
    r_rear = math.sqrt(r_outer**2 - wheelbase**2) - 0.5 * track_front
    return math.atan2(wheelbase, r_rear)


def _brake_gains(mass: float, wheel_radius: float) -> tuple[float, float]:
    """N m/bar per front and rear wheel: 1 g at 80 bar with a 2/3 front bias."""
    total = mass * G * wheel_radius / 80.0
    return total * (2 / 3) / 2, total * (1 / 3) / 2


SMART_FORTWO = VehiclePreset(
    name="smart_fortwo",
    description="Smart Fortwo 453 (ReV-StED's car): city car, rear engine, rear-wheel drive",
    vehicle=SimVehicle(),
    correvit_position=SensorParams().correvit_position,
    acc_sensor_position=SensorParams().acc_sensor_position,
    imu_position=SensorParams().imu_position,
)

_GOLF_PARAMS = VehicleParams(
    mass=1400.0, yaw_inertia=2300.0, wheelbase=2.637, lr=1.61, track_front=1.549,
    track_rear=1.520, cog_height=0.55, cornering_stiffness_front=110_000.0,
    cornering_stiffness_rear=120_000.0, steering_ratio=15.0, wheel_radius=0.305,
)
VW_GOLF = VehiclePreset(
    name="vw_golf",
    description="Volkswagen Golf VII 1.4 TSI: compact car, front engine, front-wheel drive",
    vehicle=SimVehicle(
        params=_GOLF_PARAMS,
        tyre=TyreParams(c_lat=1.35, e_lat=-0.5, relaxation_length=0.45),
        roll_gradient=4.5 * DEG / G,
        roll_inertia=500.0,
        roll_axis_height=0.10,
        wheel_inertia_front=1.1,
        wheel_inertia_rear=0.8,
        max_drive_force=5000.0,
        max_drive_power=90_000.0,
        brake_gain_front=_brake_gains(1400.0, 0.305)[0],
        brake_gain_rear=_brake_gains(1400.0, 0.305)[1],
        drag_area=0.29 * 2.19,
        driven_axle="front",
        # Data sheet: 10.9 m kerb to kerb (docs/simulate.md, "Vehicle presets") → 34.2°.
        max_steer=lock_for_turning_circle(_GOLF_PARAMS.wheelbase, _GOLF_PARAMS.track_front,
                                          10.9),
    ),
    correvit_position=(-2.25, -0.80, 0.45),
    acc_sensor_position=(0.10, 0.0, -0.20),
    imu_position=(-0.30, 0.0, 0.05),
)

_SPRINTER_PARAMS = VehicleParams(
    mass=2400.0, yaw_inertia=7600.0, wheelbase=3.665, lr=2.02, track_front=1.71,
    track_rear=1.72, cog_height=0.85, cornering_stiffness_front=150_000.0,
    cornering_stiffness_rear=190_000.0, steering_ratio=18.0, wheel_radius=0.345,
)
MERCEDES_SPRINTER = VehiclePreset(
    name="mercedes_sprinter",
    description="Mercedes-Benz Sprinter 906, 3.5 t panel van, medium wheelbase: heavy, "
                "tall, rear-wheel drive",
    vehicle=SimVehicle(
        params=_SPRINTER_PARAMS,
        tyre=TyreParams(c_lat=1.45, e_lat=-0.4, long_stiffness_per_load=14.0,
                        relaxation_length=0.55, rolling_resistance=0.010),
        roll_stiffness_share_front=0.50,
        roll_gradient=7.0 * DEG / G,
        roll_inertia=1500.0,
        roll_axis_height=0.35,
        wheel_inertia_front=2.0,
        wheel_inertia_rear=3.0,
        max_drive_force=7000.0,
        max_drive_power=110_000.0,
        brake_gain_front=_brake_gains(2400.0, 0.345)[0],
        brake_gain_rear=_brake_gains(2400.0, 0.345)[1],
        drag_area=0.32 * 5.0,
        driven_axle="rear",
        # Data sheet: 13.6 m kerb to kerb (medium wheelbase) → 37.6°.
        max_steer=lock_for_turning_circle(_SPRINTER_PARAMS.wheelbase,
                                          _SPRINTER_PARAMS.track_front, 13.6),
    ),
    correvit_position=(-3.00, -0.90, 0.60),
    acc_sensor_position=(0.30, 0.0, -0.35),
    imu_position=(-0.50, 0.0, 0.10),
)

VEHICLES: dict[str, VehiclePreset] = {
    p.name: p for p in (SMART_FORTWO, VW_GOLF, MERCEDES_SPRINTER)
}
"""Every preset by name; the first is the default."""


def vehicle_preset(name: str) -> VehiclePreset:
    try:
        return VEHICLES[name]
    except KeyError:
        raise ConfigError(f"unknown vehicle {name!r}; known: {', '.join(VEHICLES)}") from None


def benchmark_config(preset: str = "default", vehicle: str = "smart_fortwo",
                     **overrides: Any) -> BenchmarkConfig:
    """:meth:`BenchmarkConfig.preset` driven with the car ``vehicle`` (its parameters, its
    sensors' positions and its name in the manifest)."""
    car = vehicle_preset(vehicle)
    base = BenchmarkConfig.preset(preset, **overrides)
    return replace(base, vehicle=car.vehicle, sensors=car.sensors(base.sensors),
                   vehicle_name=car.name)
