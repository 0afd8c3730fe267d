"""Maneuvers: scripted steering programs and paths with speed profiles.

Each maneuver turns a :class:`ScenarioSpec` into a :class:`ScenarioPlan`: either an
open-loop steering-wheel program at the driver rate (50 Hz) with a speed reference
(step steer, sine with dwell), or a path to follow by pure pursuit with a speed reference
along the path or in time (double lane change, slalom, constant radius, figure-eight,
free track driving with braking). Facts: ``../shared/docs/vehicle-facts.md``.

- ``step_steer`` (ISO 7401): steering-wheel ramps in 0.1–0.15 s (10–90 %) to amplitudes
  giving 1 m/s² … the driver's share of μ g by linear theory, held 2.5–4 s, both ways,
  at 60–100 km/h (80 km/h typical).
- ``sine_with_dwell`` (FMVSS 126): 0.7 Hz sine, 0.5 s dwell at the second peak; A from the
  0.3 g steer of linear theory (the standard's slowly increasing steer test), amplitude
  series 1.5 A, 2 A, … up to max(6.5 A, 270°), capped at 300°; at 80 km/h (wet: 60).
- ``double_lane_change`` (ISO 3888-1): sections 15/30/25/25/15 m, offset 3.5 m,
  cosine transitions; repeated with straights in between, alternating sides.
- ``slalom``: cones every 18 m, path amplitude 0.8–1.4 m, speed from the driver's target
  lateral acceleration (peak a_y = A (π v / 18)²).
- ``constant_radius`` (ISO 4138): radius 20–80 m, speed raised in steps of 0.5 m/s²
  steady a_y, up to (slightly beyond, for the boldest drivers) the friction limit.
- ``figure_eight``: two tangent circles of radius 15–25 m at the driver's target a_y.
- ``track``: a random test-track lap of straights and turns (radius 5–150 m, including
  slow tight turns like the real sample's), speed from curvature with braking before
  turns and occasional hard straight-line braking events.

The low-speed half of a test-track day (5–20 km/h, what ReV-StED's c1/c2 samples are):

- ``slow_circle``: constant-radius circles from the car's minimum turning circle to 25 m,
  speed raised in steps (ISO 4138 at walking to town pace); at full lock β is the
  kinematic ``asin(l_r/R)``, 10° and more.
- ``slow_figure_eight``: two tangent circles of 6.3–8.5 m near the driver's lateral
  acceleration limit (up to ≈ 3.5 m/s²: Table 2's c2, slow and hard).
- ``turnaround``: U-turns at (nearly) full lock at the ends of a 25–60 m lane, approach
  and exit at 12–22 km/h.
- ``site_roads``: approach and return laps on the site's roads (25–40 km/h, junction
  turns of 6–12 m radius, stops at junctions).
- ``stop_and_go``: queueing behind other test cars: accelerate to 8–25 km/h, cruise,
  brake to a crawl (1.5–2.2 m/s), repeat.
- ``slow_slalom``: cones every 9–14 m at 2.5–5.3 m/s; ``slow_lane_change``: single lane
  changes of 3–3.5 m over 12–20 m at 10–20 km/h.

Every builder scales its pace with the driver's ``aggressiveness``. Reversing is not
simulated: the driver model and the reference β (atan2 of the Correvit velocity) are
defined for forward driving only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from uahl.errors import ConfigError
from uahl.simulate.config import (
    DEG,
    DURATION_RANGE,
    KMH,
    MANEUVER_NAMES,
    G,
    SimVehicle,
    VehicleVariation,
)
from uahl.simulate.drivers import DriverProfile

DS = 0.5
"""Path sampling, m."""
DRIVER_RATE_HZ = 50.0
CRAWL_SPEED = 1.5
"""m/s, the slowest the low-speed maneuvers drive (a 'stop' in stop and go): the Correvit's
β and the slip definitions need motion."""
SLOW_TOP_SPEED = 17.0 * KMH
"""Top of the slow maneuvers' speeds: the speedometer over-reads by up to 10 % + 4 km/h,
so 17 km/h keeps them in Table 2's v_s ≤ 20 km/h."""
P_TIGHT_CIRCLE = 0.15
"""Share of slow circles driven at (nearly) full lock: there |β| > 7.5°, ReV-StED's rare
long tail."""
ROBOT_STEER_RATE = 1200 * DEG
"""Scripted maneuvers are steered as by a steering robot / trained test driver."""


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


def _n_driver_steps(duration: float) -> int:
    return int(round(duration * DRIVER_RATE_HZ)) + 2


def _closed_loop(x, y, v_path, initial_speed, duration, *, speed_program=None,
                 info=None, preview_scale: float = 1.0) -> ScenarioPlan:
    n = _n_driver_steps(duration)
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


def _open_loop(program: np.ndarray, speed: float, duration: float, info: dict,
               vehicle: SimVehicle) -> ScenarioPlan:
    n = _n_driver_steps(duration)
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


def _target_ay(spec: ScenarioSpec, driver: DriverProfile, rng: np.random.Generator) -> float:
    """The driver's lateral-acceleration goal: μ as perceived (±10 %) times aggressiveness."""
    return driver.aggressiveness * spec.friction * G * rng.uniform(0.9, 1.1)


def step_steer(spec, driver, vehicle, rng) -> ScenarioPlan:
    speed = rng.uniform(60, 100) * KMH if not spec.wet else rng.uniform(50, 80) * KMH
    ay_max = _target_ay(spec, driver, rng)
    t = np.arange(_n_driver_steps(spec.duration)) / DRIVER_RATE_HZ
    program = np.zeros_like(t)
    start = rng.uniform(1.5, 3.0)
    amplitudes = []
    while start < spec.duration:
        ay = rng.uniform(1.0, max(ay_max, 1.5)) * rng.choice([-1.0, 1.0])
        amp = steer_for_lateral_acceleration(speed, ay, vehicle)
        ramp = rng.uniform(0.1, 0.15) / 0.8  # 10–90 % in 0.1–0.15 s
        hold = rng.uniform(2.5, 4.0)
        up = np.clip((t - start) / ramp, 0, 1)
        down = np.clip((t - start - ramp - hold) / ramp, 0, 1)
        program += amp * (up - down)
        amplitudes.append(amp)
        start += 2 * ramp + hold + rng.uniform(2.5, 4.0)
    return _open_loop(program, speed, spec.duration,
                      {"speed": speed, "amplitudes_deg": np.rad2deg(amplitudes).tolist()},
                      vehicle)


def sine_with_dwell(spec, driver, vehicle, rng) -> ScenarioPlan:
    speed = (60.0 if spec.wet else 80.0) * KMH
    a = steer_for_lateral_acceleration(speed, 0.3 * G, vehicle)
    # FMVSS 126 S7.5.1: 1.5 A, 2 A, ... up to the greater of 6.5 A and 270°, never
    # above 300°.
    top = min(max(6.5 * a, 270 * DEG), 300 * DEG)
    series = np.minimum(np.arange(1.5, top / a + 0.5, 0.5) * a, top)
    first = int(rng.integers(0, len(series)))
    t = np.arange(_n_driver_steps(spec.duration)) / DRIVER_RATE_HZ
    program = np.zeros_like(t)
    f = 0.7
    start = rng.uniform(2.0, 3.0)
    i = first
    done = []
    while start + 2.5 < spec.duration:
        amp = series[i % len(series)] * rng.choice([-1.0, 1.0])
        tau = t - start
        q = 0.75 / f
        part1 = (tau >= 0) & (tau < q)
        dwell = (tau >= q) & (tau < q + 0.5)
        part2 = (tau >= q + 0.5) & (tau < 1.0 / f + 0.5)
        program[part1] = amp * np.sin(2 * np.pi * f * tau[part1])
        program[dwell] = -amp
        program[part2] = amp * np.sin(2 * np.pi * f * (tau[part2] - 0.5))
        done.append(amp)
        start += 1.0 / f + 0.5 + rng.uniform(4.0, 5.5)
        i += 1
    return _open_loop(program, speed, spec.duration,
                      {"speed": speed, "A_deg": float(np.rad2deg(a)),
                       "amplitudes_deg": np.rad2deg(done).tolist()}, vehicle)


def double_lane_change(spec, driver, vehicle, rng) -> ScenarioPlan:
    scale = driver.aggressiveness * (1.0 if not spec.wet else 0.8)
    speed = float(np.clip(rng.uniform(50, 70) + 25 * (scale - 0.55), 45, 90)) * KMH
    xs, ys = [0.0], [0.0]
    x = rng.uniform(40, 80)
    xs.append(x)
    ys.append(0.0)
    side = rng.choice([-1.0, 1.0])
    while x < speed * spec.duration + 300:
        # ISO 3888-1: 15 m entry lane, 30 m transition, 25 m lane, 25 m back, 15 + 15 m.
        for length, target in ((15, 0.0), (30, 3.5), (25, 3.5), (25, 0.0), (30, 0.0)):
            seg = np.linspace(0, 1, int(length / DS) + 1)[1:]
            y_from = ys[-1]
            xs.extend(x + seg * length)
            ys.extend(y_from + (side * target - y_from) * 0.5 * (1 - np.cos(np.pi * seg)))
            x += length
        gap = rng.uniform(60, 140)
        xs.append(x + gap)
        ys.append(0.0)
        x += gap
        side = -side if rng.random() < 0.7 else side
    px, py, _ = path_from_offset(np.array(xs), np.array(ys))
    return _closed_loop(px, py, np.full_like(px, speed), speed, spec.duration,
                        info={"speed": speed})


def slalom(spec, driver, vehicle, rng) -> ScenarioPlan:
    amp = rng.uniform(0.8, 1.4)
    ay = _target_ay(spec, driver, rng) * rng.uniform(0.6, 0.95)
    speed = float(np.clip(18.0 / np.pi * math.sqrt(ay / amp), 8.0, 22.0))
    xs, ys = [0.0], [0.0]
    x = rng.uniform(30, 60)
    while x < speed * spec.duration + 300:
        n_cones = int(rng.integers(6, 12))
        seg = np.arange(0, n_cones * 18.0 + DS, DS)
        sign = rng.choice([-1.0, 1.0])
        # Half a period of easing in/out keeps the entry and exit steering bounded.
        env = np.clip(np.minimum(seg, seg[-1] - seg) / 18.0, 0, 1)
        xs.extend(x + seg)
        ys.extend(sign * amp * env * np.sin(np.pi * seg / 18.0))
        x += seg[-1]
        gap = rng.uniform(50, 100)
        xs.append(x + gap)
        ys.append(0.0)
        x += gap
    px, py, _ = path_from_offset(np.array(xs), np.array(ys))
    return _closed_loop(px, py, np.full_like(px, speed), speed, spec.duration,
                        info={"speed": speed, "amplitude": amp})


def constant_radius(spec, driver, vehicle, rng) -> ScenarioPlan:
    radius = float(rng.choice([20.0, 30.0, 40.0, 50.0, 60.0, 80.0]))
    sign = rng.choice([-1.0, 1.0])
    ay_top = driver.aggressiveness * spec.friction * G * rng.uniform(0.95, 1.15)
    start_ay = rng.uniform(0.5, 2.0)
    n = _n_driver_steps(spec.duration)
    t = np.arange(n) / DRIVER_RATE_HZ
    hold = spec.duration / max((ay_top - start_ay) / 0.5 + 1, 1)
    hold = float(np.clip(hold, 3.0, 8.0))
    ay = np.minimum(start_ay + 0.5 * np.floor(np.maximum(t - 4.0, 0) / hold), ay_top)
    v = np.sqrt(ay * radius)
    # Ramps of 1 s between the steps (the driver eases the throttle).
    kernel = np.ones(int(DRIVER_RATE_HZ)) / DRIVER_RATE_HZ
    v = np.convolve(np.concatenate([np.full(len(kernel), v[0]), v]), kernel, "same")[
        len(kernel):
    ]
    laps = int(np.ceil(np.sum(v) / DRIVER_RATE_HZ / (2 * np.pi * radius))) + 2
    px, py, _ = path_from_curvature(
        [(25.0, 0.0), (0.25 * np.pi * radius, sign / radius * 0.5),
         (laps * 2 * np.pi * radius, sign / radius)]
    )
    return _closed_loop(px, py, np.full_like(px, v[0]), v[0], spec.duration,
                        speed_program=v,
                        info={"radius": radius, "direction": float(sign), "ay_top": ay_top})


def figure_eight(spec, driver, vehicle, rng) -> ScenarioPlan:
    radius = rng.uniform(15.0, 25.0)
    ay = _target_ay(spec, driver, rng) * rng.uniform(0.75, 0.95)
    speed = math.sqrt(ay * radius)
    sign = rng.choice([-1.0, 1.0])
    laps = int(np.ceil(speed * spec.duration / (2 * np.pi * radius))) + 2
    segments = [(20.0, 0.0)]
    for i in range(laps):
        segments.append((2 * np.pi * radius, sign * (-1) ** i / radius))
    px, py, kappa = path_from_curvature(segments)
    v = speed_profile(kappa, ay, speed, 2.0, 4.0)
    return _closed_loop(px, py, v, min(speed, 12.0), spec.duration,
                        info={"radius": radius, "speed": speed})


def track(spec, driver, vehicle, rng) -> ScenarioPlan:
    # Most track time is everyday-pace driving between the tests; 30 % is driven at the
    # driver's own limit.
    sporty = rng.random() < 0.3
    if sporty:
        a_lat = _target_ay(spec, driver, rng) * rng.uniform(0.7, 1.0)
        v_max = rng.uniform(70, 120) * KMH
        a_dec = driver.max_decel * spec.friction * G * rng.uniform(0.35, 0.6)
    else:
        a_lat = rng.uniform(1.5, 3.0) * min(spec.friction, 1.0)
        v_max = rng.uniform(40, 80) * KMH
        a_dec = rng.uniform(1.5, 3.0) * min(spec.friction, 1.0)
    segments: list[tuple[float, float]] = [(30.0, 0.0)]
    length = 30.0
    need = v_max * spec.duration + 300
    while length < need:
        straight = rng.uniform(30, 220)
        u = rng.random()
        if u < 0.15:  # slow tight turn (parking-lot / hairpin, as in the real sample)
            radius = rng.uniform(4.8, 9.0)
        else:
            radius = float(np.exp(rng.uniform(np.log(12.0), np.log(150.0))))
        angle = rng.uniform(40, 200) * DEG
        turn = radius * angle
        sign = rng.choice([-1.0, 1.0])
        # Clothoid-like entry/exit: half-curvature quarters.
        segments += [(straight, 0.0), (0.15 * turn, 0.5 * sign / radius),
                     (0.7 * turn, sign / radius), (0.15 * turn, 0.5 * sign / radius)]
        length += straight + turn
    px, py, kappa = path_from_curvature(segments)
    v = speed_profile(kappa, a_lat, v_max, 2.5, a_dec)
    # Hard straight-line braking events on some long straights.
    n_events = int(rng.integers(1, 4)) if sporty else int(rng.integers(0, 2))
    for _ in range(n_events):
        at = int(rng.uniform(0.1, 0.9) * len(v))
        drop = rng.uniform(0.3, 0.7)
        width = int(rng.uniform(30, 70) / DS)
        window = slice(at, min(at + width, len(v)))
        v[window] = np.minimum(v[window], drop * v[at])
    hard = driver.max_decel * spec.friction * G * (0.9 if sporty else 0.5)
    v_hard = limit_acceleration(v, 2.5, hard)
    return _closed_loop(px, py, v_hard, min(v_hard[0], 15.0), spec.duration,
                        info={"a_lat": a_lat, "v_max": v_max, "sporty": sporty})


def _pace(driver: DriverProfile, lo: float, hi: float, rng: np.random.Generator) -> float:
    """A speed in [lo, hi] (m/s) by the driver's style: calm drivers at the low end."""
    u = (driver.aggressiveness - 0.45) / 0.55 * rng.uniform(0.75, 1.15)
    return float(lo + (hi - lo) * np.clip(u, 0.0, 1.0))


def _slow_ay(spec: ScenarioSpec, driver: DriverProfile, rng: np.random.Generator) -> float:
    """The lateral acceleration a driver accepts at parking-lot pace, m/s² (1.3 … 4)."""
    return driver.aggressiveness * rng.uniform(2.4, 4.6) * min(spec.friction, 1.0)


def slow_circle(spec, driver, vehicle, rng) -> ScenarioPlan:
    """Half-lap speed steps up to the driver's a_y (ISO 4138 at parking-lot pace); with
    probability P_TIGHT_CIRCLE the driver then winds in to (nearly) full lock."""
    r_min = vehicle.min_turning_radius
    radius = float(np.exp(rng.uniform(np.log(max(6.5, 1.6 * r_min)), np.log(15.0))))
    sign = float(rng.choice([-1.0, 1.0]))
    ay_top = _slow_ay(spec, driver, rng)
    v_top = min(math.sqrt(ay_top * radius), SLOW_TOP_SPEED)
    v_lo = min(rng.uniform(5.0, 8.0) * KMH, 0.8 * v_top)
    half = np.pi * radius
    # Half-laps that fit the scenario (the driver eases between levels: ≈ 70 % of the mean).
    n_half = max(int(np.ceil(0.35 * (v_lo + v_top) * spec.duration / half)), 1)
    levels = np.linspace(v_lo, v_top, n_half)
    segments = [(15.0, 0.0), (0.5 * half, 0.5 * sign / radius)]
    speeds = [v_lo, v_lo]
    tight = rng.random() < P_TIGHT_CIRCLE
    if tight:  # the last ≈ 25–40 % of the time at full lock
        r_t = r_min * rng.uniform(1.0, 1.15)
        v_t = min(v_lo, math.sqrt(ay_top * r_t))
        n_half = max(int(np.floor(n_half * rng.uniform(0.5, 0.7))), 1)
        levels = levels[:n_half]
    segments += [(half, sign / radius)] * n_half
    speeds += list(levels)
    if tight:
        segments += [(0.25 * half, sign / (0.5 * (radius + r_t)))]
        segments += [(2 * np.pi * r_t, sign / r_t)] * 8
        speeds += [v_t] * 9
    else:
        segments += [(half, sign / radius)] * 4
        speeds += [v_top] * 4
    px, py, v = _segments_with_speeds(segments, speeds, 0.8, 1.5)
    return _closed_loop(px, py, v, v_lo, spec.duration, preview_scale=0.6,
                        info={"radius": radius, "direction": sign, "v_top": v_top,
                              "full_lock": bool(tight)})


def slow_figure_eight(spec, driver, vehicle, rng) -> ScenarioPlan:
    radius = rng.uniform(max(1.6 * vehicle.min_turning_radius, 6.3), 8.5)
    ay = driver.aggressiveness * rng.uniform(3.2, 4.2) * min(spec.friction, 1.0)
    speed = float(np.clip(math.sqrt(ay * radius), 2.0, SLOW_TOP_SPEED))
    sign = float(rng.choice([-1.0, 1.0]))
    laps = int(np.ceil(speed * spec.duration / (2 * np.pi * radius))) + 2
    # The crossing is a clothoid (curvature ramps over a sixth of a lap), as driven.
    ramp = [(np.pi * radius / 3.0 / 6.0, (1.0 - (2 * k + 1) / 6.0) / radius) for k in range(6)]
    segments = [(15.0, 0.0), (0.25 * np.pi * radius, 0.5 * sign / radius)]
    for i in range(laps):
        sg = sign * (-1) ** i
        segments += [(2 * np.pi * radius * 5.0 / 6.0, sg / radius)]
        segments += [(length, sg * k) for length, k in ramp]
    px, py, _ = path_from_curvature(segments)
    v = limit_acceleration(np.full_like(px, speed), 1.5, 2.5)
    return _closed_loop(px, py, v, speed, spec.duration, preview_scale=0.6,
                        info={"radius": radius, "speed": speed})


def turnaround(spec, driver, vehicle, rng) -> ScenarioPlan:
    v_lane = _pace(driver, 12.0 * KMH, 22.0 * KMH, rng)
    segments: list[tuple[float, float]] = [(20.0, 0.0)]
    speeds = [v_lane]
    length = 20.0
    radii = []
    while length < v_lane * spec.duration + 100.0:
        radius = vehicle.min_turning_radius * rng.uniform(1.0, 1.6)
        sign = float(rng.choice([-1.0, 1.0]))
        v_turn = min(_pace(driver, 6.0 * KMH, 14.0 * KMH, rng),
                     math.sqrt(_slow_ay(spec, driver, rng) * radius))
        lane = rng.uniform(25.0, 60.0)
        segments += [(np.pi * radius, sign / radius), (lane, 0.0)]
        speeds += [v_turn, v_lane]
        length += np.pi * radius + lane
        radii.append(radius)
    px, py, v = _segments_with_speeds(segments, speeds)
    return _closed_loop(px, py, v, v[0], spec.duration, preview_scale=0.6,
                        info={"lane_speed": v_lane, "radii": radii})


def _segments_with_speeds(segments: list[tuple[float, float]], speeds: list[float],
                          a_acc: float = 1.5, a_dec: float = 2.5):
    """Path of ``(length, curvature)`` segments driven at one speed each (then limited to
    ``a_acc``/``a_dec`` m/s² along the path); returns x, y, v."""
    px, py, _ = path_from_curvature(segments)
    v = np.concatenate([np.full(max(int(round(length / DS)), 1), speed)
                        for (length, _), speed in zip(segments, speeds, strict=True)])
    return px, py, limit_acceleration(v[: len(px)], a_acc, a_dec)


def site_roads(spec, driver, vehicle, rng) -> ScenarioPlan:
    v_road = _pace(driver, 20.0 * KMH, 32.0 * KMH, rng)
    a_lat = _slow_ay(spec, driver, rng) * 0.6
    segments: list[tuple[float, float]] = [(20.0, 0.0)]
    speeds = [v_road]
    length = 20.0
    while length < v_road * spec.duration + 100.0:
        straight = rng.uniform(40.0, 200.0)
        if rng.random() < 0.5:  # a junction: 90° turn, often from a stop
            radius = rng.uniform(6.0, 12.0)
            angle = 90.0 * DEG
            v_turn = min(math.sqrt(a_lat * radius), _pace(driver, 9.0 * KMH, 16.0 * KMH, rng))
            if rng.random() < 0.5:
                segments.append((3.0, 0.0))
                speeds.append(CRAWL_SPEED)
        else:
            radius = rng.uniform(15.0, 80.0)
            angle = rng.uniform(20.0, 90.0) * DEG
            v_turn = min(math.sqrt(a_lat * radius), v_road)
        sign = float(rng.choice([-1.0, 1.0]))
        segments += [(radius * angle, sign / radius), (straight, 0.0)]
        speeds += [v_turn, v_road]
        length += radius * angle + straight
    px, py, v = _segments_with_speeds(segments, speeds, 1.5, 2.0)
    return _closed_loop(px, py, v, v[0], spec.duration, info={"road_speed": v_road})


def stop_and_go(spec, driver, vehicle, rng) -> ScenarioPlan:
    n = _n_driver_steps(spec.duration)
    v = np.empty(0)
    while len(v) < n:
        top = _pace(driver, 6.0 * KMH, 20.0 * KMH, rng)
        stop = rng.uniform(CRAWL_SPEED, 2.2)
        accel, decel = rng.uniform(1.0, 2.0), rng.uniform(1.0, 2.5)
        phases = [np.linspace(stop, top, int((top - stop) / accel * DRIVER_RATE_HZ) + 2),
                  np.full(int(rng.uniform(3.0, 10.0) * DRIVER_RATE_HZ), top),
                  np.linspace(top, stop, int((top - stop) / decel * DRIVER_RATE_HZ) + 2),
                  np.full(int(rng.uniform(1.0, 3.0) * DRIVER_RATE_HZ), stop)]
        v = np.concatenate([v, *phases])
    v = v[:n]
    segments: list[tuple[float, float]] = [(20.0, 0.0)]
    length, need = 20.0, float(np.sum(v)) / DRIVER_RATE_HZ + 100.0
    while length < need:
        straight, radius = rng.uniform(30.0, 120.0), rng.uniform(40.0, 200.0)
        arc = radius * rng.uniform(10.0, 40.0) * DEG
        segments += [(straight, 0.0), (arc, float(rng.choice([-1.0, 1.0])) / radius)]
        length += straight + arc
    px, py, _ = path_from_curvature(segments)
    return _closed_loop(px, py, np.full_like(px, v[0]), v[0], spec.duration,
                        speed_program=v, info={})


def slow_slalom(spec, driver, vehicle, rng) -> ScenarioPlan:
    pitch = rng.uniform(9.0, 14.0)
    amp = rng.uniform(0.6, 1.2)
    ay = _slow_ay(spec, driver, rng) * rng.uniform(0.5, 0.8)
    speed = float(np.clip(pitch / np.pi * math.sqrt(ay / amp), 2.5, SLOW_TOP_SPEED))
    xs, ys = [0.0], [0.0]
    x = rng.uniform(20.0, 40.0)
    while x < speed * spec.duration + 200:
        seg = np.arange(0, int(rng.integers(6, 12)) * pitch + DS, DS)
        env = np.clip(np.minimum(seg, seg[-1] - seg) / pitch, 0, 1)
        xs.extend(x + seg)
        ys.extend(float(rng.choice([-1.0, 1.0])) * amp * env * np.sin(np.pi * seg / pitch))
        x += seg[-1] + rng.uniform(30.0, 60.0)
        xs.append(x)
        ys.append(0.0)
    px, py, _ = path_from_offset(np.array(xs), np.array(ys))
    return _closed_loop(px, py, np.full_like(px, speed), speed, spec.duration,
                        preview_scale=0.7, info={"speed": speed, "pitch": pitch,
                                                 "amplitude": amp})


def slow_lane_change(spec, driver, vehicle, rng) -> ScenarioPlan:
    speed = _pace(driver, 10.0 * KMH, SLOW_TOP_SPEED, rng)
    xs, ys = [0.0], [0.0]
    x, lane = rng.uniform(20.0, 40.0), 0.0
    while x < speed * spec.duration + 200:
        length = rng.uniform(12.0, 20.0)
        target = 0.0 if lane != 0.0 else float(rng.choice([-1.0, 1.0])) * rng.uniform(3.0, 3.5)
        seg = np.linspace(0, 1, int(length / DS) + 1)[1:]
        xs.extend(x + seg * length)
        ys.extend(lane + (target - lane) * 0.5 * (1 - np.cos(np.pi * seg)))
        x, lane = x + length, target
        x += rng.uniform(15.0, 40.0)
        xs.append(x)
        ys.append(lane)
    px, py, _ = path_from_offset(np.array(xs), np.array(ys))
    return _closed_loop(px, py, np.full_like(px, speed), speed, spec.duration,
                        preview_scale=0.8, info={"speed": speed})




Builder = Callable[[ScenarioSpec, DriverProfile, SimVehicle, np.random.Generator], ScenarioPlan]

MANEUVERS: dict[str, Builder] = {
    "step_steer": step_steer,
    "sine_with_dwell": sine_with_dwell,
    "double_lane_change": double_lane_change,
    "slalom": slalom,
    "constant_radius": constant_radius,
    "figure_eight": figure_eight,
    "track": track,
    "slow_circle": slow_circle,
    "slow_figure_eight": slow_figure_eight,
    "turnaround": turnaround,
    "site_roads": site_roads,
    "stop_and_go": stop_and_go,
    "slow_slalom": slow_slalom,
    "slow_lane_change": slow_lane_change,
}
"""Every builder; the names are :data:`uahl.simulate.config.MANEUVER_NAMES`, in order."""
__all__ = ["DURATION_RANGE", "MANEUVERS", "MANEUVER_NAMES", "ScenarioPlan", "ScenarioSpec",
           "build_plan"]


def build_plan(spec: ScenarioSpec, driver: DriverProfile, vehicle: SimVehicle,
               rng: np.random.Generator) -> ScenarioPlan:
    try:
        builder = MANEUVERS[spec.maneuver]
    except KeyError:
        known = ", ".join(MANEUVERS)
        raise ConfigError(f"unknown maneuver {spec.maneuver!r}; known: {known}") from None
    return builder(spec, driver, vehicle, rng)
