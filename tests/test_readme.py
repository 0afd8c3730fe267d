"""The README's command walk-through runs exactly as written, line by line."""

import json
import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

from uahl.data.io import read_recording

README = Path(__file__).parents[1] / "README.md"


def walkthrough_commands() -> list[str]:
    text = README.read_text()
    block = re.search(r"<!-- walkthrough:start -->\s*```bash\n(.*?)```", text, re.S)
    assert block, "README lost its walk-through block"
    return [line.split("  #")[0].strip() for line in block.group(1).splitlines() if line.strip()]


def test_readme_walkthrough_runs_as_written(tmp_path):
    uahl = Path(sys.executable).with_name("uahl")
    # A missing console script is a broken install, not a reason to skip: fail.
    assert uahl.exists(), f"console script not installed beside {sys.executable} (pip install -e .)"
    env = {**os.environ, "PATH": f"{uahl.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    commands = walkthrough_commands()
    assert len(commands) >= 10
    for command in commands:
        argv = shlex.split(command)
        assert argv[0] == "uahl", command
        done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True)
        assert done.returncode == 0, f"{command}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}"
        assert "Traceback" not in done.stderr, command
    # The outputs are what the README says they are.
    assert (tmp_path / "sim" / "manifest.json").is_file()
    nominal = json.loads((tmp_path / "nominal" / "manifest.json").read_text())
    assert nominal["simulator"]["config"]["variation"]["stiffness_session_range"] == 0.0
    back = pd.read_csv(tmp_path / "rec0.csv")
    original = pd.read_csv(tmp_path / "sim" / "sim_000_driver_1_calm_dry.csv")
    pd.testing.assert_series_equal(back["Yawrate_obd"], original["Yawrate_obd"], rtol=1e-9)
    pred = pd.read_csv(tmp_path / "pred.csv")
    assert {"beta_ml_deg", "delta_ml_deg2"} <= set(pred.columns)
    assert (pred["delta_ml_deg2"] <= 1.0 + 1e-9).all()
    assert (tmp_path / "h1.png").stat().st_size > 1000
    # The sensor: a bundle of JSON + safetensors, its report, and the streaming outputs.
    assert {p.suffix for p in (tmp_path / "sensor").rglob("*") if p.is_file()} <= {
        ".json", ".safetensors", ".onnx"}
    tables = json.loads((tmp_path / "report" / "tables.json").read_text())
    assert {"UAHL-EF", "UAHL-DF", "UAHL-GF", "VMM-1", "VMM-2"} <= set(tables["table1"])
    # --exact-beta: the evaluation also scores against the exact β, and no Table 1 MAE
    # falls below the reference's own error.
    floor = tables["exact_beta"]["reference_error"]["mae_deg"]
    assert 0 < floor < min(row["mae_deg"] for row in tables["table1"].values())
    run = pd.read_csv(tmp_path / "run.csv")
    assert len(run) == len(original) and run["beta_deg"].notna().all()
    assert (run["beta_low90_deg"] <= run["beta_deg"]).all()
    assert (run["beta_deg"] <= run["beta_high90_deg"]).all()
    # A folder of drives: each output the single-file run's; one summary row per drive.
    fleet = pd.read_csv(tmp_path / "fleet" / "summary.csv")
    assert len(fleet) == 4 and (fleet["status"] == "ok").all() and fleet["drive"].is_unique
    assert (tmp_path / "fleet" / "sim_000_driver_1_calm_dry.csv").read_bytes() == (
        tmp_path / "run.csv").read_bytes()  # fmt: skip
    assert (fleet["mae_deg"] > 0).all() and fleet["coverage90"].between(0, 1).all()
    # --adapt --save-adaptation: the learnt state per car, bounded and valid.
    (state_file,) = (tmp_path / "sensor" / "adaptation").glob("*.json")
    state = json.loads(state_file.read_text())
    assert state_file.stem == "smart_fortwo" and all(state["valid"].values())
    assert state["estimators"]["steering_offset"]["evidence_s"] > 0
    onnx = pd.read_csv(tmp_path / "run_onnx.csv")
    assert len(onnx) == len(back) == len(run)
    # The same recording (CSV vs its canonical parquet) on onnxruntime: torch's β to 1e-4°.
    np.testing.assert_allclose(onnx["time"], run["time"], rtol=0, atol=1e-4)
    np.testing.assert_allclose(onnx["beta_deg"], run["beta_deg"], rtol=0, atol=1e-4)
    assert (onnx["flags"] == run["flags"]).all()
    # Vehicle logs: the guessed map finds the yaw rate's clockwise sign, the log converts.
    assert tomllib.loads((tmp_path / "car.toml").read_text())["signals"]["yaw_rate"]["sign"] == -1
    assert len(read_recording(tmp_path / "drive.parquet")) == 1499
    assert pd.read_csv(tmp_path / "drive_beta.csv")["beta_deg"].notna().all()
    # A bus-off replayed as logged: one row per 20 ms tick, the gap's ticks flagged "gap".
    cut = pd.read_csv(tmp_path / "cut_beta.csv")
    np.testing.assert_allclose(np.diff(cut["time"]), 0.02, atol=1e-6)
    assert 18 <= cut["flags"].str.split("|").apply(lambda f: "gap" in f).sum() <= 26
