"""`uahl simulate` writes a loadable dataset with its manifest."""

import json

import numpy as np
from click.testing import CliRunner

from uahl.cli import main


def test_simulate_command_writes_revsted_files_and_manifest(tmp_path):
    out = tmp_path / "bench"
    result = CliRunner().invoke(
        main, ["simulate", "--preset", "small", "--hours", "0.006", "--seed", "11",
               "--out", str(out), "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "uahl-dataset/1" and manifest["seed"] == 11
    assert manifest["simulator"]["config"]["hours"] == 0.006
    from uahl.data.io import load_dataset

    recs = load_dataset(out)
    assert len(recs) == len(manifest["recordings"])
    rows = sum(len(r) for r in recs)
    assert rows == sum(sc["stop"] - sc["start"] for e in manifest["recordings"]
                       for sc in e["scenarios"])
    # Every maneuver gets at least one scenario of >= 10 s, so a tiny request grows.
    from uahl.simulate.benchmark import plan_scenarios
    from uahl.simulate.config import BenchmarkConfig

    specs = plan_scenarios(BenchmarkConfig.preset("small", hours=0.006, seed=11))
    assert rows == sum(round(s.duration * 50) for s in specs)
    assert len(specs) == 7 and min(s.duration for s in specs) >= 10.0
    assert all(np.isfinite(r.inputs).all() and r.has_target for r in recs)


def test_simulate_rejects_a_bad_preset(tmp_path):
    result = CliRunner().invoke(main, ["simulate", "--preset", "huge", "--out", str(tmp_path)])
    assert result.exit_code != 0
    assert "huge" in result.output


def test_simulate_unwritable_output_fails_fast_in_one_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    result = CliRunner().invoke(
        main, ["simulate", "--preset", "small", "--out", str(blocker / "sub")])
    assert result.exit_code == 2
    assert "cannot create the output folder" in result.output
    assert "Traceback" not in result.output and "simulate 1" not in result.output
