"""Scenarios cut from the signals of recordings without a manifest."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.ndimage import uniform_filter1d

from uahl import signals
from uahl.cli import main
from uahl.config import ConfigError
from uahl.data.io import load_dataset
from uahl.data.recording import Recording
from uahl.data.segment import (
    MANEUVER_CLASSES,
    CutConfig,
    cut_scenarios,
    hard_cuts,
    label_maneuver,
)
from uahl.data.splits import split_scenarios
from uahl.data.synthetic import LR, STEERING_RATIO, TRACK_REAR, WHEELBASE

RATE = 50.0


def _drive(sw: np.ndarray, v: np.ndarray, name: str = "drive") -> Recording:
    """A kinematic drive (the synthetic module's relations) from steering and speed."""
    delta = sw / STEERING_RATIO
    yaw = v * np.tan(delta) / WHEELBASE
    inputs = np.zeros((sw.size, signals.N_INPUTS))
    inputs[:, signals.I_SPEEDOMETER] = 1.04 * v
    inputs[:, signals.I_STEERING] = sw
    inputs[:, signals.I_YAW_RATE] = yaw
    inputs[:, signals.I_LAT_ACC] = v * yaw
    for j, side in zip(signals.I_WHEELS, (-1, 1, -1, 1), strict=True):
        inputs[:, j] = v + side * yaw * TRACK_REAR / 2
    return Recording(name=name, time=np.arange(sw.size) / RATE, inputs=inputs,
                     target=np.arctan(LR / WHEELBASE * np.tan(delta)))  # fmt: skip


def _seconds(s: float) -> np.ndarray:
    return np.arange(int(s * RATE)) / RATE


def _piece(kind: str, s: float) -> tuple[np.ndarray, np.ndarray]:
    t = _seconds(s)
    if kind == "straight":
        return np.zeros_like(t), np.full_like(t, 20.0)
    if kind == "constant_radius":
        return np.full_like(t, 1.5), 8.0 + 0.05 * t
    if kind == "slalom_lane_change":
        return 1.2 * np.sin(2 * np.pi * 0.5 * t), np.full_like(t, 14.0)
    if kind == "step_steer":
        sw = np.zeros_like(t)
        for k, start in enumerate(np.arange(2.0, s - 5.0, 8.0)):
            sw[(t >= start) & (t < start + 4.0)] = 0.9 * (-1) ** k
        return sw, np.full_like(t, 22.0)
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["straight", "constant_radius", "slalom_lane_change",
                                  "step_steer"])  # fmt: skip
def test_labels_of_clean_maneuvers(kind):
    sw, v = _piece(kind, 40.0)
    assert label_maneuver(_drive(sw, v).inputs, RATE) == kind


def test_a_signal_jump_is_a_hard_cut_and_the_cut_is_exact():
    parts = [_piece("constant_radius", 30.0), _piece("slalom_lane_change", 30.0)]
    rec = _drive(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
    assert hard_cuts(rec).tolist() == [int(30 * RATE)]
    cut = cut_scenarios(rec)
    assert [(s.start, s.stop, s.maneuver) for s in cut] == [
        (0, 1500, "constant_radius"), (1500, 3000, "slalom_lane_change")]  # fmt: skip
    assert [s.scenario_id for s in cut] == ["drive/a000", "drive/a001"]


@pytest.mark.parametrize("stop_s", [1.5, 4.0])
def test_standstills_are_left_out(stop_s):
    sw1, v1 = _piece("slalom_lane_change", 30.0)
    n_stop = int(stop_s * RATE)
    ramp = np.linspace(14.0, 0.0, 50)
    v = np.concatenate([v1, ramp, np.zeros(n_stop), ramp[::-1], v1])
    sw = np.concatenate([sw1, np.zeros(100 + n_stop), sw1])
    cut = cut_scenarios(_drive(sw, v))
    assert len(cut) == 2
    speed = _drive(sw, v).inputs[:, signals.I_SPEEDOMETER]
    for sc in cut:
        assert np.all(np.abs(speed[sc.start : sc.stop]) >= CutConfig().standstill_speed)


def test_long_straight_is_its_own_scenario_and_a_short_one_is_not():
    pieces = [("constant_radius", 30.0), ("straight", 25.0), ("constant_radius", 30.0),
              ("straight", 8.0), ("constant_radius", 30.0)]  # fmt: skip
    sw = np.concatenate([_piece(k, s)[0] for k, s in pieces])
    sw = uniform_filter1d(sw, int(RATE), mode="nearest")  # 1 s steering ramps, no jumps
    v = np.full(sw.size, 12.0)  # no speed jumps either: only rule 3 may cut
    cut = cut_scenarios(_drive(sw, v))
    labels = [s.maneuver for s in cut]
    assert labels == ["constant_radius", "straight", "constant_radius"]
    straight = cut[1]
    assert abs(straight.start - 30 * RATE) <= RATE and abs(straight.stop - 55 * RATE) <= RATE


@pytest.mark.parametrize(("seconds", "parts"), [(100.0, 1), (130.0, 2), (400.0, 4)])
def test_long_pieces_are_split_evenly(seconds, parts):
    """Rule 5: ceil(length / max_length) parts; each cut within a tenth of a part of its
    equal-split position, at a calm sample (a zero crossing of the slalom's a_y)."""
    sw, v = _piece("slalom_lane_change", seconds)
    rec = _drive(sw, v)
    cut = cut_scenarios(rec)
    n = int(seconds * RATE)
    assert len(cut) == parts == int(np.ceil(seconds / CutConfig().max_length_s))
    assert cut[0].start == 0 and cut[-1].stop == n
    assert all(a.stop == b.start for a, b in zip(cut[:-1], cut[1:], strict=True))
    size = n / parts
    for k, sc in enumerate(cut[1:], start=1):
        assert abs(sc.start - k * size) <= size / 10, (k, sc.start)
    lengths = np.array([s.n_samples for s in cut])
    assert np.all(np.abs(lengths - size) <= size / 5)
    ay = np.abs(uniform_filter1d(rec.inputs[:, signals.I_LAT_ACC], int(RATE), mode="nearest"))
    for sc in cut[1:]:
        assert ay[sc.start] < 0.05 * ay.max()


def test_cuts_of_a_long_slalom_are_pinned():
    """The cuts are a fixed function of the signals: these rows, on every machine."""
    sw, v = _piece("slalom_lane_change", 300.0)
    rec = _drive(sw + 0.01 * np.sin(np.arange(sw.size)), v)
    assert [(s.start, s.stop, s.maneuver) for s in cut_scenarios(rec)] == [
        (0, 5151, "slalom_lane_change"),
        (5151, 9851, "slalom_lane_change"),
        (9851, 15000, "slalom_lane_change"),
    ]


def test_cut_config_is_checked():
    with pytest.raises(ConfigError, match="max_length_s"):
        CutConfig(min_length_s=80.0, max_length_s=100.0)
    with pytest.raises(ConfigError, match="standstill_s"):
        CutConfig(standstill_s=-1.0)


# ------------------------------------------------------------------ simulated files


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "small"
    result = CliRunner().invoke(
        main, ["simulate", "--preset", "small", "--seed", "3", "--out", str(out),
               "--workers", "1"])  # fmt: skip
    assert result.exit_code == 0, result.output
    truth = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").unlink()
    return out, truth


def test_cuts_of_simulated_files_match_the_true_boundaries(simulated):
    out, truth = simulated
    recordings = {r.name: r for r in load_dataset(out)}
    hits = total = extra = 0
    for entry in truth["recordings"]:
        rec = recordings[entry["file"].rsplit(".", 1)[0]]
        true = {s["start"] for s in entry["scenarios"]} | {entry["scenarios"][-1]["stop"]}
        cuts = {s.start for s in rec.scenarios} | {s.stop for s in rec.scenarios}
        for b in true:
            total += 1
            hits += min(abs(b - c) for c in cuts) <= RATE  # within 1 s
        extra += sum(min(abs(c - b) for b in true) > RATE for c in cuts)
        assert all(s.maneuver in MANEUVER_CLASSES for s in rec.scenarios)
    assert hits >= 0.8 * total and extra <= 0.2 * total


def test_split_of_a_folder_without_manifest_is_leak_free_and_stratified(simulated):
    out, _ = simulated
    recordings = load_dataset(out)
    split = split_scenarios(recordings, seed=0)
    ids = [s.scenario_id for r in recordings for s in r.scenarios]
    parts = [set(split.train), set(split.validation), set(split.test)]
    assert sorted(set().union(*parts)) == sorted(ids) and sum(map(len, parts)) == len(ids)
    assert set(split.maneuvers.values()) <= set(MANEUVER_CLASSES)
    assert len(set(split.maneuvers.values())) >= 3
    rows = {}
    for r in recordings:
        for s in r.scenarios:
            rows[s.scenario_id] = {(r.name, i) for i in range(s.start, s.stop)}
    train = set().union(*(rows[s] for s in split.train))
    assert not train & set().union(*(rows[s] for s in split.test + split.validation))


EXPECTED_CLASS = {
    "step_steer": {"step_steer"},
    "constant_radius": {"constant_radius"},
    "slalom": {"slalom_lane_change"},
    "double_lane_change": {"slalom_lane_change"},
    "sine_with_dwell": {"slalom_lane_change"},
    "figure_eight": {"mixed", "constant_radius"},
    "track": {"mixed"},
    # The low-speed half: at walking pace |a_y| mostly stays below the labeller's 1 m/s²
    # turning threshold, so slow circles and lane changes read as straight.
    "slow_circle": {"straight", "constant_radius"},
    "slow_figure_eight": {"mixed", "constant_radius"},
    # U-turns of random side between straight lanes: the sides alternate or they do not.
    "turnaround": {"mixed", "slalom_lane_change"},
    "site_roads": {"straight", "mixed"},
    "stop_and_go": {"straight"},
    "slow_slalom": {"slalom_lane_change", "straight"},
    "slow_lane_change": {"straight", "slalom_lane_change"},
}


def test_labels_of_simulated_maneuvers(simulated):
    out, truth = simulated
    recordings = {r.name: r for r in load_dataset(out)}
    agree = total = 0
    for entry in truth["recordings"]:
        rec = recordings[entry["file"].rsplit(".", 1)[0]]
        for s in entry["scenarios"]:
            total += 1
            agree += label_maneuver(rec.inputs[s["start"] : s["stop"]], RATE) in (
                EXPECTED_CLASS[s["maneuver"]]
            )
    assert agree >= 0.8 * total


def test_data_split_command_on_a_folder_without_manifest(simulated, tmp_path):
    out, _ = simulated
    target = tmp_path / "split.json"
    result = CliRunner().invoke(main, ["data", "split", str(out), str(target)])
    assert result.exit_code == 0, result.output
    written = json.loads(target.read_text())
    assert set(written["maneuvers"].values()) <= set(MANEUVER_CLASSES)
    assert all("/a" in sid for sid in written["train"] + written["test"])
    assert written["test"] and written["validation"]
