"""Damaged inputs, outputs and sensors (issue 37), each built here from a clean drive.

Outputs that are inputs, interrupts, unwritable paths, damaged sensor files, impossible
β, scale factors, ragged rows and timing faults: refused or flagged in one line, never
lost or absurd. The damage is drawn at random (seeded) so that no fixed list is learnt.
"""

from __future__ import annotations

import json
import math
import os
import zlib

import numpy as np
import pytest
from click.testing import CliRunner

from uahl import signals
from uahl.atomic import atomic_dir
from uahl.cli import main
from uahl.cli._guard import EXIT_INTERRUPTED, run_guarded
from uahl.data import consistency, io
from uahl.data.check_report import check_recording
from uahl.data.shift import shift_channels
from uahl.data.synthetic import synthetic_recording
from uahl.data.timing_checks import rate_check, reference_lag, signal_lags
from uahl.errors import DataError
from uahl.sensor import beta_range
from uahl.sensor.integrity import file_digests, verify_folder

RNG = np.random.default_rng(37)


@pytest.fixture(autouse=True)
def _seeded_rng(request):
    """Each test draws its damaged inputs from its own seed (its node id), so that what a
    test sees never depends on which tests ran before it in the same process (xdist)."""
    global RNG
    RNG = np.random.default_rng(zlib.crc32(request.node.nodeid.encode()))


@pytest.fixture
def drive(tmp_path):
    """A clean 60 s drive written as a ReV-StED CSV; (recording, path)."""
    rec = synthetic_recording(3000, seed=int(RNG.integers(100)), name="drive")
    path = tmp_path / "drive.csv"
    io.write_revsted(rec, path)
    return rec, path


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


# ----------------------------------------------------------------- 1. outputs that are inputs
def test_convert_refuses_to_write_over_its_input_also_through_a_link(drive, tmp_path):
    _, path = drive
    before = path.read_bytes()
    link = tmp_path / "link.csv"
    link.symlink_to(path)
    hard = tmp_path / "hard.csv"
    os.link(path, hard)
    for target in (path, link, hard, tmp_path / "." / "drive.csv"):
        result = _run("data", "convert", path, target)
        assert result.exit_code == 2
        assert "would destroy what is read" in result.output
        assert len(result.output.strip().splitlines()) == 1
    assert path.read_bytes() == before


def test_an_output_beside_the_input_is_written(drive, tmp_path):
    _, path = drive
    result = _run("data", "convert", path, tmp_path / "out.csv")
    assert result.exit_code == 0, result.output


# ----------------------------------------------------------------- 2. interrupts, 7. OS errors
def test_an_interrupted_folder_write_leaves_the_folder_as_it_was(tmp_path):
    target = tmp_path / "onnx"
    target.mkdir()
    (target / "onnx.json").write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_dir(target, index="onnx.json") as tmp:
        (tmp / "ml.onnx").write_bytes(b"half")
        raise KeyboardInterrupt
    assert sorted(p.name for p in target.iterdir()) == ["onnx.json"]
    assert (target / "onnx.json").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["onnx"]  # no temporary folder left


def test_a_finished_folder_write_moves_every_file_in(tmp_path):
    target = tmp_path / "new"
    with atomic_dir(target, index="onnx.json") as tmp:
        (tmp / "ml.onnx").write_bytes(b"graph")
        (tmp / "onnx.json").write_text("{}")
    assert sorted(p.name for p in target.iterdir()) == ["ml.onnx", "onnx.json"]


@pytest.mark.parametrize(
    ("error", "code"),
    [(KeyboardInterrupt(), EXIT_INTERRUPTED),
     (FileNotFoundError(2, "No such file or directory", "/gone/x.csv"), 2),
     (PermissionError(13, "Permission denied", "/ro/x.csv"), 2)],
)  # fmt: skip
def test_interrupts_and_os_errors_end_in_one_line(error, code, capsys):
    def work():
        raise error

    with pytest.raises(SystemExit) as exit_info:
        run_guarded(work)
    assert exit_info.value.code == code
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_an_unwritable_output_is_one_line(drive, tmp_path):
    _, path = drive
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = _run("data", "convert", path, blocker / "sub" / "out.csv")
    assert result.exit_code == 2
    errors = [line for line in result.output.splitlines() if line.lower().startswith("error")]
    assert len(errors) == 1 and "is a file" in errors[0] and "Traceback" not in result.output


# ----------------------------------------------------------------- 3. damaged sensor folders
def _fake_sensor(folder):
    (folder / "ml").mkdir(parents=True)
    (folder / "ml" / "model.safetensors").write_bytes(RNG.bytes(4096))
    (folder / "vmm2.json").write_text(json.dumps({"q": 1.0}))
    (folder / "adaptation").mkdir()
    (folder / "adaptation" / "car.json").write_text("{}")
    return {"files": file_digests(folder)}


def test_every_read_file_is_hashed_but_the_mutable_state(tmp_path):
    manifest = _fake_sensor(tmp_path)
    assert sorted(manifest["files"]) == ["ml/model.safetensors", "vmm2.json"]
    verify_folder(tmp_path, manifest)  # intact


@pytest.mark.parametrize("damage", ["flip", "scale", "truncate", "delete"])
def test_a_damaged_sensor_file_is_named_in_one_line(tmp_path, damage):
    manifest = _fake_sensor(tmp_path)
    weights = tmp_path / "ml" / "model.safetensors"
    data = bytearray(weights.read_bytes())
    if damage == "flip":
        i = int(RNG.integers(len(data)))
        data[i] ^= 1 << int(RNG.integers(8))
    elif damage == "scale":
        with np.errstate(all="ignore"):
            values = np.frombuffer(bytes(data), np.float32) * np.float32(RNG.uniform(2, 1e6))
        data = bytearray(values.tobytes())
    elif damage == "truncate":
        data = data[: int(RNG.integers(1, len(data)))]
    if damage == "delete":
        weights.unlink()
    else:
        weights.write_bytes(bytes(data))
    with pytest.raises(DataError, match="model.safetensors") as info:
        verify_folder(tmp_path, manifest)
    assert "\n" not in str(info.value)


def test_an_older_sensor_without_digests_loads_with_a_note(tmp_path):
    _fake_sensor(tmp_path)
    with pytest.warns(UserWarning, match="without file digests"):
        verify_folder(tmp_path, {})


def test_an_impossible_component_is_dropped_and_named():
    comps = {"beta_vm1": 0.01, "beta_vm2": float(RNG.choice([-1, 1]) * RNG.uniform(1.1, 1e7))}
    assert beta_range.screen(comps) == ("beta_vm2_out_of_range",)
    assert math.isnan(comps["beta_vm2"]) and comps["beta_vm1"] == 0.01
    assert beta_range.screen({"beta_vm1": math.inf, "beta_vm2": 0.0}) == (
        "beta_vm1_out_of_range",)  # fmt: skip


def test_the_sensor_never_outputs_an_impossible_beta(one_thread):
    import torch

    from helpers.sensor import make_bundle
    from uahl.sensor import VirtualSensor

    bundle = make_bundle()
    rec = synthetic_recording(400, seed=3)
    clean = VirtualSensor(bundle).run(rec.inputs, rec.time)
    with torch.no_grad():
        for p in bundle.ml_model.parameters():
            p.mul_(float(RNG.uniform(50, 500)))
    damaged = VirtualSensor(bundle).run(rec.inputs, rec.time)
    lo, hi = beta_range.BETA_MIN, beta_range.BETA_MAX
    assert all(lo <= e.beta <= hi for e in damaged)
    flagged = [e for e in damaged if "beta_ml_out_of_range" in e.faults]
    assert flagged and all(e.flags & e.flags.ML_FALLBACK for e in flagged)
    assert all(math.isnan(e.components["beta_ml"]) for e in flagged)
    assert not any(e.flags & e.flags.BETA_OUT_OF_RANGE for e in clean)


# ----------------------------------------------------------------- 4. scale factors
def _factor(key: str) -> float:
    """A factor that is no unit conversion: 4-20 or its inverse (the bands hold the clean
    drives' range with a margin, so that a factor below about 3.5 on a_y or the yaw rate
    can pass: docs/data.md lists the detection rates). A_y only upwards: its check reads
    the samples with |a_y| > 1 m/s², which a shrunk a_y leaves too few of (a known gap,
    docs/data.md)."""
    f = float(RNG.uniform(4.0, 20.0))
    up = key == "lateral_acceleration" or RNG.random() < 0.5
    return f if up else 1.0 / f


@pytest.mark.parametrize("key", ["yaw_rate", "lateral_acceleration", "steering_wheel_angle",
                                 "speedometer"])  # fmt: skip
@pytest.mark.parametrize("draw", range(3))
def test_a_wrong_scale_is_refused_on_read(drive, tmp_path, key, draw):
    rec, _ = drive
    inputs = rec.inputs.copy()
    inputs[:, signals.IDX[key]] *= _factor(key)
    problems = consistency.check_physics(inputs, names={})
    assert any(p.fatal for p in problems), (key, [p.message for p in problems])
    damaged = rec.with_inputs(inputs) if hasattr(rec, "with_inputs") else None
    path = tmp_path / f"{key}.parquet"
    from dataclasses import replace

    io.write_canonical(damaged or replace(rec, inputs=inputs), path)
    with pytest.raises(DataError):
        io.read_recording(path)


def test_clean_drives_pass_every_scale_and_timing_check():
    for seed in RNG.integers(0, 1000, size=4):
        report = check_recording(synthetic_recording(3000, seed=int(seed)))
        assert not report.failed and not report.refused, report.to_text()


# ----------------------------------------------------------------- 5. ragged rows
def test_ragged_rows_are_left_out_never_shifted(drive, tmp_path):
    rec, path = drive
    lines = path.read_text().splitlines()
    rows = sorted(RNG.choice(np.arange(100, len(lines) - 100), size=3, replace=False))
    for r in rows:
        cells = lines[r].split(",")
        del cells[int(RNG.integers(1, len(cells)))]
        lines[r] = ",".join(cells)
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="ragged row"):
        io.read_recording(ragged)
    logged = io.read_as_logged(ragged, physics_checks=False)
    assert len(logged) == len(rec) - len(rows)
    assert any("ragged" in n for n in logged.notes)
    kept = np.setdiff1d(np.arange(len(rec)), np.asarray(rows) - 1)
    np.testing.assert_allclose(logged.inputs, rec.inputs[kept], rtol=1e-9, atol=1e-9)


def test_a_ragged_stream_row_is_a_flagged_missing_sample(one_thread):
    from helpers.sensor import make_bundle
    from uahl.cli.run_cmds import ragged_tick
    from uahl.sensor import VirtualSensor

    sensor = VirtualSensor(make_bundle())
    rec = synthetic_recording(60, seed=1)
    sensor.run(rec.inputs, rec.time)
    est = ragged_tick(sensor, 61, 10, 11)
    assert "ragged_row" in est.faults and est.flags & est.flags.MISSING_TICK


# ----------------------------------------------------------------- 6. timing
@pytest.mark.parametrize("key", ["yaw_rate", "steering_wheel_angle"])
def test_a_clock_offset_is_flagged_and_a_stated_shift_corrects_it(key):
    caught = 0
    for seed in RNG.integers(0, 1000, size=8):
        rec = synthetic_recording(3000, seed=int(seed))
        offset = float(RNG.uniform(0.3, 0.6))
        lagged = shift_channels(rec, {key: -offset})  # the channel comes `offset` s late
        caught += any(not c.passed for c in signal_lags(lagged.time, lagged.inputs))
        corrected = shift_channels(lagged, {key: offset})
        assert all(c.passed for c in signal_lags(corrected.time, corrected.inputs))
    # A lag is an estimate: a drive whose transients repeat can hide it (measured: about
    # 70 % of yaw-rate offsets of 0.3 s are caught and about half of the steering's, none
    # on a clean drive; docs/data.md).
    assert caught >= {"yaw_rate": 4, "steering_wheel_angle": 2}[key]


def test_a_stretched_time_axis_is_named():
    rec = synthetic_recording(600, seed=2)
    stretch = float(RNG.choice([10.0, 0.1, 1000.0]))
    assert not rate_check(rec.time * stretch).passed
    assert rate_check(rec.time).passed


def test_data_check_prints_every_check_with_its_tolerance(drive, tmp_path):
    rec, path = drive
    result = _run("data", "check", path)
    assert result.exit_code == 0, result.output
    for name in (
        "lateral_gain",
        "rear_track",
        "speedometer_gain",
        "steering_gain",
        "yaw_vs_lateral",
        "yaw_vs_wheels",
        "steering_vs_yaw",
        "sample_rate",
    ):
        assert name in result.output and "tolerance" in result.output
    lagged = shift_channels(synthetic_recording(3000, seed=5), {"yaw_rate": -0.5})
    bad = tmp_path / "lagged.csv"
    io.write_revsted(lagged, bad)
    result = _run("data", "check", bad)
    assert result.exit_code == 2 and "FAILS" in result.output
    result = _run("data", "check", bad, "--shift", "yaw_rate=0.5")
    assert result.exit_code == 0, result.output


# ----------------------------------------------------------------- 6. timing: the reference
def _speed(rec):
    return rec.inputs[:, [signals.IDX[k] for k in signals.WHEEL_SPEED_KEYS]].mean(axis=1)


def test_the_reference_lag_after_an_estimate_is_measured_and_flagged():
    rec = synthetic_recording(3000, seed=int(RNG.integers(100)))
    estimate = rec.target + np.random.default_rng(1).normal(0, 2e-4, len(rec))
    clean, corr = reference_lag([(rec.target, estimate, _speed(rec))], 0.02)
    assert clean.passed and abs(clean.measured) < 0.02 and corr > 0.9
    offset = float(RNG.uniform(0.3, 0.8))
    late = shift_channels(rec, {"sideslip": -offset})  # the reference comes offset s late
    lagged, _ = reference_lag([(late.target, estimate, _speed(rec))], 0.02)
    assert not lagged.passed and abs(lagged.measured - offset) < 0.05
    assert "--reference-shift" in lagged.problem({}).message
    # pieces are joined with a gap: two recordings give the lag of each
    two, _ = reference_lag([(late.target, estimate, _speed(rec))] * 2, 0.02)
    assert abs(two.measured - offset) < 0.05
    assert not reference_lag([], 0.02)[0].tested


def test_a_shift_keeps_a_missing_reference_missing():
    rec = synthetic_recording(200, seed=1)
    target = rec.target.copy()
    target[50:60] = np.nan
    from dataclasses import replace

    moved = shift_channels(replace(rec, target=target), {"sideslip": 0.1}).target  # 5 rows
    assert np.isnan(moved[45:55]).all() and np.isfinite(moved[:45]).all()
    assert np.isfinite(moved[55:]).all()
    np.testing.assert_allclose(moved[60:190], rec.target[65:195], atol=1e-7)  # t0 ~ 1.7e9 s


@pytest.fixture(scope="module")
def tiny_sensor(tmp_path_factory):
    from helpers.sensor import tiny_sensor_dir

    return tiny_sensor_dir(tmp_path_factory, "damaged")


def _late_reference_copy(data, target, seconds):
    """The benchmark folder ``data`` copied to ``target`` with its reference β read
    ``seconds`` late (the first rows hold its first value)."""
    import shutil

    import pandas as pd

    shutil.copytree(data, target)
    rows = int(round(seconds * signals.SAMPLE_RATE_HZ))
    for path in sorted(target.glob("*.csv")):
        frame = pd.read_csv(path)
        column = next(c for c in frame.columns if c in signals.TARGET.revsted_names)
        frame[column] = frame[column].shift(rows).bfill()
        frame.to_csv(path, index=False)


@pytest.mark.usefixtures("one_thread")
def test_evaluate_states_the_reference_lag_and_corrects_a_stated_offset(tiny_sensor, tmp_path):
    data = tiny_sensor.parent / "data"
    result = _run("evaluate", tiny_sensor, data, "--scenarios", "all", "--report",
                  tmp_path / "clean", "--no-progress")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "reference β lag after the sensor's output" in result.output
    clean = json.loads((tmp_path / "clean" / "tables.json").read_text())
    lag = clean["reference_lag"]["output"]
    assert lag["passed"] and abs(lag["lag_s"]) < 0.05, lag
    assert "warning: reference β" not in result.output
    _late_reference_copy(data, tmp_path / "late", 0.5)
    result = _run("evaluate", tiny_sensor, tmp_path / "late", "--scenarios", "all",
                  "--report", tmp_path / "late_report", "--no-progress")  # fmt: skip
    assert result.exit_code == 0, result.output
    flagged = [line for line in result.output.splitlines() if "warning: reference β" in line]
    assert len(flagged) == 1 and "--reference-shift" in flagged[0], result.output
    late = json.loads((tmp_path / "late_report" / "tables.json").read_text())
    assert abs(late["reference_lag"]["output"]["lag_s"] - 0.5) < 0.05
    result = _run("evaluate", tiny_sensor, tmp_path / "late", "--scenarios", "all",
                  "--report", tmp_path / "fixed", "--no-progress", "--reference-shift", "0.5")
    assert result.exit_code == 0, result.output
    assert "warning: reference β" not in result.output
    fixed = json.loads((tmp_path / "fixed" / "tables.json").read_text())
    assert fixed["reference_shift_s"] == 0.5 and fixed["reference_lag"]["output"]["passed"]
    name = clean["sensor_output"]["table1_name"]
    mae = {k: t["table1"][name]["mae_deg"] for k, t in
           (("clean", clean), ("late", late), ("fixed", fixed))}  # fmt: skip
    assert mae["fixed"] < mae["late"] and mae["fixed"] == pytest.approx(mae["clean"], rel=0.05)
    assert "--reference-shift" in (tmp_path / "fixed" / "report.md").read_text()


@pytest.mark.usefixtures("one_thread")
def test_run_flags_a_late_channel_and_a_stated_shift_corrects_it(tiny_sensor, tmp_path):
    lagged = shift_channels(synthetic_recording(3000, seed=5), {"yaw_rate": -0.5})
    path = tmp_path / "lagged.csv"
    io.write_revsted(lagged, path)
    result = _run("run", tiny_sensor, path, "--out", tmp_path / "out.csv")
    assert result.exit_code == 0, result.output
    assert "_lag" in result.output
    result = _run("run", tiny_sensor, path, "--out", tmp_path / "fixed.csv", "--shift",
                  "yaw_rate=0.5")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "_lag" not in result.output and "clock offset corrected" in result.output
    result = _run("run", tiny_sensor, tmp_path, "--out", tmp_path / "folder_out", "--shift",
                  "yaw_rate=0.5")  # fmt: skip
    assert result.exit_code == 2 and "is a folder" in result.output
    result = _run("run", tiny_sensor, path, "--out", tmp_path / "bad.csv", "--shift", "yaw=1")
    assert result.exit_code == 2 and "--shift" in result.output
