"""What a maneuver hands the integrator, and the path and speed tools every maneuver uses.

A maneuver turns a :class:`ScenarioSpec` into a :class:`ScenarioPlan`: either an open-loop
steering-wheel program at the driver rate (50 Hz) with a speed reference, or a path to
follow by pure pursuit with a speed reference along the path or in time. The builders
live in :mod:`uahl.simulate.maneuvers` (the paper's maneuvers at speed) and
:mod:`uahl.simulate.low_speed` (the low-speed half of a test-track day).

The drivers' aims stay inside the real car's envelope (docs/simulate.md, "The real car's
envelope"): no scenario aims for more steady lateral acceleration than
:data:`AY_AIM_MAX` or, in the slow turns, more yaw rate than :data:`YAW_RATE_AIM_MAX`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uahl.simulate.config import DEG, KMH, G, SimVehicle, VehicleVariation
from uahl.simulate.drivers import DriverProfile

DS = 0.5
"""Path sampling, m."""
DRIVER_RATE_HZ = 50.0
CRAWL_SPEED = 1.5
"""m/s, the slowest the low-speed maneuvers drive (a 'stop' in stop and go): the Correvit's
β and the slip definitions need motion."""
ROBOT_STEER_RATE = 1200 * DEG
"""Scripted maneuvers are steered as by a steering robot / trained test driver."""
AY_AIM_MAX = 7.0
"""m/s², the most steady CoG lateral acceleration any driver aims for. ReV-StED's a_y
sensor never read more than 8.1 m/s² in 5 h (revsted-facts: −7.4 … +8.1 over all pieces);
the sensor adds the roll term g sin φ (≈ 0.09 a_y at 5 °/g) and a road bank, so 7 m/s² at
the CoG keeps the simulated sensor inside 8.6 m/s² with transient overshoot."""
YAW_RATE_AIM_MAX = 55.0 * DEG
"""rad/s, the most yaw rate a driver turns with at parking-lot pace (U-turns, junctions):
ReV-StED's yaw rate stays within −66.6 … +64.0 °/s; the slow turns near full lock set it."""


@dataclass(frozen=True)
class ScenarioSpec:
    """What to simulate: one contiguous maneuver segment."""

    scenario_id: str
    maneuver: str
    driver: str
    friction: float
    wet: bool
    duration: float
    seed: int
    """Entropy of this scenario's own random generator."""
    variation: VehicleVariation = VehicleVariation()
    """Tyre state, payload and road of this scenario (default: nominal car, flat road)."""


@dataclass
class ScenarioPlan:
    """The driver's task. Arrays at the driver rate (50 Hz) or along the path (every DS)."""

    initial_speed: float
    closed_loop: bool
    path_x: np.ndarray
    path_y: np.ndarray
    path_speed: np.ndarray
    """Reference speed along the path, m/s."""
    steer_program: np.ndarray
    """Open-loop steering-wheel angle program at 50 Hz, rad (zeros when closed-loop)."""
    speed_program: np.ndarray
    """Reference speed in time at 50 Hz, m/s (used when ``speed_from_path`` is False)."""
    speed_from_path: bool
    steer_rate_limit: float
    info: dict = field(default_factory=dict)
    driver_noise: bool = True
    """Add the driver's slow steering wander (off for replays of measured steering)."""
    preview_scale: float = 1.0
    """Multiplies the driver's pure-pursuit look-ahead (tight low-speed paths: < 1)."""


def steer_for_lateral_acceleration(speed: float, ay: float, vehicle: SimVehicle) -> float:
    """Steering-wheel angle for a steady ``ay`` at ``speed`` by linear single-track theory."""
    p = vehicle.params
    delta = (p.wheelbase + p.understeer_gradient() * speed**2) * ay / speed**2
    return p.steering_ratio * delta


def path_from_curvature(segments: list[tuple[float, float]], x0: float = 0.0,
                        y0: float = 0.0, psi0: float = 0.0) -> tuple[np.ndarray, ...]:
    """Integrate ``(length, curvature)`` segments into points every DS; returns x, y, κ."""
    kappa = np.concatenate([np.full(max(int(round(length / DS)), 1), k) for length, k in segments])
    psi = psi0 + np.concatenate([[0.0], np.cumsum(kappa[:-1] * DS)])
    # Midpoint heading per interval keeps circles closed to second order.
    psi_mid = psi + 0.5 * kappa * DS
    x = x0 + np.concatenate([[0.0], np.cumsum(np.cos(psi_mid[:-1]) * DS)])
    y = y0 + np.concatenate([[0.0], np.cumsum(np.sin(psi_mid[:-1]) * DS)])
    return x, y, kappa


def path_from_offset(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """Resample a lateral-offset path y(x) every DS of arc length; returns x, y, κ."""
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    grid = np.arange(0.0, s[-1], DS)
    xs, ys = np.interp(grid, s, x), np.interp(grid, s, y)
    dx, dy = np.gradient(xs, DS), np.gradient(ys, DS)
    ddx, ddy = np.gradient(dx, DS), np.gradient(dy, DS)
    kappa = (dx * ddy - dy * ddx) / np.maximum((dx * dx + dy * dy) ** 1.5, 1e-9)
    return xs, ys, kappa


def speed_profile(kappa: np.ndarray, a_lat: float, v_max: float, a_acc: float,
                  a_dec: float) -> np.ndarray:
    """Speed along a path: curvature limit ``sqrt(a_lat/|κ|)`` (and walking pace in very
    tight turns), then backward (braking) and forward (acceleration) passes."""
    k = np.abs(kappa)
    # Smooth the curvature over ±5 m so that corner entries are anticipated.
    width = int(5.0 / DS)
    kernel = np.ones(2 * width + 1) / (2 * width + 1)
    k = np.maximum(k, np.convolve(k, kernel, mode="same"))
    v = np.minimum(v_max, np.sqrt(a_lat / np.maximum(k, 1e-6)))
    # Tight turns (R < 10 m) are driven at parking-lot pace, as in the real sample.
    v = np.minimum(v, np.maximum(0.75 / np.maximum(k, 1e-6), 2.5))
    return limit_acceleration(v, a_acc, a_dec)


def limit_acceleration(v: np.ndarray, a_acc: float, a_dec: float) -> np.ndarray:
    """Largest speed profile ≤ ``v`` that brakes at most ``a_dec`` and accelerates at most
    ``a_acc`` (m/s²) along the path.

    In u = v² the passes u[i] = min(u[i], u[i±1] + 2 a ds) are min-plus recurrences with
    the closed form u[i] = min_j (u[j] + 2 a ds |i − j|) over j ahead (braking) or behind
    (acceleration): a running minimum, so no Python loop over the path.
    """
    u = np.asarray(v, dtype=float) ** 2
    idx = np.arange(len(u))
    c = 2 * a_dec * DS
    u = np.minimum.accumulate((u + c * idx)[::-1])[::-1] - c * idx
    c = 2 * a_acc * DS
    u = np.minimum.accumulate(u - c * idx) + c * idx
    return np.sqrt(np.maximum(u, 0.0))


def segments_with_speeds(segments: list[tuple[float, float]], speeds: list[float],
                         a_acc: float = 1.5, a_dec: float = 2.5):
    """Path of ``(length, curvature)`` segments driven at one speed each (then limited to
    ``a_acc``/``a_dec`` m/s² along the path); returns x, y, v."""
    px, py, _ = path_from_curvature(segments)
    v = np.concatenate([np.full(max(int(round(length / DS)), 1), speed)
                        for (length, _), speed in zip(segments, speeds, strict=True)])
    return px, py, limit_acceleration(v[: len(px)], a_acc, a_dec)


def n_driver_steps(duration: float) -> int:
    return int(round(duration * DRIVER_RATE_HZ)) + 2


def closed_loop(x, y, v_path, initial_speed, duration, *, speed_program=None,
                info=None, preview_scale: float = 1.0) -> ScenarioPlan:
    """A path to follow by pure pursuit, the speed along it (or ``speed_program`` in time)."""
    n = n_driver_steps(duration)
    return ScenarioPlan(
        preview_scale=preview_scale,
        initial_speed=float(initial_speed),
        closed_loop=True,
        path_x=np.asarray(x, float),
        path_y=np.asarray(y, float),
        path_speed=np.asarray(v_path, float),
        steer_program=np.zeros(n),
        speed_program=np.zeros(n) if speed_program is None else speed_program[:n],
        speed_from_path=speed_program is None,
        steer_rate_limit=0.0,
        info=info or {},
    )


def open_loop(program: np.ndarray, speed: float, duration: float, info: dict,
              vehicle: SimVehicle) -> ScenarioPlan:
    """A steering-wheel program (clipped to full lock) at a constant speed, straight ahead."""
    n = n_driver_steps(duration)
    if len(program) < n:
        program = np.concatenate([program, np.zeros(n - len(program))])
    length = speed * duration + 200.0
    x = np.arange(0.0, length, DS)
    return ScenarioPlan(
        initial_speed=speed,
        closed_loop=False,
        path_x=x,
        path_y=np.zeros_like(x),
        path_speed=np.full_like(x, speed),
        steer_program=np.clip(program[:n], -vehicle.max_steering_wheel_angle,
                              vehicle.max_steering_wheel_angle),
        speed_program=np.full(n, speed),
        speed_from_path=False,
        steer_rate_limit=ROBOT_STEER_RATE,
        info=info,
    )


def target_ay(spec: ScenarioSpec, driver: DriverProfile, rng: np.random.Generator) -> float:
    """The driver's lateral-acceleration goal: μ as perceived (±10 %) times aggressiveness,
    never above :data:`AY_AIM_MAX`."""
    return min(driver.aggressiveness * spec.friction * G * rng.uniform(0.9, 1.1), AY_AIM_MAX)


def pace(driver: DriverProfile, lo: float, hi: float, rng: np.random.Generator) -> float:
    """A speed in [lo, hi] (m/s) by the driver's style: calm drivers at the low end."""
    u = (driver.aggressiveness - 0.45) / 0.55 * rng.uniform(0.75, 1.15)
    return float(lo + (hi - lo) * np.clip(u, 0.0, 1.0))


def turn_speed(radius: float, ay: float, v_max: float) -> float:
    """Speed through a slow turn of ``radius``: the driver's a_y, ``v_max``, and at most
    :data:`YAW_RATE_AIM_MAX` of yaw rate, m/s."""
    return min(math.sqrt(ay * radius), v_max, YAW_RATE_AIM_MAX * radius)


__all__ = [
    "AY_AIM_MAX", "CRAWL_SPEED", "DRIVER_RATE_HZ", "DS", "KMH", "ROBOT_STEER_RATE",
    "YAW_RATE_AIM_MAX", "ScenarioPlan", "ScenarioSpec", "closed_loop", "limit_acceleration",
    "n_driver_steps", "open_loop", "pace", "path_from_curvature", "path_from_offset",
    "segments_with_speeds", "speed_profile", "steer_for_lateral_acceleration", "target_ay",
    "turn_speed",
]
