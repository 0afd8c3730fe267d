"""Small physically consistent synthetic recordings for tests and benchmarks.

Not the simulator (:mod:`uahl.simulate` is): a steady-state kinematic vehicle with
sinusoidal speed and steering, so that every channel agrees with the others the way the
validation's physics checks expect (a_y = v ψ̇, wheel-speed difference = ψ̇ · track,
ψ̇ = v tan(θ_sw / r_s) / l, speedometer 4 % high). Geometry: Smart Fortwo-like constants
kept local because ``data`` must not import ``physics``.
"""

from __future__ import annotations

import numpy as np

from uahl import signals
from uahl.data.recording import Recording, Scenario

WHEELBASE = 1.873
LR = 0.75
STEERING_RATIO = 20.5
TRACK_FRONT = 1.469
TRACK_REAR = 1.430


def synthetic_recording(
    n: int,
    *,
    name: str = "synthetic",
    seed: int = 0,
    rate_hz: float = signals.SAMPLE_RATE_HZ,
    t0: float = 1_716_990_839.85,
    scenario_length: int | None = None,
    maneuvers: tuple[str, ...] = ("slalom", "step_steer", "constant_radius", "double_lane"),
    noise: float = 0.0,
    with_target: bool = True,
) -> Recording:
    """``n`` samples; cut into scenarios of ``scenario_length`` rows (maneuvers cycled).

    Scenario ids are ``f"{name}/s{k:04d}"``. ``noise`` adds Gaussian noise (SI units) to
    every input channel.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    phase = rng.uniform(0, 2 * np.pi, size=3)
    v = 10.0 + 4.0 * np.sin(0.05 * t + phase[0])
    sw = 1.2 * np.sin(0.6 * t + phase[1]) + 0.3 * np.sin(1.7 * t + phase[2])
    delta = sw / STEERING_RATIO
    yaw = v * np.tan(delta) / WHEELBASE
    beta = np.arctan(LR / WHEELBASE * np.tan(delta))
    ay = v * yaw
    brake = np.clip(-np.gradient(v, t) * 20.0, 0.0, None)
    inputs = np.empty((n, signals.N_INPUTS))
    ix = signals.IDX
    inputs[:, ix["speedometer"]] = 1.04 * v
    inputs[:, ix["steering_wheel_angle"]] = sw
    inputs[:, ix["yaw_rate"]] = yaw
    inputs[:, ix["lateral_acceleration"]] = ay
    inputs[:, ix["brake_pressure"]] = brake
    inputs[:, ix["wheel_speed_fl"]] = v - yaw * TRACK_FRONT / 2
    inputs[:, ix["wheel_speed_fr"]] = v + yaw * TRACK_FRONT / 2
    inputs[:, ix["wheel_speed_rl"]] = v - yaw * TRACK_REAR / 2
    inputs[:, ix["wheel_speed_rr"]] = v + yaw * TRACK_REAR / 2
    if noise:
        inputs += rng.normal(0.0, noise, size=inputs.shape)
    scenarios: tuple[Scenario, ...] = ()
    if scenario_length is not None:
        bounds = list(range(0, n, scenario_length))
        scenarios = tuple(
            Scenario(
                scenario_id=f"{name}/s{k:04d}",
                start=a,
                stop=min(a + scenario_length, n),
                maneuver=maneuvers[k % len(maneuvers)],
            )
            for k, a in enumerate(bounds)
        )
    return Recording(
        name=name,
        time=t0 + t,
        inputs=inputs,
        target=beta if with_target else None,
        scenarios=scenarios,
    )
