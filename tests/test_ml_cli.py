"""``uahl train`` / ``uahl predict`` end to end on a small synthetic dataset folder."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from uahl.cli import main
from uahl.data.io import write_canonical
from uahl.data.synthetic import synthetic_recording
from uahl.signals import DEG

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture
def dataset(tmp_path):
    folder = tmp_path / "data"
    for k in range(10):
        rec = synthetic_recording(400, name=f"rec{k:02d}", seed=k, noise=0.005)
        write_canonical(rec, folder / f"rec{k:02d}.csv")
    return folder


def _train(runner, dataset, out, model, *options):
    """``uahl train DATASET --model MODEL --out OUT OPTIONS… --no-progress``."""
    return runner.invoke(
        main,
        ["train", str(dataset), "--model", model, "--out", str(out), *options, "--no-progress"],
    )


def test_train_then_predict(dataset, tmp_path):
    runner = CliRunner()
    out = tmp_path / "ckpt"
    result = _train(runner, dataset, out, "dnn", "--epochs", "2", "--stride", "3", "--seed", "3")
    assert result.exit_code == 0, result.output
    assert "dnn: 2 epoch(s)" in result.output
    split = json.loads((out / "split.json").read_text())
    assert split["seed"] == 3 and len(split["test"]) >= 1
    pred_file = tmp_path / "pred.csv"
    result = runner.invoke(
        main, ["predict", str(out), str(dataset), "--out", str(pred_file), "--scenarios", "test"]
    )
    assert result.exit_code == 0, result.output
    frame = pd.read_csv(pred_file)
    assert {"recording", "scenario_id", "row", "time", "beta_ml_deg", "beta_true_deg"} <= set(frame)
    assert set(frame["scenario_id"]) == set(split["test"])
    # 400 rows per file, L + F = 105 → 296 windows per test scenario; rows are t = L.
    assert len(frame) == 296 * len(split["test"]) and frame["row"].min() == 99
    assert np.isfinite(frame["beta_ml_deg"]).all()
    rec = synthetic_recording(400, name="rec00", seed=0, noise=0.005)
    first = frame[frame["recording"] == frame["recording"].iloc[0]].iloc[0]
    assert first["time"] == pytest.approx(rec.time[int(first["row"])], abs=1e-3)  # full precision
    # A corrupt weights file is one clear line naming it, exit 2, no traceback.
    (out / "model.safetensors").write_bytes(b"garbage")
    result = runner.invoke(main, ["predict", str(out), str(dataset), "--out", str(pred_file)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert f"{out / 'model.safetensors'}: not a readable safetensors file" in result.output


def test_predict_student_t_writes_delta_in_square_degrees(dataset, tmp_path):
    runner = CliRunner()
    out = tmp_path / "ckpt"
    result = _train(runner, dataset, out, "informer_star", "--epochs", "1", "--stride", "20")
    assert result.exit_code == 0, result.output
    pred_file = tmp_path / "pred.csv"
    assert (
        runner.invoke(main, ["predict", str(out), str(dataset), "--out", str(pred_file)]).exit_code
        == 0
    )
    frame = pd.read_csv(pred_file)
    assert (frame["delta_ml_deg2"] <= 1.0 + 1e-9).all()
    np.testing.assert_allclose(
        frame["delta_ml_deg2"], np.minimum(frame["variance_ml_deg2"], 1.0), rtol=1e-5
    )
    assert (frame["nu_ml"] >= 3).all()
    assert DEG > 0


def test_bad_checkpoint_is_a_clear_error(dataset, tmp_path):
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "config.json").write_text("{}")
    result = CliRunner().invoke(
        main, ["predict", str(tmp_path / "bad"), str(dataset), "--out", str(tmp_path / "p.csv")]
    )
    assert result.exit_code == 2 and "not a uahl ML checkpoint" in result.output


def test_cli_model_choices_are_the_registry_without_torch():
    """`uahl train --model` offers the registered models, and loading the CLI (the
    registry with it) imports no torch."""
    import subprocess
    import sys

    from uahl.cli import main
    from uahl.ml.registry import MODEL_NAMES

    train = main.commands["train"]
    choices = next(p for p in train.params if p.name == "model").type.choices
    assert tuple(choices) == MODEL_NAMES
    code = "import sys, uahl.cli, uahl.ml.registry; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
