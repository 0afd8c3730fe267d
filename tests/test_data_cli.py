"""``uahl data inspect / convert / split`` through the real click entry point."""

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from uahl.cli import main
from uahl.data.io import read_recording, revsted_frame, write_revsted
from uahl.data.manifest import DatasetManifest, RecordingEntry, write_manifest
from uahl.data.recording import Scenario
from uahl.data.splits import read_split
from uahl.data.synthetic import synthetic_recording


def _run(*args):
    return CliRunner().invoke(main, list(map(str, args)))


def test_inspect_good_file(tmp_path):
    rec = synthetic_recording(1000, seed=1)
    path = write_revsted(rec, tmp_path / "r.csv")
    result = _run("data", "inspect", path)
    assert result.exit_code == 0, result.output
    out = result.output
    assert "rows      1000" in out
    assert "duration  19.980 s" in out
    assert "rate      50.000 Hz" in out
    assert "verdict   loads" in out
    # Ranges are printed in file units (km/h): the speedometer's max as in the file.
    speedo_max = pd.read_csv(path)["speedo_obd"].max()
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("speedo_obd"))
    assert "km/h" in line and f"{speedo_max:.4g}" in line


def test_inspect_reports_gaps_and_fails_without_traceback(tmp_path):
    frame = revsted_frame(synthetic_recording(800, seed=2))
    frame = frame.drop(index=range(300, 305)).reset_index(drop=True)
    path = tmp_path / "gap.csv"
    frame.to_csv(path, index=False)
    result = _run("data", "inspect", path)
    assert result.exit_code == 2
    assert "gaps      1: row 301 (0.12 s)" in result.output
    assert "does NOT load" in result.output
    assert "Traceback" not in result.output
    error_lines = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(error_lines) == 1 and "row 301" in error_lines[0]
    assert isinstance(result.exception, SystemExit)


def test_inspect_missing_file():
    result = _run("data", "inspect", "/nonexistent/x.csv")
    assert result.exit_code == 2 and "does not exist" in result.output


def test_convert_round_trip_csv_parquet(tmp_path):
    rec = synthetic_recording(500, seed=3, noise=0.01)
    src = write_revsted(rec, tmp_path / "r.csv")
    result = _run("data", "convert", src, tmp_path / "c.parquet")
    assert result.exit_code == 0, result.output
    assert "500 rows, canonical schema" in result.output
    canon = pd.read_parquet(tmp_path / "c.parquet")
    assert list(canon.columns[:3]) == ["time", "speedometer", "steering_wheel_angle"]
    result = _run("data", "convert", tmp_path / "c.parquet", tmp_path / "back.csv",
                  "--schema", "revsted")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert (tmp_path / "back.csv").read_bytes() == src.read_bytes()


def test_convert_fill_gaps(tmp_path):
    frame = revsted_frame(synthetic_recording(800, seed=4))
    frame = frame.drop(index=range(300, 305)).reset_index(drop=True)
    path = tmp_path / "gap.csv"
    frame.to_csv(path, index=False)
    assert _run("data", "convert", path, tmp_path / "x.csv").exit_code == 2
    result = _run("data", "convert", path, tmp_path / "x.csv", "--fill-gaps")
    assert result.exit_code == 0, result.output
    assert "800 rows" in result.output and "5 gap row(s) interpolated" in result.output
    back = read_recording(tmp_path / "x.csv")
    assert np.flatnonzero(back.extra["gap_filled"]).tolist() == [300, 301, 302, 303, 304]


def test_split_command(tmp_path):
    entries = []
    for i in range(2):
        rec = synthetic_recording(5000, name=f"r{i}", seed=i)
        write_revsted(rec, tmp_path / f"r{i}.csv")
        entries.append(
            RecordingEntry(
                file=f"r{i}.csv",
                scenarios=[Scenario(f"r{i}/{k}", k * 500, (k + 1) * 500) for k in range(10)],
            )
        )
    write_manifest(tmp_path, DatasetManifest(recordings=entries))
    result = _run("data", "split", tmp_path, tmp_path / "split.json", "--seed", "3")
    assert result.exit_code == 0, result.output
    split = read_split(tmp_path / "split.json")
    assert len(split.train) + len(split.validation) + len(split.test) == 20
    assert split.seed == 3
    assert f"train {len(split.train)}" in result.output
    assert not split.every_maneuver
    covered = _run("data", "split", tmp_path, tmp_path / "split2.json", "--seed", "3",
                   "--every-maneuver")  # fmt: skip
    assert covered.exit_code == 0, covered.output
    assert read_split(tmp_path / "split2.json").every_maneuver


def test_inspect_truncated_file_summarises_complete_rows(tmp_path):
    path = write_revsted(synthetic_recording(400, seed=6), tmp_path / "t.csv")
    text = path.read_text()
    path.write_text(text[: text.rindex("\n", 0, len(text) - 1) + 20])  # cut the last line
    result = _run("data", "inspect", path)
    assert result.exit_code == 2
    assert "rows      399" in result.output and "summary covers data rows 1-399" in result.output
    assert "truncated file" in result.output and "Traceback" not in result.output


def test_convert_to_an_unwritable_place_is_one_line(tmp_path):
    src = write_revsted(synthetic_recording(200, seed=4), tmp_path / "r.csv")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    result = _run("data", "convert", src, blocker / "out.parquet")
    assert result.exit_code == 2 and "Traceback" not in result.output
    errors = [ln for ln in result.output.splitlines() if ln.startswith("Error:")]
    assert len(errors) == 1 and f"cannot write {blocker / 'out.parquet'}" in errors[0]
    assert f"{blocker} is a file" in errors[0]
    assert set(tmp_path.iterdir()) == {src, blocker}  # no temporary file left behind


def test_inspect_shows_the_ratios_behind_a_unit_verdict(tmp_path):
    frame = revsted_frame(synthetic_recording(800, seed=5))
    frame["Yawrate_obd"] = np.deg2rad(frame["Yawrate_obd"])
    path = tmp_path / "rad.csv"
    frame.to_csv(path, index=False)
    result = _run("data", "inspect", path)
    assert result.exit_code == 2
    physics = next(ln for ln in result.output.splitlines() if ln.startswith("physics"))
    k = float(physics.split("a_y/(v*yaw) ")[1].split(",")[0])
    assert k == pytest.approx(180 / np.pi, rel=0.05)  # the factor 57 the error names
    assert "rad/s where deg/s" in result.output
