"""``uahl run`` replays a damaged drive through the streaming sensor: the real sample with a
40-tick gap, a 20-tick NaN burst on the yaw rate, a stuck wheel speed and one spike, as
a ReV-StED CSV and as a vehicle log through --map; ``--strict`` refuses it; a brake
switch where a pressure belongs is flagged, never read as pressures silently."""

from __future__ import annotations

import csv
import re

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from helpers.sensor import sample_dir
from uahl.cli import main
from uahl.data.io import read_recording
from uahl.errors import DataError
from uahl.sensor.faults import FAULT_FLAGS, Flag

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py

GAP = range(100, 140)  # rows of the sample removed: 40 ticks without a sample
NAN = range(200, 220)  # yaw rate empty
STUCK = range(400, 600)  # rear-left wheel speed frozen at its value in row 400
SPIKE = 800  # steering wheel +200 deg for one row


@pytest.fixture(scope="module")
def sensor_dir(tmp_path_factory):
    from helpers.sensor import tiny_sensor_dir

    return tiny_sensor_dir(tmp_path_factory, "replay")


@pytest.fixture(scope="module")
def sample():
    folder = sample_dir()
    if folder is None:
        pytest.skip("ReV-StED sample not found beside the repository (shared/data)")
    return folder / "OBD_Sample.csv"


def _damaged(sample, path):
    df = pd.read_csv(sample)
    df.loc[NAN.start : NAN.stop - 1, "yaw_rate"] = np.nan
    df.loc[STUCK.start : STUCK.stop - 1, "VelRL_obd"] = df.loc[STUCK.start, "VelRL_obd"]
    df.loc[SPIKE, "SW_pos_obd"] += 200.0
    df.drop(index=GAP).to_csv(path, index=False)
    return path


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _rows(path):
    return list(csv.DictReader(path.open()))


def _with(rows, label):
    return {i for i, r in enumerate(rows) if label in r["flags"].split("|")}


def test_a_damaged_drive_runs_through_the_sensor(sensor_dir, sample, tmp_path):
    faulty = _damaged(sample, tmp_path / "faulty.csv")
    result = _run("run", sensor_dir, faulty, "--out", tmp_path / "est.csv")
    assert result.exit_code == 0, result.output
    rows = _rows(tmp_path / "est.csv")
    n = len(pd.read_csv(sample))
    assert len(rows) == n  # one row per nominal tick, the gap's ticks included
    time = np.array([float(r["time"]) for r in rows])
    np.testing.assert_allclose(np.diff(time), 0.02, atol=2e-3)
    assert np.all(np.isfinite([float(r["beta_deg"]) for r in rows]))
    assert _with(rows, "gap") == set(GAP)
    assert _with(rows, "yaw_rate_nan") == set(NAN)
    assert _with(rows, "steering_wheel_angle_spike") == {SPIKE}
    stuck = sorted(_with(rows, "wheel_speed_rl_stuck"))
    # Detectable once the other wheels have moved by 2 m/s; then flagged to the end.
    assert stuck and stuck[0] > STUCK.start + 48 and stuck == list(range(stuck[0], STUCK.stop))
    for i in GAP:
        assert int(rows[i]["status"]) & Flag.MISSING_TICK
        assert rows[i]["beta_true_deg"] == "nan"
    truth = pd.read_csv(sample)["Correvit_slip_angle_COG_corrvittiltcorrected"]
    assert float(rows[GAP.stop]["beta_true_deg"]) == pytest.approx(truth[GAP.stop], abs=1e-6)
    # Before the first fault the replay is the sensor on the clean file, digit for digit.
    clean = tmp_path / "clean.csv"
    assert _run("run", sensor_dir, sample, "--out", clean).exit_code == 0
    clean_rows = _rows(clean)
    assert clean_rows[: GAP.start] == rows[: GAP.start]
    # recovered: the flags of the clean run again (the tiny model's own ones included)
    assert [r["flags"] for r in rows[-50:]] == [r["flags"] for r in clean_rows[-50:]]
    assert not any(int(r["status"]) & FAULT_FLAGS for r in rows[-50:])
    summary = result.output.strip().splitlines()[-1]
    counts = dict(re.findall(r"(\w+) (\d+)(?=,|$|;)", summary.split(": ", 1)[1]))
    for label in ("gap", "yaw_rate_nan", "steering_wheel_angle_spike", "wheel_speed_rl_stuck",
                  "ml_fallback"):  # fmt: skip
        assert int(counts[label]) == len(_with(rows, label)), (label, summary)
    flagged = sum(r["flags"] != "ok" for r in rows)
    assert summary.startswith(f"flagged {flagged} of {n} ticks")


def test_strict_refuses_the_damaged_drive(sensor_dir, sample, tmp_path):
    faulty = _damaged(sample, tmp_path / "faulty.csv")
    result = _run("run", sensor_dir, faulty, "--out", tmp_path / "est.csv", "--strict")
    assert result.exit_code == 2
    assert "gap of 0.82 s" in result.output and "row 101" in result.output
    assert not (tmp_path / "est.csv").exists()


def test_a_vehicle_log_with_a_bus_off_runs_through_map(sensor_dir, tmp_path):
    logs = tmp_path / "logs"
    made = _run("data", "log-example", logs, "--seconds", 8, "--seed", 3, "--bus-off", 4.0, 0.5)
    assert made.exit_code == 0, made.output
    args = ("run", sensor_dir, logs / "drive.mf4", "--map", logs / "car.toml")
    assert _run(*args, "--out", tmp_path / "strict.csv", "--strict").exit_code == 2
    result = _run(*args, "--out", tmp_path / "est.csv")
    assert result.exit_code == 0, result.output
    rows = _rows(tmp_path / "est.csv")
    time = np.array([float(r["time"]) for r in rows])
    np.testing.assert_allclose(np.diff(time), 0.02, atol=1e-6)  # no tick left out
    gap = sorted(_with(rows, "gap"))
    # 0.5 s without frames: about 25 ticks (the last samples before it stay current
    # for up to the map's max_age)
    assert 18 <= len(gap) <= 26 and gap == list(range(gap[0], gap[-1] + 1))
    assert 3.9 <= time[gap[0]] - time[0] <= 4.2
    assert f"gap {len(gap)}" in result.output.splitlines()[-1]


def test_a_brake_switch_is_flagged_not_read_as_pressures(sensor_dir, sample, tmp_path):
    df = pd.read_csv(sample)
    df["brake_pressure_obd"] = df["brake_pressure_obd"] > 1.0  # written as True/False
    switch = tmp_path / "switch.csv"
    df.to_csv(switch, index=False)
    assert "True" in switch.read_text().splitlines()[1:][::-1][0] or "False" in switch.read_text()
    with pytest.raises(DataError, match="brake_pressure_obd.*True/False"):
        read_recording(switch)
    result = _run("run", sensor_dir, switch, "--out", tmp_path / "est.csv")
    assert result.exit_code == 0, result.output
    assert "brake_pressure: only two values, 0 and 1" in result.output
    rows = _rows(tmp_path / "est.csv")
    assert all("brake_pressure_two_valued" in r["flags"].split("|") for r in rows)
    assert "brake_pressure_two_valued 999" in result.output.splitlines()[-1]
    inspect = _run("data", "inspect", switch)
    assert "two values" in inspect.output, inspect.output


def test_adapt_learns_while_replaying_and_keeps_it_per_car(sensor_dir, sample, tmp_path):
    """--adapt prints the adapted parameters; --save-adaptation writes them where the next
    run starts: a second run on the same drive carries the first one's evidence on."""
    import json
    import shutil

    from uahl.sensor import VirtualSensor

    sensor = tmp_path / "sensor"
    shutil.copytree(sensor_dir, sensor)
    refused = _run("run", sensor, sample, "--out", tmp_path / "x.csv", "--save-adaptation")
    assert refused.exit_code == 2 and "add --adapt" in refused.output
    evidence = []
    for k in range(2):
        result = _run("run", sensor, sample, "--out", tmp_path / f"a{k}.csv", "--adapt",
                      "--save-adaptation", "--ml-every", 10)  # the adaptation is VMM-2's
        assert result.exit_code == 0, result.output
        line = [s for s in result.output.splitlines() if s.startswith("adaptation of ")]
        assert len(line) == 1 and all(key in line[0] for key in (
            "steering_offset", "steering_ratio", "stiffness_factor"))  # fmt: skip
        saved = json.loads(next((sensor / "adaptation").glob("*.json")).read_text())
        evidence.append({k: e["evidence_s"] for k, e in saved["estimators"].items()})
        ratio = re.search(r"steering_ratio ([\d.]+)", line[0]).group(1)
        assert f"{saved['params']['steering_ratio']:.3f}" == ratio
    assert evidence[0]["steering_offset"] > 0  # the sample's straight driving
    for key, seconds in evidence[1].items():  # restored, then accumulated
        assert seconds > evidence[0][key] if evidence[0][key] > 0 else seconds >= 0, key
    restored = VirtualSensor.load(sensor, adapt=True).adaptation
    assert restored.offset.evidence_s == pytest.approx(evidence[1]["steering_offset"])
    assert VirtualSensor.load(sensor).adaptation is None  # without adapt: the sensor as fitted
