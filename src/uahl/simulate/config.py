"""Typed parameters of the simulator: the simulated car (tyres, roll, wheels, drivetrain),
its sensors, and the benchmark generator (``default`` ≈ 5 h and a ``small`` test preset).

The geometry, inertia and *linear* cornering stiffnesses come from
:class:`uahl.physics.params.VehicleParams`, the same object the vehicle motion models use,
so that the simulator's small-slip behaviour is the linear single-track model the VMMs
assume (the Magic Formula's ``B`` is derived from them, ``B = C_α / (C·D)``). Everything
else (Magic Formula shape, roll, wheel inertia, brakes, sensors) lives here. SI units.
Sources: ``../shared/docs/vehicle-facts.md`` and the real sample's README.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, ClassVar

import numpy as np

from uahl.config import Config, Constraints, Interval, Options, Predicate, positive
from uahl.errors import ConfigError
from uahl.physics.params import VehicleParams
from uahl.signals import DEG, KMH, G
from uahl.simulate.tyres import TyreParams

__all__ = [
    "DEG", "KMH", "G", "DURATION_RANGE", "LOCK_STEERING_WHEEL_ANGLE", "MANEUVER_NAMES",
    "PRESETS", "BenchmarkConfig", "GuardParams", "SensorParams", "SimVehicle", "TyreParams",
    "TYRE_HALF_WIDTH", "VariationParams", "VehicleVariation",
]

MANEUVER_NAMES: tuple[str, ...] = (
    # the paper's maneuvers (test-track driving at speed)
    "step_steer", "sine_with_dwell", "double_lane_change", "slalom", "constant_radius",
    "figure_eight", "track",
    # the low-speed half of a test-track day
    "slow_circle", "slow_figure_eight", "turnaround", "site_roads", "stop_and_go",
    "slow_slalom", "slow_lane_change",
)
"""Every maneuver :mod:`uahl.simulate.maneuvers` can build (its registry is checked against
this tuple by a test); configs are validated against it without importing the builders."""

DURATION_RANGE: dict[str, tuple[float, float]] = {
    **{name: (45.0, 65.0) for name in MANEUVER_NAMES},
    "constant_radius": (50.0, 70.0),
    "track": (50.0, 70.0),
    "site_roads": (50.0, 70.0),
}
"""Scenario durations, s: similar lengths batch well (little padding)."""


def _unit_range(lo: float, hi: float, closed: str = "both") -> Interval:
    return Interval(float, lo, hi, closed=closed)  # type: ignore[arg-type]


def _ordered_pair(lo: float | None = None, hi: float | None = None) -> Predicate:
    def test(v: Any) -> bool:
        return (len(v) == 2 and all(math.isfinite(x) for x in v) and v[0] <= v[1]
                and (lo is None or v[0] >= lo) and (hi is None or v[1] < hi))

    bounds = f" within [{lo}, {hi})" if lo is not None or hi is not None else ""
    return Predicate(test, f"a (low, high) pair with low ≤ high{bounds}")


def _positive_triple() -> Predicate:
    return Predicate(lambda v: len(v) == 3 and all(math.isfinite(x) for x in v),
                     "an (x, y, z) position in m")


DRIVEN_AXLES = ("rear", "front")
LOCK_STEERING_WHEEL_ANGLE = 620.0 * DEG
"""rad, the Smart's steering wheel at full lock: every long piece of ReV-StED reaches
613–623° and none goes beyond −621 … +623° (../shared/docs/revsted-facts.md)."""
TYRE_HALF_WIDTH = 0.1
"""m, from the wheel centre's path to the tyre's outer edge (a kerb-to-kerb circle)."""


@dataclass(frozen=True)
class SimVehicle(Config):
    """The simulated car: :class:`VehicleParams` plus the parameters only the simulator needs.

    Defaults: Smart Fortwo 453, rear-wheel drive. ``lr = 0.80`` m (a 43/57 split, within
    the published 45/55 … 40/60 range; the real sample fits it kinematically and the
    replay fits it best: β RMSE 0.19° vs 0.33° at 0.75 m) and ``steering_ratio = 20.5``
    (real sample: 20–21). See docs/simulate.md for the replay.
    """

    params: VehicleParams = field(
        default_factory=lambda: VehicleParams(lr=0.80, steering_ratio=20.5)
    )
    tyre: TyreParams = field(default_factory=TyreParams)
    roll_stiffness_share_front: float = 0.55
    """χ_f, front share of the roll stiffness (facts file)."""
    roll_gradient: float = 5.0 * DEG / G
    """Steady roll angle per lateral acceleration, rad/(m/s²) (small car: 4–6 °/g)."""
    roll_inertia: float = 250.0
    """I_xx of the sprung mass about the roll axis, kg m² (≈ m (T²+h²)/12·0.6)."""
    roll_damping_ratio: float = 0.5
    roll_axis_height: float = 0.10
    """Height of the roll axis under the CoG, m (front/rear roll centres ≈ 0.05/0.15 m)."""
    ackermann: float = 0.6
    """Share of the Ackermann correction in the front wheels' steer angles (0 = parallel)."""
    wheel_inertia_front: float = 0.6
    """kg m², wheel + brake disc."""
    wheel_inertia_rear: float = 1.0
    """kg m², wheel + drum + drive shaft and the gearbox share of the engine inertia."""
    max_drive_force: float = 3500.0
    """N at the ground (≈ 1 000 N m wheel torque in first gear)."""
    max_drive_power: float = 52_000.0
    """W (52 kW, 71 hp Smart 453)."""
    brake_gain_front: float = 12.0
    """N m per bar per front wheel (≈ 1 g at 80 bar, 2/3 front bias)."""
    brake_gain_rear: float = 6.0
    drag_area: float = 0.72
    """c_d A, m² (0.37 × 1.95 m²)."""
    air_density: float = 1.2
    driven_axle: str = "rear"
    """``"rear"`` (Smart: rear engine) or ``"front"`` (front-drive compact); an open
    differential splits the torque equally between the driven axle's wheels."""
    max_steer: float = LOCK_STEERING_WHEEL_ANGLE / 20.5
    """Mean road-wheel angle at full lock (the wheels' own stop, the ratio constant up to
    it), rad. Smart: the recorded 620° over 20.5 = 30.2° (full-lock β 14°, an 8.9 m
    circle; docs/simulate.md, "The real car's envelope")."""

    _constraints: ClassVar[Constraints] = {
        "params": [VehicleParams],
        "tyre": [TyreParams],
        **{name: [positive()] for name in (
            "roll_gradient", "roll_inertia", "roll_damping_ratio", "wheel_inertia_front",
            "wheel_inertia_rear", "max_drive_force", "max_drive_power", "brake_gain_front",
            "brake_gain_rear", "drag_area", "air_density")},
        "roll_stiffness_share_front": [_unit_range(0.0, 1.0, "neither")],
        "ackermann": [_unit_range(0.0, 1.0)],
        "roll_axis_height": [_unit_range(0.0, 2.0, "left")],
        "driven_axle": [Options(DRIVEN_AXLES)],
        "max_steer": [_unit_range(10.0 * DEG, 60.0 * DEG)],
    }

    def _check(self) -> None:
        if not self.roll_axis_height < self.params.cog_height:
            raise ConfigError("SimVehicle.roll_axis_height must lie below the CoG "
                              f"({self.params.cog_height} m), got {self.roll_axis_height}")

    @property
    def max_steering_wheel_angle(self) -> float:
        """Steering-wheel angle at full lock, rad."""
        return self.max_steer * self.params.steering_ratio

    @property
    def min_turning_radius(self) -> float:
        """Radius of the CoG's path at full lock (kinematic), m."""
        p = self.params
        return math.hypot(p.wheelbase / math.tan(self.max_steer), p.lr)

    @property
    def turning_circle(self) -> float:
        """Kerb-to-kerb turning circle at full lock, m: the outer front wheel's path around
        the rear axle's centre of turn (radius l / tan δ), plus :data:`TYRE_HALF_WIDTH`."""
        p = self.params
        r_rear = p.wheelbase / math.tan(self.max_steer)
        return 2.0 * (math.hypot(r_rear + 0.5 * p.track_front, p.wheelbase) + TYRE_HALF_WIDTH)

    @property
    def roll_lever(self) -> float:
        """h', CoG height above the roll axis, m."""
        return self.params.cog_height - self.roll_axis_height

    @property
    def roll_stiffness(self) -> float:
        """K_φ, N m/rad, from the roll gradient: K φ = m h' (a_y + g φ) at steady state."""
        m, h = self.params.mass, self.roll_lever
        return m * h * (1.0 / self.roll_gradient + G)

    @property
    def roll_damping(self) -> float:
        k_eff = self.roll_stiffness - self.params.mass * G * self.roll_lever
        return 2.0 * self.roll_damping_ratio * math.sqrt(k_eff * self.roll_inertia)

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["params"] = self.params.to_dict()
        return data

    def with_params(self, **changes: float) -> SimVehicle:
        return replace(self, params=self.params.with_(**changes))


@dataclass(frozen=True)
class SensorParams(Config):
    """Onboard CAN sensors and the Correvit reference.

    Resolutions marked "sample" are measured on the real ReV-StED sample (the smallest
    non-zero step between distinct values of each column); the others are typical
    production values from the facts file.
    """

    yaw_rate_noise: float = 0.15 * DEG
    yaw_rate_bias_max: float = 0.4 * DEG
    yaw_rate_resolution: float = 1.28 * DEG
    """rad/s (sample: 1.28 °/s steps — coarse, but that is what the real CAN gives)."""
    yaw_rate_bandwidth_hz: float = 15.0
    lat_acc_noise: float = 0.06
    lat_acc_bias_max: float = 0.1
    lat_acc_resolution: float = 0.075
    """m/s² (sample)."""
    lat_acc_bandwidth_hz: float = 25.0
    steering_noise: float = 0.03 * DEG
    """rad per message. On the real sample's straight stretch (|ψ̇| ≤ 1.3 °/s, 9 s) the
    steering's white level is 0: its noise stays well below the ≈ 0.5° step. 0.1° made
    the simulated wheel toggle between steps (white level 0.30° there); 0.03° does not."""
    steering_offset_max: float = 2.0 * DEG
    steering_resolution: float = 0.5 * DEG
    """rad (sample: ≈ 0.48–0.53° steps)."""
    wheel_speed_noise: float = 0.03 * KMH
    """m/s, the front wheels (sample: white level 0.030 km/h as measured by
    ``uahl noise-fidelity``, the same as the simulated front wheels')."""
    rear_wheel_speed_noise: float = 0.06 * KMH
    """m/s, the rear (driven) wheels: the driveline's torsional oscillation doubles their
    scatter (sample: white level 0.061 km/h against the front wheels' 0.030)."""
    wheel_speed_resolution: float = 0.05 * KMH
    """m/s (sample)."""
    wheel_radius_error_max: float = 0.02
    """Relative error of the ECU's nominal radius (±1–3 %); per axle plus per-wheel part."""
    speedometer_gain_range: tuple[float, float] = (0.02, 0.05)
    speedometer_offset_range: tuple[float, float] = (0.3 * KMH, 1.0 * KMH)
    speedometer_resolution: float = 0.0625 * KMH
    """m/s (sample: 1/16 km/h)."""
    speedometer_time_constant: float = 0.25
    speedometer_noise: float = 0.04 * KMH
    """m/s per message, after the low-pass: the real speedometer changes on 44 % of the rows
    of the sample (nearly every 40 ms message) with a white level of 0.038 km/h, where a
    noise-free filtered reading would rarely leave its 1/16 km/h step."""
    brake_pressure_noise: float = 0.05
    brake_pressure_resolution: float = 2.0 / 11.0
    """bar (sample: the smallest change between rows is 2/11 = 0.182; its values are
    multiples of 1/11 of both parities, so the 2/11 grid's offset moves between stretches:
    modelled as 2/11 steps from the drawn resting offset)."""
    brake_pressure_offset_range: tuple[float, float] = (0.2, 1.2)
    can_periods: dict[str, float] = field(
        default_factory=lambda: {
            "speedometer": 0.04,
            "steering_wheel_angle": 0.01,
            "yaw_rate": 0.02,
            "lateral_acceleration": 0.02,
            "brake_pressure": 0.02,
            "wheel_speeds": 0.02,
        }
    )
    """CAN message period per signal, s: the closest-preceding value is up to one period old."""
    can_latency: float = 0.004
    """Transport + gateway latency, s, on top of the message age."""
    correvit_velocity_noise: float = 0.0019
    """White floor of the Correvit's velocity error, m/s per component at its 500 Hz rate
    (one draw per sample). The real sample's 15–25 Hz band of ``v tan β`` is −64.4 dB
    (white noise of 0.003 m/s at 50 Hz), where the Correvit and the INS are nearly
    incoherent (0.08 in ADMA_data_sample.csv): almost all of it is error. The simulated
    exact β carries −68.5 dB there and the band-limited part below leaks some, which leaves
    0.0019 m/s for the floor (fitted with the band-limited part, see below)."""
    correvit_band_noise: float = 0.0042
    """Band-limited part of the Correvit's velocity error, m/s (standard deviation) per
    component: the sensor head's motion with the body on its mount, white noise through a
    Butterworth band-pass (:attr:`correvit_band_hz`) at 500 Hz. Below 15 Hz the real
    sample's ``v tan β`` lies 7–9 dB above its white floor, more than the simulated exact
    β's own motion content there (−58.5 dB at 3–8 Hz, −65.2 dB at 8–15 Hz) explains; this
    part carries the rest. Fitted with the floor on a 1-h simulation against the real
    sample, measured as ``uahl noise-fidelity`` does: white level 0.88 ×, the three bands
    +0.1, −0.2, +0.1 dB, the second difference's autocorrelation −0.36, −0.21, −0.02
    (real: −0.35, −0.28, 0.03; white noise: −0.67, 0.17, 0)."""
    correvit_band_hz: tuple[float, float] = (3.0, 13.0)
    """Pass band of the band-limited part, Hz: the real sample's excess over the white
    floor lies at 3–15 Hz, with none left above 15 Hz."""
    correvit_band_order: int = 3
    """Order of the Butterworth band-pass (each edge rolls off at 20·order dB/decade)."""
    correvit_latency: float = 0.006
    """s, from the Correvit's sample to its arrival at the ADMA (facts file: 6 ms)."""
    adma_period: float = 0.01
    """The ADMA's sample period, s (100 Hz): it records the Correvit's latest sample and its
    own IMU each period; the dataset then takes the closest preceding ADMA sample at 50 Hz."""
    adma_latency: float = 0.001
    """s, from an ADMA sample to its time stamp (facts file: 1 ms)."""
    correvit_position: tuple[float, float, float] = (-1.45, -0.70, 0.45)
    """Correvit's point of installation relative to the CoG (x fwd, y left, z up), m:
    rear right corner, as on ReV-StED's test vehicle photo-typical mounts."""
    acc_sensor_position: tuple[float, float, float] = (0.15, 0.0, -0.15)
    """The ESC cluster (yaw rate + a_y) near the tunnel, relative to the CoG, m."""
    imu_position: tuple[float, float, float] = (-0.2, 0.0, 0.05)
    """ADMA-like IMU relative to the CoG, m."""
    imu_acc_noise: float = 0.005 * G
    imu_rate_noise: float = 0.02 * DEG

    _constraints: ClassVar[Constraints] = {
        **{name: [Interval(float, 0, None)] for name in (
            "yaw_rate_noise", "yaw_rate_bias_max", "lat_acc_noise", "lat_acc_bias_max",
            "steering_noise", "steering_offset_max", "wheel_speed_noise",
            "rear_wheel_speed_noise", "speedometer_noise",
            "wheel_radius_error_max", "brake_pressure_noise", "can_latency",
            "correvit_velocity_noise", "correvit_band_noise", "correvit_latency",
            "adma_latency", "imu_acc_noise", "imu_rate_noise")},
        **{name: [positive()] for name in (
            "yaw_rate_resolution", "yaw_rate_bandwidth_hz", "lat_acc_resolution",
            "lat_acc_bandwidth_hz", "steering_resolution", "wheel_speed_resolution",
            "speedometer_resolution", "speedometer_time_constant",
            "brake_pressure_resolution", "adma_period")},
        "correvit_band_hz": [_ordered_pair(0.0)],
        "correvit_band_order": [Interval(int, 1, 8)],
        "speedometer_gain_range": [_ordered_pair(0.0, 0.1)],
        "speedometer_offset_range": [_ordered_pair(0.0)],
        "brake_pressure_offset_range": [_ordered_pair(0.0)],
        "can_periods": [Predicate(lambda d: all(v > 0 for v in d.values()),
                                  "a mapping of CAN signal to a positive period in s")],
        "correvit_position": [_positive_triple()],
        "acc_sensor_position": [_positive_triple()],
        "imu_position": [_positive_triple()],
    }


@dataclass(frozen=True)
class VehicleVariation(Config):
    """The drawn state of the car and road in one scenario (nominal: the defaults).

    Applied on top of :class:`SimVehicle` by :class:`uahl.simulate.vehicle.TwoTrackModel`;
    the defaults reproduce the nominal vehicle on a flat road exactly.
    """

    stiffness_factor_front: float = 1.0
    """Multiplies the front axle's cornering stiffness (tyre pressure, temperature, wear)."""
    stiffness_factor_rear: float = 1.0
    payload_mass: float = 0.0
    """kg on top of ``VehicleParams.mass`` (passenger, equipment, fuel)."""
    payload_x: float = 0.0
    """m, longitudinal position of the payload relative to the nominal CoG (x forward)."""
    road_slope: float = 0.0
    """Gradient of the (planar) test area, 1 (0.02 = 2 %)."""
    road_slope_direction: float = 0.0
    """rad, world-frame heading pointing downhill."""
    rear_steer_offset: float = 0.0
    """rad, steer angle of both rear wheels (thrust angle + the tyres' ply steer), positive
    left: the car crabs, β = this angle when driving straight."""

    _constraints: ClassVar[Constraints] = {
        "stiffness_factor_front": [positive()],
        "stiffness_factor_rear": [positive()],
        "payload_mass": [Interval(float, 0, None)],
        "payload_x": [Interval(float, None, None)],
        "road_slope": [_unit_range(0.0, 0.2, "left")],
        "road_slope_direction": [Interval(float, None, None)],
        "rear_steer_offset": [_unit_range(-2.0 * DEG, 2.0 * DEG)],
    }

    @property
    def is_nominal(self) -> bool:
        return self == VehicleVariation()

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class VariationParams(Config):
    """How the real car and test site differ from any fixed-parameter model.

    Drawn per recording (= test session: one tyre set at one pressure/temperature, one
    load) and per scenario (tyre temperature drift, which part of the site), so that the
    averaged parameters a user identifies do not fit every scenario — as on a real car.
    :meth:`nominal` turns everything off (the exact nominal vehicle on a flat road).

    - Cornering stiffness per axle, per session: factor U(1 − a, 1 + a), a = 0.12, front
      and rear independent. Passenger-car tyres change C_α by ≈ 1–2 % per 0.1 bar of
      inflation pressure (±0.3 bar between sessions), by 10–30 % between cold and hot
      tread, and rise with wear (≈ +10 % late in life); front and rear are different
      sizes on the Smart (165/65 R15, 185/60 R15), inflated and warmed separately.
    - Tyre temperature within a session: an extra per-scenario factor per axle,
      log-normal with σ = 4 % (tread warms in hard maneuvers, cools on the way back).
    - Payload per session: U(0, 120) kg (nothing … passenger plus equipment; the nominal
      950 kg already hold driver and sensors) at x U(−0.4, 0.3) m from the CoG (passenger
      seat beside the driver, luggage space behind the seats): m, l_f/l_r, I_z change.
    - Road: each scenario runs on a planar area with gradient U(0, 2 %) in a random
      direction (proving-ground dynamics pads and roads have 0.5–2.5 % drainage
      slope/crossfall). On a circle the bank and grade change with the heading. Gravity
      enters the body equations; the accelerometer reads the tyre forces, i.e. the
      kinematic a_y plus g·sin(bank) (with the roll term: ≈ g·sin(roll + bank)).
    - Rear-axle alignment: the test car's thrust angle, fixed at 0.1° (inside the usual
      production/alignment tolerance of ±0.15–0.17°), plus the ply steer of each
      session's rear tyre set, U(±0.08°) (ply steer / conicity residual of ≈ 0.05–0.1°
      equivalent slip angle). The rear wheels point by that angle, so the car crabs:
      straight-line β equals it; a model without this offset is wrong by it everywhere.
    """

    stiffness_session_range: float = 0.12
    stiffness_scenario_sigma: float = 0.04
    payload_mass_range: tuple[float, float] = (0.0, 120.0)
    payload_x_range: tuple[float, float] = (-0.4, 0.3)
    road_slope_range: tuple[float, float] = (0.0, 0.02)
    rear_thrust_angle: float = 0.1 * DEG
    """rad, the car's rear-axle thrust angle (positive: rear wheels point left)."""
    ply_steer_session_range: float = 0.08 * DEG
    """rad, half-width of the per-session rear tyre-set ply steer."""

    _constraints: ClassVar[Constraints] = {
        "stiffness_session_range": [_unit_range(0.0, 0.5, "left")],
        "stiffness_scenario_sigma": [_unit_range(0.0, 0.3, "left")],
        "payload_mass_range": [_ordered_pair(0.0)],
        "payload_x_range": [_ordered_pair()],
        "road_slope_range": [_ordered_pair(0.0, 0.2)],
        "rear_thrust_angle": [_unit_range(-2.0 * DEG, 2.0 * DEG)],
        "ply_steer_session_range": [_unit_range(0.0, 2.0 * DEG)],
    }

    def _check(self) -> None:
        if abs(self.rear_thrust_angle) + self.ply_steer_session_range > 2.0 * DEG:
            raise ConfigError("VariationParams: |rear_thrust_angle| + ply_steer_session_range "
                              "must stay within 2°")

    @classmethod
    def nominal(cls) -> VariationParams:
        """No variation: every scenario drives the nominal :class:`SimVehicle`, flat road."""
        return cls(stiffness_session_range=0.0, stiffness_scenario_sigma=0.0,
                   payload_mass_range=(0.0, 0.0), payload_x_range=(0.0, 0.0),
                   road_slope_range=(0.0, 0.0), rear_thrust_angle=0.0,
                   ply_steer_session_range=0.0)

    def draw_session(self, rng: np.random.Generator) -> dict[str, float]:
        """One test session's tyre state and payload (always 5 draws: reproducible)."""
        a = self.stiffness_session_range
        u = rng.uniform(-1.0, 1.0, 2)
        return {
            "stiffness_factor_front": float(1.0 + a * u[0]),
            "stiffness_factor_rear": float(1.0 + a * u[1]),
            "payload_mass": float(rng.uniform(*self.payload_mass_range)),
            "payload_x": float(rng.uniform(*self.payload_x_range)),
            "rear_steer_offset": float(self.rear_thrust_angle + self.ply_steer_session_range
                                       * rng.uniform(-1.0, 1.0)),
        }

    def draw_scenario(self, session: dict[str, float],
                      rng: np.random.Generator) -> VehicleVariation:
        """One scenario within ``session`` (always 4 draws: reproducible)."""
        z = rng.standard_normal(2) * self.stiffness_scenario_sigma
        slope = rng.uniform(*self.road_slope_range)
        direction = rng.uniform(-math.pi, math.pi)
        return VehicleVariation(
            stiffness_factor_front=session["stiffness_factor_front"] * float(np.exp(z[0])),
            stiffness_factor_rear=session["stiffness_factor_rear"] * float(np.exp(z[1])),
            payload_mass=session["payload_mass"],
            payload_x=session["payload_x"],
            road_slope=float(slope),
            road_slope_direction=float(direction) if slope > 0 else 0.0,
            rear_steer_offset=session["rear_steer_offset"],
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class GuardParams(Config):
    """The loss-of-control guard (:mod:`uahl.simulate.guard`): a scenario has left the
    car's stable envelope when |β| exceeds the full-lock kinematic ``asin(l_r / R_min)`` by
    ``beta_margin``, ``v_x`` falls below ``min_vx``, or the yaw rate exceeds
    ``yaw_rate_factor`` × min(v / R_min, μ g / v) + ``yaw_rate_margin``; it is then
    re-drawn with a new seed up to ``redraws`` times, then dropped (noted in the manifest).
    """

    beta_margin: float = 2.0 * DEG  # rad (Smart: 14.0° + 2° = 16°)
    min_vx: float = 0.5  # m/s; the slowest maneuver crawls at 1.5 m/s
    yaw_rate_factor: float = 1.3
    yaw_rate_margin: float = 0.1  # rad/s
    redraws: int = 2

    _constraints: ClassVar[Constraints] = {
        "beta_margin": [_unit_range(-30.0 * DEG, 30.0 * DEG)],
        "min_vx": [Interval(float, 0.0, None)],
        "yaw_rate_factor": [positive()],
        "yaw_rate_margin": [Interval(float, 0.0, None)],
        "redraws": [Interval(int, 0, 10)],
    }


PRESETS = ("default", "small")

DEFAULT_MIX: dict[str, float] = {
    # at speed: the paper's maneuvers
    "track": 0.055,
    "double_lane_change": 0.015,
    "step_steer": 0.017,
    "sine_with_dwell": 0.013,
    "slalom": 0.02,
    "constant_radius": 0.035,
    "figure_eight": 0.05,
    # the low-speed half of a test-track day
    "site_roads": 0.32,
    "slow_circle": 0.22,
    "stop_and_go": 0.09,
    "slow_figure_eight": 0.07,
    "slow_slalom": 0.04,
    "slow_lane_change": 0.04,
    "turnaround": 0.015,
}
"""Shares of the total duration, planned so that the samples fall into Table 2's four
conditions as in ReV-StED (c1 ≈ 50 %, c2 ≈ 2 %, c3 ≈ 40 %, c4 ≈ 8 %; see
:mod:`uahl.data.conditions` and docs/simulate.md for the measured shares)."""


def _mix_ok(mix: Any) -> bool:
    return (isinstance(mix, dict) and set(mix) <= set(MANEUVER_NAMES)
            and all(isinstance(v, int | float) and math.isfinite(v) and v >= 0
                    for v in mix.values())
            and sum(mix.values()) > 0)


@dataclass(frozen=True)
class BenchmarkConfig(Config):
    """What the generator produces. ``default``: ≈ 5 h ReV-StED-like mix; ``small``: tests.

    ``maneuver_mix`` maps a maneuver name (see :mod:`uahl.simulate.maneuvers`) to its share
    of the total duration; ``wet_fraction`` of the scenarios use a wet μ. ``vehicle_name``
    names the car (:mod:`uahl.simulate.vehicles`); ``vehicle`` and ``sensors`` hold its
    parameters (:func:`uahl.simulate.vehicles.benchmark_config` sets all three).
    """

    hours: float = 5.0
    seed: int = 0
    maneuver_mix: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_MIX))
    wet_fraction: float = 0.2
    dry_friction: tuple[float, float] = (0.95, 1.05)
    wet_friction: tuple[float, float] = (0.6, 0.7)
    scenarios_per_recording: int = 8
    max_scenario_duration: float | None = None
    """Cap on a scenario's duration, s (the small preset uses short scenarios: fast tests)."""
    batch_size: int = 192
    dt: float = 0.002
    """Integration step, s (500 Hz, the Correvit rate)."""
    output_rate_hz: float = 50.0
    raw_streams: bool = False
    start_time: float = 1_716_990_000.0
    """Unix time of the first sample (the real sample was recorded in May 2024)."""
    vehicle: SimVehicle = field(default_factory=SimVehicle)
    sensors: SensorParams = field(default_factory=SensorParams)
    variation: VariationParams = field(default_factory=VariationParams)
    """Per-session / per-scenario tyre, payload and road variation
    (``VariationParams.nominal()``: the nominal car on a flat road)."""
    vehicle_name: str = "smart_fortwo"
    guard: GuardParams = field(default_factory=GuardParams)
    """Loss-of-control guard: which scenarios leave the car's stable envelope and are
    re-drawn or dropped."""

    _constraints: ClassVar[Constraints] = {
        "hours": [positive()],
        "seed": [Interval(int, 0, None)],
        "maneuver_mix": [Predicate(
            _mix_ok, "a mapping of known maneuver names "
            f"({', '.join(MANEUVER_NAMES)}) to non-negative shares, not all zero")],
        "wet_fraction": [_unit_range(0.0, 1.0)],
        "dry_friction": [_ordered_pair(0.05, 2.0)],
        "wet_friction": [_ordered_pair(0.05, 2.0)],
        "scenarios_per_recording": [positive(int)],
        "max_scenario_duration": [None, Interval(float, 10.0, None)],
        "batch_size": [positive(int)],
        "dt": [_unit_range(1e-4, 0.02)],
        "output_rate_hz": [positive()],
        "raw_streams": [bool],
        "start_time": [Interval(float, None, None)],
        "vehicle": [SimVehicle],
        "sensors": [SensorParams],
        "variation": [VariationParams],
        "vehicle_name": [str],
        "guard": [GuardParams],
    }

    def _check(self) -> None:
        steps = 1.0 / (self.dt * self.output_rate_hz)
        if abs(steps - round(steps)) > 1e-9:
            raise ConfigError("BenchmarkConfig: 1/(dt·output_rate_hz) must be an integer, "
                              f"got {steps:g}")

    @property
    def substeps(self) -> int:
        """Integration steps per output sample."""
        return int(round(1.0 / (self.dt * self.output_rate_hz)))

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> BenchmarkConfig:
        """``default`` (≈ 5 h) or ``small`` (every maneuver and driver, ≈ 7 min)."""
        if name == "default":
            return cls(**overrides)
        if name == "small":
            base = {"hours": 0.12, "scenarios_per_recording": 4, "max_scenario_duration": 30.0}
            base.update(overrides)
            return cls(**base)
        raise ConfigError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["vehicle"] = self.vehicle.to_dict()
        out["sensors"] = self.sensors.to_dict()
        out["variation"] = self.variation.to_dict()
        out["guard"] = asdict(self.guard)
        return out

