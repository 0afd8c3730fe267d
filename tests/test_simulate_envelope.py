"""The benchmark inside the real car's envelope: the small preset's extremes pinned, the
loss-of-control guard's limits and what it does with a scenario that leaves them."""

import json
import math

import numpy as np
import pytest

from uahl.data.inspect import REVSTED_ENVELOPE, envelope
from uahl.signals import DEG, G
from uahl.simulate import BenchmarkConfig, SimVehicle
from uahl.simulate.benchmark import generate_benchmark_full, write_benchmark
from uahl.simulate.config import GuardParams
from uahl.simulate.guard import StableEnvelope, redrawn_seed

#: The issue's targets for the default benchmark (docs/simulate.md, "The real car's
#: envelope"); the small preset must meet them too.
TARGETS = {"steering_wheel_angle": 630.0, "beta": 16.0, "lateral_acceleration": 8.6,
           "yaw_rate": 70.0, "max_speed": 100.0}


@pytest.fixture(scope="module")
def small():
    return generate_benchmark_full(BenchmarkConfig.preset("small", seed=0))


def test_small_preset_envelope_is_pinned_and_inside_the_targets(small):
    env = envelope(small.recordings)
    pinned = {  # seed 0: (min, max); degrees, m/s², °/s, km/h
        "steering_wheel_angle": (-309.5, 439.5),
        "beta": (-5.53, 9.26),
        "lateral_acceleration": (-7.05, 6.6),
        "yaw_rate": (-37.12, 37.12),
        "mean_speed": (20.71, 20.71),
        "max_speed": (63.06, 63.06),
    }
    for key, (lo, hi) in pinned.items():
        assert env[key][0] == pytest.approx(lo, abs=0.01), key
        assert env[key][1] == pytest.approx(hi, abs=0.01), key
    for key, limit in TARGETS.items():
        assert max(abs(v) for v in env[key]) <= limit, key
    assert 17.0 <= env["mean_speed"][0] <= 23.0
    assert small.guard == []
    assert set(env) == set(REVSTED_ENVELOPE)


def test_the_smarts_stable_envelope_follows_its_full_lock():
    car = SimVehicle()
    env = StableEnvelope.of(car, GuardParams())
    # Kinematic full-lock β asin(l_r / R_min) = 13.98° plus the 2° margin.
    assert math.degrees(env.max_beta) == pytest.approx(15.98, abs=0.01)
    assert env.min_turning_radius == pytest.approx(3.311, abs=0.001)
    # Walking pace: the lock's v / R_min; at speed the tyres' μ g / v; × 1.3 + 0.1 rad/s.
    limit = env.max_yaw_rate(np.array([2.0, 20.0]), 1.0)
    np.testing.assert_allclose(limit, [1.3 * 2.0 / 3.311 + 0.1, 1.3 * G / 20.0 + 0.1],
                               rtol=1e-3)


def _truth(beta_deg, vx, yaw_rate):
    n = 200
    vx = np.full(n, vx)
    beta = np.full(n, beta_deg * DEG)
    return {"sim_beta": beta, "sim_vx": vx, "sim_speed": vx / np.cos(beta),
            "sim_yaw_rate": np.full(n, yaw_rate)}


@pytest.mark.parametrize("truth,reason", [
    (_truth(13.9, 2.0, 2.0 / 3.31), None),  # a crawl at full lock: inside
    (_truth(1.0, 20.0, 0.45), None),  # 9 m/s² at 20 m/s: the tyres' limit, inside
    (_truth(17.0, 3.0, 0.5), "|β| 17.0° > 16.0°"),  # the rear axle slides out
    (_truth(5.0, -1.0, 0.1), "spin: v_x -1.00 m/s"),
    (_truth(3.0, 20.0, 1.2), "yaw rate 68.8 °/s > the plausible 42.2 °/s at 20.0 m/s"),
])
def test_the_guard_names_why_a_scenario_left_the_envelope(truth, reason):
    env = StableEnvelope.of(SimVehicle(), GuardParams())
    found = env.violation(truth, friction=1.0)
    if reason is None:
        assert found is None
    else:
        assert found is not None and found.startswith(reason), found


def test_scenarios_outside_the_envelope_are_redrawn_then_dropped_and_noted(tmp_path):
    """A guard far stricter than the car (|β| ≤ 2°, where a slow circle's kinematic β is
    3–7°) turns slow circles away: each is re-drawn with a new seed, twice, then dropped;
    the manifest lists every step."""
    car = SimVehicle()
    strict = GuardParams(beta_margin=2.0 * DEG - math.asin(car.params.lr
                                                           / car.min_turning_radius))
    cfg = BenchmarkConfig(hours=0.02, seed=5, maneuver_mix={"slow_circle": 1.0, "slalom": 1.0},
                          max_scenario_duration=12.0, scenarios_per_recording=2, guard=strict)
    bench = generate_benchmark_full(cfg)
    notes = bench.guard
    assert notes and {n["action"] for n in notes} <= {"re-drawn", "dropped"}
    dropped = {n["scenario_id"] for n in notes if n["action"] == "dropped"}
    kept = {sc.scenario_id for r in bench.recordings for sc in r.scenarios}
    assert dropped and not dropped & kept
    assert all(n["maneuver"] == "slow_circle" for n in notes)
    # Each re-draw has the seed derived from the planned one and its attempt.
    first = {}
    for n in notes:
        first.setdefault(n["scenario_id"], n["seed"])
    for sid in dropped:
        tries = [n for n in notes if n["scenario_id"] == sid]
        assert [n["action"] for n in tries] == ["re-drawn", "re-drawn", "dropped"]
        assert tries[0]["new_seed"] == redrawn_seed(first[sid], 1) == tries[1]["seed"]
        assert tries[1]["new_seed"] == redrawn_seed(first[sid], 2) == tries[2]["seed"]
    # What is kept stays inside the (strict) envelope, and the slaloms are all there.
    env = StableEnvelope.of(cfg.vehicle, strict)
    assert all(env.violation(s.truth, s.spec.friction) is None for s in bench.simulated)
    assert any(s.spec.maneuver == "slalom" for s in bench.simulated)
    assert kept == {s.spec.scenario_id for s in bench.simulated}
    write_benchmark(bench, tmp_path)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["simulator"]["guard"] == notes
    assert manifest["simulator"]["config"]["guard"]["beta_margin"] == strict.beta_margin
