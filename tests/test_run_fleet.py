"""``uahl run SENSOR_DIR FOLDER --out DIR``: every drive of a folder, each output byte for
byte the single-file run's, in this process, a local process pool and a Dask cluster; the
summary (rows, flags by kind, MAE and coverage against a reference β from the CSVs
themselves); a drive that fails; ``--strict`` per drive; the vehicle-log options on each
drive; an interrupt (between drives and inside one) and ``--resume``: nothing lost,
nothing twice."""

from __future__ import annotations

import csv
import math
import os
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from uahl.cli import main
from uahl.data.io import write_canonical
from uahl.data.synthetic import synthetic_recording
from uahl.evaluation import fleet as fleet_module
from uahl.evaluation.fleet import run_fleet
from uahl.evaluation.fleet_records import read_summary
from uahl.evaluation.fleet_settings import ReadOptions, SensorSpec

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py

ROWS = 400  # 8 s per drive: a few ML windows of the tiny model, fast
GAP = range(150, 180)  # rows removed from drive b: 30 ticks without a sample


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _csv(path):
    return list(csv.DictReader(Path(path).open()))


@pytest.fixture(scope="module")
def sensor_dir(tmp_path_factory):
    from helpers.sensor import tiny_sensor_dir

    return tiny_sensor_dir(tmp_path_factory, "fleet")


@pytest.fixture(scope="module")
def drives(sensor_dir, tmp_path_factory):
    """a.csv (clean, with β), b.csv (a 0.6 s gap), c.parquet (no β, logged at 25 Hz: the
    rate flagged), broken.csv (no rows), notes.txt (not a drive)."""
    folder = tmp_path_factory.mktemp("drives")
    sims = sorted((sensor_dir.parent / "data").glob("sim_*.csv"))
    pd.read_csv(sims[0]).head(ROWS).to_csv(folder / "a.csv", index=False)
    pd.read_csv(sims[1]).head(ROWS).drop(index=GAP).to_csv(folder / "b.csv", index=False)
    write_canonical(synthetic_recording(ROWS, seed=3, noise=0.002, with_target=False,
                                        rate_hz=25.0), folder / "c.parquet")  # fmt: skip
    (folder / "broken.csv").write_text(pd.read_csv(sims[0]).head(0).to_csv(index=False))
    (folder / "notes.txt").write_text("not a drive\n")
    return folder


@pytest.fixture(scope="module")
def single(sensor_dir, drives, tmp_path_factory):
    """Each readable drive run alone: ``uahl run SENSOR FILE --out X.csv``."""
    out = tmp_path_factory.mktemp("single")
    for file in ("a.csv", "b.csv", "c.parquet"):
        result = _run("run", sensor_dir, drives / file, "--out", out / f"{Path(file).stem}.csv")
        assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def serial(sensor_dir, drives, tmp_path_factory):
    """The fleet in this process (--workers 1): (output folder, CLI result)."""
    out = tmp_path_factory.mktemp("serial") / "out"
    return out, _run("run", sensor_dir, drives, "--out", out, "--workers", 1)


def _same_files(a: Path, b: Path, names=("a", "b", "c")) -> None:
    for name in names:
        assert (a / f"{name}.csv").read_bytes() == (b / f"{name}.csv").read_bytes(), name


def _summary(out: Path) -> dict[str, dict[str, str]]:
    rows = read_summary(out / "summary.csv")
    names = [r["drive"] for r in rows]
    assert len(names) == len(set(names)), names  # one row per drive, never two
    return {r["drive"]: r for r in rows}


def test_a_folder_replays_each_drive_as_it_runs_alone(serial, single):
    out, result = serial
    assert result.exit_code == 1, result.output  # one drive failed
    _same_files(out, single)
    assert sorted(p.name for p in out.glob("*.csv")) == ["a.csv", "b.csv", "c.csv", "summary.csv"]
    assert not list(out.rglob("*.tmp"))
    table = result.output
    assert "4 drives: 3 ok (0 resumed), 1 failed" in table
    assert "broken" in table and "no data rows" in table


def test_the_summary_agrees_with_the_outputs(serial):
    out, _ = serial
    summary = _summary(out)
    assert set(summary) == {"a", "b", "c", "broken"}
    header = next(csv.reader((out / "summary.csv").open()))
    for name in ("a", "b", "c"):
        row, ticks = summary[name], _csv(out / f"{name}.csv")
        assert row["status"] == "ok" and row["error"] == ""
        assert int(row["rows"]) == len(ticks)
        assert float(row["duration_s"]) == pytest.approx(len(ticks) * 0.02)
        assert int(row["flagged"]) == sum(t["flags"] != "ok" for t in ticks)
        kinds = Counter(k for t in ticks for k in t["flags"].split("|") if k != "ok")
        assert {c[5:]: int(row[c]) for c in header if c.startswith("flag_") and int(row[c])} \
            == dict(kinds), name  # fmt: skip
        if name == "c":  # no reference β: no scores
            assert "beta_true_deg" not in ticks[0]
            assert row["mae_deg"] == row["coverage90"] == "" and row["scored"] == "0"
            continue
        truth = np.array([float(t["beta_true_deg"]) for t in ticks])
        has = np.isfinite(truth)
        beta = np.array([float(t["beta_deg"]) for t in ticks])[has]
        low = np.array([float(t["beta_low90_deg"]) for t in ticks])[has]
        high = np.array([float(t["beta_high90_deg"]) for t in ticks])[has]
        assert int(row["scored"]) == has.sum()
        assert float(row["mae_deg"]) == pytest.approx(np.mean(np.abs(beta - truth[has])),
                                                      rel=1e-4)  # fmt: skip
        inside = np.mean((low <= truth[has]) & (truth[has] <= high))
        assert float(row["coverage90"]) == pytest.approx(inside, abs=1.5 / has.sum())
    assert int(summary["b"]["flag_gap"]) == len(GAP)  # the gap's ticks, flagged
    assert int(summary["c"]["flag_sample_rate_outside_training"]) == int(summary["c"]["rows"])
    assert "flagged sample_rate_outside_training" in summary["c"]["warnings"]
    assert not (out / "broken.csv").exists()
    assert summary["broken"]["status"] == "failed"
    assert "no data rows" in summary["broken"]["error"] and "\n" not in summary["broken"]["error"]


def test_the_scores_are_those_of_uahl_evaluate():
    """Gaussian and Student-t ticks scored by uahl.evaluation.scores, pooled by ticks."""
    from uahl.evaluation.scores import Prediction, coverage
    from uahl.metrics import point_metrics

    rng = np.random.default_rng(0)
    beta, truth = rng.normal(0, 0.02, 300), rng.normal(0, 0.02, 300)
    variance, nu = np.full(300, 1e-4), np.where(np.arange(300) < 100, math.inf, 5.0)
    truth[::7] = np.nan
    n, mae, cov = fleet_module.drive_scores(beta, variance, nu, truth)
    has = np.isfinite(truth)
    assert n == has.sum()
    assert mae == pytest.approx(point_metrics(beta[has], truth[has]).mae_deg)
    g, t = has & np.isinf(nu), has & np.isfinite(nu)
    expected = (coverage(Prediction(beta[g], variance[g]), truth[g]) * g.sum()
                + coverage(Prediction(beta[t], variance[t], nu[t]), truth[t]) * t.sum()) / n
    assert cov == pytest.approx(expected)


def test_a_local_pool_writes_the_same(sensor_dir, drives, serial, tmp_path):
    out = tmp_path / "pool"
    result = _run("run", sensor_dir, drives, "--out", out, "--workers", 2)
    assert result.exit_code == 1, result.output
    _same_files(out, serial[0])
    pool, ref = _summary(out), _summary(serial[0])
    for name, row in pool.items():
        for key in ("status", "error", "rows", "flagged", "mae_deg", "coverage90"):
            assert row[key] == ref[name][key], (name, key)
    workers = {row["worker"] for row in pool.values()}  # which took a drive: the OS's choice
    assert 1 <= len(workers) <= 2 and str(os.getpid()) not in {w.split(":")[1] for w in workers}


def test_a_dask_cluster_writes_the_same_loading_the_sensor_once(sensor_dir, drives, serial,
                                                                tmp_path, monkeypatch):  # fmt: skip
    from dask.distributed import LocalCluster

    builds = []
    build = SensorSpec.build
    monkeypatch.setattr(SensorSpec, "build", lambda self: builds.append(self) or build(self))
    out = tmp_path / "dask"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:  # fmt: skip
        result = _run("run", sensor_dir, drives, "--out", out, "--scheduler",
                      cluster.scheduler_address)  # fmt: skip
    assert result.exit_code == 1, result.output
    assert "on the Dask cluster at inproc://" in result.output
    _same_files(out, serial[0])
    assert len(builds) == 1  # one worker: the sensor loaded once for four drives
    assert _summary(out)["broken"]["status"] == "failed"


def test_resume_after_an_interrupt_between_drives(sensor_dir, drives, serial, tmp_path):
    out = tmp_path / "out"
    spec = SensorSpec(str(sensor_dir))

    def stop_after_the_first(result):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_fleet(drives, out, spec, workers=1, progress=False, on_result=stop_after_the_first)
    summary = _summary(out)
    assert [r["status"] for r in summary.values()] == ["ok", "pending", "pending", "pending"]
    assert sorted(p.name for p in out.glob("*.csv")) == ["a.csv", "summary.csv"]
    first = (out / "a.csv").stat().st_mtime_ns
    (out / ".b.csv.x1y2.tmp").write_text("half a file a killed run left")
    again = run_fleet(drives, out, spec, workers=1, progress=False, resume=True)
    assert [(r.drive, r.status, r.resumed) for r in again.results] == [
        ("a", "ok", True), ("b", "ok", False), ("broken", "failed", False), ("c", "ok", False)]
    assert (out / "a.csv").stat().st_mtime_ns == first  # done once, not again
    assert not list(out.rglob("*.tmp"))
    _same_files(out, serial[0])
    assert list(_summary(out)) == ["a", "b", "broken", "c"]
    # A third run skips every drive done; a changed drive file or setting runs again.
    os.utime(drives / "c.parquet")
    third = run_fleet(drives, out, spec, workers=1, progress=False, resume=True)
    assert [r.drive for r in third.results if not r.resumed] == ["broken", "c"]
    other = run_fleet(drives, out, SensorSpec(str(sensor_dir), ml_every=2), workers=1,
                      progress=False, resume=True)  # fmt: skip
    assert not any(r.resumed for r in other.results)


def test_an_interrupt_inside_a_drive_leaves_no_part_of_it(sensor_dir, drives, serial,
                                                         tmp_path, monkeypatch):  # fmt: skip
    out = tmp_path / "out"
    spec = SensorSpec(str(sensor_dir))
    lines = []
    line = fleet_module.csv_line

    def interrupted(row, *args):
        lines.append(1)
        if len(lines) == ROWS + 100:  # inside the second drive
            raise KeyboardInterrupt
        return line(row, *args)

    monkeypatch.setattr(fleet_module, "csv_line", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_fleet(drives, out, spec, workers=1, progress=False)
    monkeypatch.setattr(fleet_module, "csv_line", line)
    assert [r["status"] for r in _summary(out).values()] == ["ok", "pending", "pending", "pending"]
    assert not (out / "b.csv").exists() and not list(out.rglob("*.tmp"))
    result = _run("run", sensor_dir, drives, "--out", out, "--workers", 1, "--resume")
    assert result.exit_code == 1 and "4 drives: 3 ok (1 resumed), 1 failed" in result.output
    _same_files(out, serial[0])


def test_strict_keeps_its_meaning_per_drive(sensor_dir, drives, tmp_path):
    fleet = run_fleet(drives, tmp_path / "out", SensorSpec(str(sensor_dir)),
                      ReadOptions(strict=True), workers=1, progress=False)  # fmt: skip
    status = {r.drive: (r.status, r.error) for r in fleet.results}
    assert status["a"] == ("ok", "") and status["c"] == ("ok", "")
    assert status["b"][0] == "failed" and "gap of 0.62 s" in status["b"][1]
    refused = _run("run", sensor_dir, drives / "b.csv", "--out", tmp_path / "b.csv", "--strict")
    assert refused.exit_code == 2 and status["b"][1] in refused.output.replace("\n", " ")


def test_the_vehicle_log_options_apply_to_each_drive(sensor_dir, tmp_path):
    logs = tmp_path / "logs"
    assert _run("data", "log-example", logs, "--seconds", 6, "--seed", 2).exit_code == 0
    one = _run("run", sensor_dir, logs / "drive.mf4", "--map", logs / "car.toml", "--out",
               tmp_path / "drive.csv")  # fmt: skip
    assert one.exit_code == 0, one.output
    clash = _run("run", sensor_dir, logs, "--map", logs / "car.toml", "--out", tmp_path / "x")
    assert clash.exit_code == 2 and "would both write drive.csv" in clash.output
    dbc = ("--map", logs / "car.toml", "--dbc", logs / "car.dbc")
    result = _run("run", sensor_dir, logs, "--glob", "drive.*", *dbc, "--out", tmp_path / "f")
    assert result.exit_code == 2 and "would both write" in result.output
    (logs / "mdf").mkdir()
    shutil.copy(logs / "drive.mf4", logs / "mdf" / "drive.mf4")
    result = _run("run", sensor_dir, logs, "--glob", "**/*.mf4", *dbc, "--out",
                  tmp_path / "fleet", "--workers", 1)  # fmt: skip
    assert result.exit_code == 0, result.output  # drive.can.mf4 (CAN frames) through the DBC
    names = {d.name for d in fleet_module.find_drives(logs, tmp_path / "fleet", "**/*.mf4")}
    assert names == {"drive", "drive.can", "mdf/drive"}
    for name in ("drive", "mdf/drive"):
        assert (tmp_path / "fleet" / f"{name}.csv").read_bytes() == (
            tmp_path / "drive.csv").read_bytes()  # fmt: skip


def test_the_fleet_options_are_checked(sensor_dir, drives, tmp_path):
    one = _run("run", sensor_dir, drives / "a.csv", "--out", tmp_path / "a.csv", "--workers", 2)
    assert one.exit_code == 2 and "--workers apply to a FOLDER" in one.output
    saving = _run("run", sensor_dir, drives, "--out", tmp_path / "o", "--adapt",
                  "--save-adaptation")  # fmt: skip
    assert saving.exit_code == 2 and "--save-adaptation" in saving.output
    both = _run("run", sensor_dir, drives, "--out", tmp_path / "o", "--workers", 2,
                "--scheduler", "tcp://127.0.0.1:1")  # fmt: skip
    assert both.exit_code == 2 and "Dask cluster has its own workers" in both.output
    same = _run("run", sensor_dir, drives, "--out", drives)
    assert same.exit_code == 2 and not (drives / "summary.csv").exists()
    none = _run("run", sensor_dir, drives, "--glob", "*.mf4", "--out", tmp_path / "o")
    assert none.exit_code == 2 and "no drives" in none.output
    a_file = tmp_path / "a_file.csv"
    a_file.write_text("x")
    into_file = _run("run", sensor_dir, drives, "--out", a_file)
    assert into_file.exit_code == 2 and "existing file" in into_file.output


def test_adapt_starts_each_drive_from_the_sensor_folder(sensor_dir, drives, tmp_path):
    result = _run("run", sensor_dir, drives, "--glob", "[ab].csv", "--adapt", "--out",
                  tmp_path / "fleet", "--workers", 1)  # fmt: skip
    assert result.exit_code == 0, result.output
    for name in ("a", "b"):
        one = _run("run", sensor_dir, drives / f"{name}.csv", "--adapt", "--out",
                   tmp_path / f"{name}.csv")  # fmt: skip
        assert one.exit_code == 0, one.output
        assert (tmp_path / "fleet" / f"{name}.csv").read_bytes() == (
            tmp_path / f"{name}.csv").read_bytes()  # fmt: skip
    row = _summary(tmp_path / "fleet")["b"]
    assert float(row["adapt_steering_ratio"]) > 0
