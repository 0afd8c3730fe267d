"""Table 2 condition shares (uahl.data.conditions), the maneuver registry, the configs'
declared constraints and the module layering of uahl.simulate."""

import numpy as np
import pytest

from uahl.data.conditions import REVSTED, TARGET_RANGES, condition_shares, shares_table
from uahl.data.recording import Recording
from uahl.errors import ConfigError
from uahl.signals import DEG, I_LAT_ACC, I_SPEEDOMETER, KMH, N_INPUTS
from uahl.simulate import BenchmarkConfig
from uahl.simulate.benchmark import plan_scenarios
from uahl.simulate.config import (
    DEFAULT_MIX,
    MANEUVER_NAMES,
    SensorParams,
    SimVehicle,
    TyreParams,
    VariationParams,
    VehicleVariation,
)
from uahl.simulate.maneuvers import MANEUVERS


def _recording(speed_kmh, ay, beta_deg=None):
    n = len(speed_kmh)
    inputs = np.zeros((n, N_INPUTS))
    inputs[:, I_SPEEDOMETER] = np.asarray(speed_kmh) * KMH
    inputs[:, I_LAT_ACC] = ay
    target = None if beta_deg is None else np.asarray(beta_deg) * DEG
    return Recording(name="r", time=np.arange(n) * 0.02, inputs=inputs, target=target)


def test_condition_shares_count_samples_at_the_table2_thresholds():
    # 20 km/h and 3 m/s² belong to the lower side (v ≤ 20, |a_y| ≤ 3), as in Table 2.
    a = _recording([10, 20, 20, 30, 30, 25, 5, 50], [1, 3, -3.01, 2, -4, 3, 0, 0],
                   [0, 8, -7.6, 1, 0, 7.5, 0, 0])
    b = _recording([10, 40], [0, 0], [0, 0])
    s = condition_shares([a, b])
    assert (s.c1, s.c2, s.c3, s.c4) == pytest.approx((4 / 10, 1 / 10, 4 / 10, 1 / 10))
    assert s.high_ay == pytest.approx(2 / 10)
    assert s.beta_tail == pytest.approx(2 / 10) and s.max_abs_beta_deg == pytest.approx(8)
    assert s.n_samples == 10
    text = shares_table(s, "mine")
    assert "40.00 %" in text and "50 %" in text and "45–55 %" in text
    # Without a reference β the tail is not invented.
    no_beta = condition_shares([_recording([10], [0])])
    assert no_beta.beta_tail is None and "n/a" in shares_table(no_beta)


def test_the_reference_shares_are_those_the_paper_implies():
    assert sum(REVSTED[k] for k in ("c1", "c2", "c3", "c4")) == pytest.approx(1.0)
    assert REVSTED["c2"] + REVSTED["c4"] == pytest.approx(REVSTED["high_ay"])
    for key in ("c1", "c2", "c3", "c4"):
        lo, hi = TARGET_RANGES[key]
        assert lo <= REVSTED[key] <= hi


def test_registry_config_and_mix_name_the_same_maneuvers():
    assert tuple(MANEUVERS) == MANEUVER_NAMES
    assert set(DEFAULT_MIX) == set(MANEUVER_NAMES)
    assert sum(DEFAULT_MIX.values()) == pytest.approx(1.0)
    # Low-speed half: what a test-track day contains besides the paper's maneuvers.
    slow = {"slow_circle", "slow_figure_eight", "turnaround", "site_roads", "stop_and_go",
            "slow_slalom", "slow_lane_change"}
    assert sum(DEFAULT_MIX[m] for m in slow) > 0.5


def test_small_preset_keeps_every_maneuver_in_the_planned_proportions():
    cfg = BenchmarkConfig.preset("small")
    specs = plan_scenarios(cfg)
    assert {s.maneuver for s in specs} == set(MANEUVER_NAMES)
    total = sum(s.duration for s in specs)
    assert total == pytest.approx(cfg.hours * 3600, rel=1e-3)
    # A scenario lasts at least 10 s, so a share below 10 s of the total rounds up and
    # the others give up what those gain.
    short = {m for m, w in DEFAULT_MIX.items() if w * total < 10.0}
    assert short  # the small preset has such shares (1.3 % of 432 s = 5.6 s)
    scale = (total - 10.0 * len(short)) / sum(w * total for m, w in DEFAULT_MIX.items()
                                              if m not in short)
    for m, w in DEFAULT_MIX.items():
        seconds = sum(s.duration for s in specs if s.maneuver == m)
        planned = 10.0 / total if m in short else w * scale
        assert seconds / total == pytest.approx(planned, abs=0.005), m


@pytest.mark.parametrize("make,match", [
    (lambda: BenchmarkConfig(hours=-1.0), "hours"),
    (lambda: BenchmarkConfig(maneuver_mix={"drifting": 1.0}), "maneuver_mix"),
    (lambda: BenchmarkConfig(maneuver_mix={"track": -1.0}), "maneuver_mix"),
    (lambda: BenchmarkConfig(wet_fraction=1.5), "wet_fraction"),
    (lambda: BenchmarkConfig(dt=0.003), "integer"),
    (lambda: BenchmarkConfig.preset("huge"), "huge"),
    (lambda: TyreParams(e_lat=1.0), "e_lat"),
    (lambda: SimVehicle(driven_axle="all"), "driven_axle"),
    (lambda: SimVehicle(roll_axis_height=0.6), "below the CoG"),
    (lambda: SensorParams(speedometer_gain_range=(0.05, 0.02)), "speedometer_gain_range"),
    (lambda: VehicleVariation(rear_steer_offset=0.1), "rear_steer_offset"),
    (lambda: VariationParams(rear_thrust_angle=1.5 * DEG, ply_steer_session_range=1 * DEG),
     "within 2°"),
    (lambda: BenchmarkConfig.from_dict({"hours": 1.0, "colour": "red"}), "colour"),
])
def test_bad_configs_are_config_errors_naming_the_field(make, match):
    with pytest.raises(ConfigError, match=match):
        make()


def test_no_import_cycle_inside_uahl_simulate():
    """Every import between uahl.simulate's modules, also inside functions, forms a DAG;
    the configs sit below everything but the tyre model, whose parameters they hold
    (maneuver names and durations live there)."""
    import ast
    import graphlib
    from pathlib import Path

    import uahl.simulate

    folder = Path(uahl.simulate.__file__).parent
    graph = {}
    for path in folder.glob("*.py"):
        if path.stem == "__init__":
            continue
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                    "uahl.simulate."):
                deps.add(node.module.split(".")[2])
        graph[path.stem] = deps
    assert graph["config"] == {"tyres"} and graph["tyres"] == set()
    list(graphlib.TopologicalSorter(graph).static_order())  # raises CycleError on a cycle
