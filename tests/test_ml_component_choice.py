"""The sensor's ML component chosen among registered networks on the validation split."""

from __future__ import annotations

import json

import pytest
import torch

from helpers.sensor import TINY_INFORMER, tiny_data
from uahl.data.splits import split_scenarios
from uahl.errors import ConfigError
from uahl.sensor import load
from uahl.sensor.fit import FitConfig, fit_sensor


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("ml_choice")
    recordings = tiny_data(tmp / "data")
    config = FitConfig(preset="compact", epochs=1, train_stride=10,
                       model_overrides=dict(TINY_INFORMER), gf_components=(1, 2),
                       ablations=False, progress=False, ml_candidates=("ann_sse",),
                       baselines=("ann_sse",))
    split = split_scenarios(recordings, fractions=(0.5, 0.3, 0.2), seed=0)
    lines: list[str] = []
    bundle, report = fit_sensor(recordings, tmp / "sensor", config, split=split,
                                echo=lines.append)
    return tmp, bundle, report, lines


def test_the_candidate_of_the_lowest_validation_mae_is_the_ml_component(fitted):
    tmp, bundle, report, lines = fitted
    choice = report.choices["ml_component"]
    scores = choice["validation_mae_deg"]
    assert set(scores) == {"informer_star", "ann_sse"}
    assert all(v is not None and v > 0 for v in scores.values())
    assert choice["chosen"] == min(scores, key=scores.get)
    assert bundle.ml_name == choice["chosen"]
    assert bundle.ml_model.output == "student_t"
    assert any(line.startswith("  ML component: ") for line in lines)
    # The loaded sensor is the chosen one, and the manifest says why.
    loaded = load(tmp / "sensor")
    assert loaded.ml_name == choice["chosen"]
    manifest = json.loads((tmp / "sensor" / "manifest.json").read_text())
    assert manifest["choices"]["ml_component"]["chosen"] == choice["chosen"]


def test_a_candidate_with_a_student_t_head_never_overwrites_the_point_baseline(fitted):
    tmp, bundle, report, _ = fitted
    work = tmp / "sensor-training"
    assert (work / "ann_sse-student_t").is_dir() and (work / "ann_sse").is_dir()
    assert bundle.baselines["ANN-SSE"].model.output == "point"
    # Every candidate is on the same budget as the baseline.
    trained = report.training
    ann_t = trained.get("ML (ANN-SSE*)") or trained["ML (ANN-SSE*) (candidate)"]
    for key in ("train_windows", "train_stride", "epochs_max", "batch_size"):
        assert ann_t[key] == trained["ANN-SSE"][key]


def test_an_unknown_candidate_is_refused_by_name():
    with pytest.raises(ConfigError, match="unknown model"):
        FitConfig(ml_candidates=("no_such_net",))


def test_the_cli_names_an_unknown_candidate_in_one_line(tmp_path):
    from click.testing import CliRunner

    from uahl.cli import main

    for args in (["fit", str(tmp_path), "--out", str(tmp_path / "s"), "--ml-candidates",
                  "ann_sse,bogus"],
                 ["demo", "--out", str(tmp_path / "d"), "--ml-candidates", "bogus"]):
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 2
        assert "--ml-candidates: unknown model(s) ['bogus']" in result.output
        assert result.output.count("\n") == 1
