"""The paper's maneuvers at speed, and the registry of every maneuver builder.

Each builder turns a :class:`~uahl.simulate.plans.ScenarioSpec` into a
:class:`~uahl.simulate.plans.ScenarioPlan` (:mod:`uahl.simulate.plans`): an open-loop
steering-wheel program with a speed (step steer, sine with dwell) or a path to follow by
pure pursuit with a speed reference (the rest). The low-speed half of a test-track day is
:mod:`uahl.simulate.low_speed`. Facts: ``../shared/docs/vehicle-facts.md``.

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

Every builder scales its pace with the driver's ``aggressiveness``. Reversing is not
simulated: the driver model and the reference β (atan2 of the Correvit velocity) are
defined for forward driving only.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from uahl.errors import ConfigError
from uahl.simulate.config import DEG, DURATION_RANGE, KMH, MANEUVER_NAMES, G, SimVehicle
from uahl.simulate.drivers import DriverProfile
from uahl.simulate.low_speed import LOW_SPEED_MANEUVERS
from uahl.simulate.plans import (
    AY_AIM_MAX,
    DRIVER_RATE_HZ,
    DS,
    ROBOT_STEER_RATE,
    ScenarioPlan,
    ScenarioSpec,
    closed_loop,
    limit_acceleration,
    n_driver_steps,
    open_loop,
    path_from_curvature,
    path_from_offset,
    speed_profile,
    steer_for_lateral_acceleration,
    target_ay,
)


def step_steer(spec, driver, vehicle, rng) -> ScenarioPlan:
    speed = rng.uniform(40, 80) * KMH if not spec.wet else rng.uniform(40, 70) * KMH
    ay_max = target_ay(spec, driver, rng)
    t = np.arange(n_driver_steps(spec.duration)) / DRIVER_RATE_HZ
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
    return open_loop(program, speed, spec.duration,
                      {"speed": speed, "amplitudes_deg": np.rad2deg(amplitudes).tolist()},
                      vehicle)


def sine_with_dwell(spec, driver, vehicle, rng) -> ScenarioPlan:
    speed = (60.0 if spec.wet else 80.0) * KMH
    a = steer_for_lateral_acceleration(speed, 0.3 * G, vehicle)
    # FMVSS 126 S7.5.1: 1.5 A, 2 A, ... up to the greater of 6.5 A and 270°, never
    # above 300°; here also never beyond the steer of the drivers' a_y envelope (the
    # recordings' a_y stays within 8.1 m/s²: their sine-with-dwell runs did not reach
    # the standard's top amplitudes).
    envelope = steer_for_lateral_acceleration(speed, min(AY_AIM_MAX, 0.8 * spec.friction * G),
                                              vehicle)
    top = min(max(6.5 * a, 270 * DEG), 300 * DEG, max(envelope, 1.5 * a))
    series = np.minimum(np.arange(1.5, top / a + 0.5, 0.5) * a, top)
    first = int(rng.integers(0, len(series)))
    t = np.arange(n_driver_steps(spec.duration)) / DRIVER_RATE_HZ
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
    return open_loop(program, speed, spec.duration,
                      {"speed": speed, "A_deg": float(np.rad2deg(a)),
                       "amplitudes_deg": np.rad2deg(done).tolist()}, vehicle)


def double_lane_change(spec, driver, vehicle, rng) -> ScenarioPlan:
    scale = driver.aggressiveness * (1.0 if not spec.wet else 0.8)
    speed = float(np.clip(rng.uniform(35, 55) + 25 * (scale - 0.55), 30, 70)) * KMH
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
    return closed_loop(px, py, np.full_like(px, speed), speed, spec.duration,
                        info={"speed": speed})


def slalom(spec, driver, vehicle, rng) -> ScenarioPlan:
    amp = rng.uniform(0.8, 1.4)
    ay = target_ay(spec, driver, rng) * rng.uniform(0.6, 0.95)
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
    return closed_loop(px, py, np.full_like(px, speed), speed, spec.duration,
                        info={"speed": speed, "amplitude": amp})


def constant_radius(spec, driver, vehicle, rng) -> ScenarioPlan:
    radius = float(rng.choice([15.0, 20.0, 25.0, 30.0]))
    sign = rng.choice([-1.0, 1.0])
    ay_top = min(driver.aggressiveness * spec.friction * G * rng.uniform(0.95, 1.15),
                 AY_AIM_MAX)
    start_ay = rng.uniform(0.5, 2.0)
    n = n_driver_steps(spec.duration)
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
    return closed_loop(px, py, np.full_like(px, v[0]), v[0], spec.duration,
                        speed_program=v,
                        info={"radius": radius, "direction": float(sign), "ay_top": ay_top})


def figure_eight(spec, driver, vehicle, rng) -> ScenarioPlan:
    radius = rng.uniform(10.0, 16.0)
    ay = target_ay(spec, driver, rng) * rng.uniform(0.75, 0.95)
    speed = math.sqrt(ay * radius)
    sign = rng.choice([-1.0, 1.0])
    laps = int(np.ceil(speed * spec.duration / (2 * np.pi * radius))) + 2
    segments = [(20.0, 0.0)]
    for i in range(laps):
        segments.append((2 * np.pi * radius, sign * (-1) ** i / radius))
    px, py, kappa = path_from_curvature(segments)
    v = speed_profile(kappa, ay, speed, 2.0, 4.0)
    return closed_loop(px, py, v, min(speed, 12.0), spec.duration,
                        info={"radius": radius, "speed": speed})


def track(spec, driver, vehicle, rng) -> ScenarioPlan:
    # Most track time is everyday-pace driving between the tests; 30 % is driven at the
    # driver's own limit.
    sporty = rng.random() < 0.3
    if sporty:
        a_lat = target_ay(spec, driver, rng) * rng.uniform(0.7, 1.0)
        v_max = rng.uniform(35, 85) * KMH
        a_dec = driver.max_decel * spec.friction * G * rng.uniform(0.35, 0.6)
    else:
        a_lat = rng.uniform(1.5, 3.0) * min(spec.friction, 1.0)
        v_max = rng.uniform(25, 45) * KMH
        a_dec = rng.uniform(1.5, 3.0) * min(spec.friction, 1.0)
    segments: list[tuple[float, float]] = [(30.0, 0.0)]
    length = 30.0
    need = v_max * spec.duration + 300
    while length < need:
        straight = rng.uniform(20, 150)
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
    return closed_loop(px, py, v_hard, min(v_hard[0], 15.0), spec.duration,
                        info={"a_lat": a_lat, "v_max": v_max, "sporty": sporty})


Builder = Callable[[ScenarioSpec, DriverProfile, SimVehicle, np.random.Generator], ScenarioPlan]

MANEUVERS: dict[str, Builder] = {
    "step_steer": step_steer,
    "sine_with_dwell": sine_with_dwell,
    "double_lane_change": double_lane_change,
    "slalom": slalom,
    "constant_radius": constant_radius,
    "figure_eight": figure_eight,
    "track": track,
    **LOW_SPEED_MANEUVERS,
}
"""Every builder; the names are :data:`uahl.simulate.config.MANEUVER_NAMES`, in order."""
__all__ = ["DRIVER_RATE_HZ", "DS", "DURATION_RANGE", "MANEUVERS", "MANEUVER_NAMES",
           "ROBOT_STEER_RATE", "ScenarioPlan", "ScenarioSpec", "build_plan",
           "limit_acceleration"]


def build_plan(spec: ScenarioSpec, driver: DriverProfile, vehicle: SimVehicle,
               rng: np.random.Generator) -> ScenarioPlan:
    try:
        builder = MANEUVERS[spec.maneuver]
    except KeyError:
        known = ", ".join(MANEUVERS)
        raise ConfigError(f"unknown maneuver {spec.maneuver!r}; known: {known}") from None
    return builder(spec, driver, vehicle, rng)
