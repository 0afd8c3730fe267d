"""The low-speed half of a test-track day (5–20 km/h): what ReV-StED's c1/c2 samples are.

- ``slow_circle``: constant-radius circles from 6.5 to 15 m, speed raised in half-lap
  steps (ISO 4138 at walking to town pace); some wind in to (nearly) full lock, where β
  is the kinematic ``asin(l_r/R)``, the benchmark's |β| > 7.5° tail.
- ``slow_figure_eight``: two tangent circles of 6.3–8.5 m near the driver's lateral
  acceleration limit (up to ≈ 3.5 m/s²: Table 2's c2, slow and hard).
- ``turnaround``: U-turns at (nearly) full lock at the ends of a 25–60 m lane, approach
  and exit at 12–22 km/h.
- ``site_roads``: approach and return laps on the site's roads (20–32 km/h, junction
  turns of 6–12 m radius, often from a crawl).
- ``stop_and_go``: queueing behind other test cars: accelerate to 6–20 km/h, cruise,
  brake to a crawl (1.5–2.2 m/s), repeat.
- ``slow_slalom``: cones every 9–14 m at 2.5–4.7 m/s; ``slow_lane_change``: single lane
  changes of 3–3.5 m over 12–20 m at 10–17 km/h.

Every builder scales its pace with the driver's ``aggressiveness``. The tight paths use a
shorter pure-pursuit look-ahead (× 0.6–0.8).
"""

from __future__ import annotations

import math

import numpy as np

from uahl.simulate.config import DEG, KMH
from uahl.simulate.plans import (
    CRAWL_SPEED,
    DRIVER_RATE_HZ,
    DS,
    ScenarioPlan,
    ScenarioSpec,
    closed_loop,
    limit_acceleration,
    n_driver_steps,
    pace,
    path_from_curvature,
    path_from_offset,
    segments_with_speeds,
    turn_speed,
)

SLOW_TOP_SPEED = 17.0 * KMH
"""Top of the slow maneuvers' speeds: the speedometer over-reads by up to 10 % + 4 km/h,
so 17 km/h keeps them in Table 2's v_s ≤ 20 km/h."""
P_TIGHT_CIRCLE = 0.15
LOCK_CIRCLE_MIN_SPEED = 2.0
"""m/s, the slowest a slow circle is driven at (nearly) full lock."""
"""Share of slow circles driven at (nearly) full lock: there |β| > 7.5°, ReV-StED's rare
long tail."""


def slow_ay(spec: ScenarioSpec, driver, rng: np.random.Generator) -> float:
    """The lateral acceleration a driver accepts at parking-lot pace, m/s² (1.3 … 4)."""
    return driver.aggressiveness * rng.uniform(2.4, 4.6) * min(spec.friction, 1.0)


def slow_circle(spec, driver, vehicle, rng) -> ScenarioPlan:
    """Half-lap speed steps up to the driver's a_y (ISO 4138 at parking-lot pace); with
    probability P_TIGHT_CIRCLE the driver then winds in to (nearly) full lock."""
    r_min = vehicle.min_turning_radius
    radius = float(np.exp(rng.uniform(np.log(max(6.5, 1.6 * r_min)), np.log(15.0))))
    sign = float(rng.choice([-1.0, 1.0]))
    ay_top = slow_ay(spec, driver, rng)
    v_top = turn_speed(radius, ay_top, SLOW_TOP_SPEED)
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
        # Not below 2 m/s at the lock: slower, the Correvit's 0.01 m/s noise alone moves the
        # reference β by more than 0.3° (the car's β there is its kinematic 14°).
        v_t = turn_speed(r_t, ay_top, max(v_lo, LOCK_CIRCLE_MIN_SPEED))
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
    px, py, v = segments_with_speeds(segments, speeds, 0.8, 1.5)
    return closed_loop(px, py, v, v_lo, spec.duration, preview_scale=0.6,
                       info={"radius": radius, "direction": sign, "v_top": v_top,
                             "full_lock": bool(tight)})


def slow_figure_eight(spec, driver, vehicle, rng) -> ScenarioPlan:
    radius = rng.uniform(max(1.6 * vehicle.min_turning_radius, 6.3), 8.5)
    ay = driver.aggressiveness * rng.uniform(3.2, 4.2) * min(spec.friction, 1.0)
    speed = float(max(turn_speed(radius, ay, SLOW_TOP_SPEED), 2.0))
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
    return closed_loop(px, py, v, speed, spec.duration, preview_scale=0.6,
                       info={"radius": radius, "speed": speed})


def turnaround(spec, driver, vehicle, rng) -> ScenarioPlan:
    v_lane = pace(driver, 12.0 * KMH, 22.0 * KMH, rng)
    segments: list[tuple[float, float]] = [(20.0, 0.0)]
    speeds = [v_lane]
    length = 20.0
    radii = []
    while length < v_lane * spec.duration + 100.0:
        radius = vehicle.min_turning_radius * rng.uniform(1.0, 1.6)
        sign = float(rng.choice([-1.0, 1.0]))
        v_pace = pace(driver, 6.0 * KMH, 14.0 * KMH, rng)
        v_turn = turn_speed(radius, slow_ay(spec, driver, rng), v_pace)
        lane = rng.uniform(25.0, 60.0)
        # Half-curvature quarters in and out (a clothoid, as driven): the wheel winds to
        # the lock and back over metres, not in a step the steering rate cannot follow.
        quarter = 0.25 * np.pi * radius
        segments += [(quarter, 0.5 * sign / radius), (np.pi * radius - quarter, sign / radius),
                     (quarter, 0.5 * sign / radius), (lane, 0.0)]
        speeds += [v_turn, v_turn, v_turn, v_lane]
        length += np.pi * radius + quarter + lane
        radii.append(radius)
    # Gentle braking (1.2 m/s²) starts early enough that the PI driver, who looks only a
    # few metres ahead at this pace, is at walking pace when the wheel reaches the lock.
    px, py, v = segments_with_speeds(segments, speeds, 1.5, 1.2)
    return closed_loop(px, py, v, v[0], spec.duration, preview_scale=0.6,
                       info={"lane_speed": v_lane, "radii": radii})


def site_roads(spec, driver, vehicle, rng) -> ScenarioPlan:
    v_road = pace(driver, 19.5 * KMH, 25.0 * KMH, rng)
    a_lat = slow_ay(spec, driver, rng) * 0.6
    segments: list[tuple[float, float]] = [(20.0, 0.0)]
    speeds = [v_road]
    length = 20.0
    while length < v_road * spec.duration + 100.0:
        straight = rng.uniform(40.0, 200.0)
        if rng.random() < 0.4:  # a junction: 90° turn, often from a stop
            radius = rng.uniform(6.0, 12.0)
            angle = 90.0 * DEG
            v_turn = turn_speed(radius, a_lat, pace(driver, 9.0 * KMH, 16.0 * KMH, rng))
            if rng.random() < 0.4:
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
    px, py, v = segments_with_speeds(segments, speeds, 1.5, 2.0)
    return closed_loop(px, py, v, v[0], spec.duration, info={"road_speed": v_road})


def stop_and_go(spec, driver, vehicle, rng) -> ScenarioPlan:
    n = n_driver_steps(spec.duration)
    v = np.empty(0)
    while len(v) < n:
        top = pace(driver, 6.0 * KMH, 20.0 * KMH, rng)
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
    return closed_loop(px, py, np.full_like(px, v[0]), v[0], spec.duration,
                       speed_program=v, info={})


def slow_slalom(spec, driver, vehicle, rng) -> ScenarioPlan:
    pitch = rng.uniform(9.0, 14.0)
    amp = rng.uniform(0.6, 1.2)
    ay = slow_ay(spec, driver, rng) * rng.uniform(0.5, 0.8)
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
    return closed_loop(px, py, np.full_like(px, speed), speed, spec.duration,
                       preview_scale=0.7, info={"speed": speed, "pitch": pitch,
                                                "amplitude": amp})


def slow_lane_change(spec, driver, vehicle, rng) -> ScenarioPlan:
    speed = pace(driver, 10.0 * KMH, SLOW_TOP_SPEED, rng)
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
    return closed_loop(px, py, np.full_like(px, speed), speed, spec.duration,
                       preview_scale=0.8, info={"speed": speed})


LOW_SPEED_MANEUVERS = {
    "slow_circle": slow_circle,
    "slow_figure_eight": slow_figure_eight,
    "turnaround": turnaround,
    "site_roads": site_roads,
    "stop_and_go": stop_and_go,
    "slow_slalom": slow_slalom,
    "slow_lane_change": slow_lane_change,
}
"""The low-speed builders by name, in :data:`uahl.simulate.config.MANEUVER_NAMES` order."""
