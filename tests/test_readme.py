"""The README's command walk-through runs exactly as written, line by line."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

README = Path(__file__).parents[1] / "README.md"


def walkthrough_commands() -> list[str]:
    text = README.read_text()
    block = re.search(r"<!-- walkthrough:start -->\s*```bash\n(.*?)```", text, re.S)
    assert block, "README lost its walk-through block"
    return [line.split("  #")[0].strip() for line in block.group(1).splitlines() if line.strip()]


def test_readme_walkthrough_runs_as_written(tmp_path):
    uahl = Path(sys.executable).with_name("uahl")
    if not uahl.exists():
        pytest.skip(f"console script not installed beside {sys.executable}")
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
    back = pd.read_csv(tmp_path / "rec0.csv")
    original = pd.read_csv(tmp_path / "sim" / "sim_000_driver_1_calm_dry.csv")
    pd.testing.assert_series_equal(back["Yawrate_obd"], original["Yawrate_obd"], rtol=1e-9)
    pred = pd.read_csv(tmp_path / "pred.csv")
    assert {"beta_ml_deg", "delta_ml_deg2"} <= set(pred.columns)
    assert (pred["delta_ml_deg2"] <= 1.0 + 1e-9).all()
    assert (tmp_path / "h1.png").stat().st_size > 1000
