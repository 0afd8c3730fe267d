"""The main job, end to end on the small benchmark (what `uahl demo` runs)."""

import json

import numpy as np
import pytest

from uahl.data.io import load_dataset
from uahl.data.splits import read_split
from uahl.data.windows import WindowDataset
from uahl.demo import DemoConfig, run_demo
from uahl.errors import ConfigError
from uahl.sensor import batch_estimates, load
from uahl.sensor.fit import scenarios_of
from uahl.signals import DEG


def test_demo_runs_every_stage_and_reports_consistent_tables(tmp_path):
    lines: list[str] = []
    result = run_demo(
        DemoConfig(out_dir=tmp_path, benchmark="small", epochs=1, train_stride=20,
                   baselines=("dnn",), workers=1, progress=False),  # fmt: skip
        echo=lines.append,
    )
    text = "\n".join(lines)
    for artefact in (
        "data/manifest.json",
        "sensor/manifest.json",
        "sensor/split.json",
        "sensor/vmm2.json",
        "sensor/ml/model.safetensors",
        "sensor/fusions/DF.safetensors",
        "sensor/baselines/dnn/model.safetensors",
        "report/report.md",
        "report/tables.json",
        "report/figure_eight.png",
        "report/timings.json",
    ):
        assert (tmp_path / artefact).is_file(), artefact
    t1 = result.tables["table1"]
    chosen = result.tables["sensor_output"]
    output = f"UAHL (sensor output: {chosen['display']})"
    assert chosen["chosen"] == result.tables["default_fusion"] and chosen["table1_name"] == output
    # The ML component is the candidate of the lower validation MAE (Informer* or ANN-SSE).
    from uahl.ml.registry import ml_display_name

    ml_choice = result.tables["choices"]["ml_component"]
    scores = ml_choice["validation_mae_deg"]
    assert set(scores) == {"informer_star", "ann_sse"}
    assert ml_choice["chosen"] == min(scores, key=scores.get)
    ml_row = ml_display_name(ml_choice["chosen"])
    assert set(t1) == {"DNN", ml_row, "VMM-1", "VMM-2", "UAHL-EF", "UAHL-DF",
                       "UAHL-GDF", "UAHL-GF", "UAHL-PF", output}  # fmt: skip
    assert t1[output] == t1.get(chosen["display"], t1[output])
    # Per condition, the four uncertainty scores of every estimator with a distribution.
    by_cond = result.tables["uncertainty_by_condition"][output]
    assert set(next(iter(by_cond.values()))) == {"nll", "coverage90", "width90_deg", "crps_deg"}
    rows = result.tables["rows_by_condition"]
    assert set(rows) == {"fusion_fit", "fusion_check", "test"}
    assert rows["test"]["rows"] == result.tables["n_windows"]
    assert result.tables["environment"]["torch_threads"] >= 1
    # The demo's data hold the exact β: every Table 1 row is also scored against it, and
    # no row beats the reference's own error against the reference.
    exact = result.tables["exact_beta"]
    floor = exact["reference_error"]["mae_deg"]
    assert set(exact["table1"]) == set(t1) and 0.01 < floor < 0.5
    assert all(row["mae_deg"] > floor for row in t1.values())
    assert result.tables["quality_targets"]["output_mae_vs_best"]["reference_floor"] == floor
    # The report and the printed summary lead with the exact β where the data hold it.
    report = (tmp_path / "report" / "report.md").read_text()
    exact_at = report.index("## Against the exact β: Table 1 and Table 2")
    assert exact_at < report.index("## Table 1: point errors")
    assert exact_at < report.index("## The sensor's output")
    assert "| the reference itself |" in report
    assert result.tables["n_windows"] > 300
    for row in t1.values():
        assert 0 < row["mae_deg"] <= np.sqrt(row["mse_deg2"]) + 1e-12 <= row["maxe_deg"] + 1e-9
        assert row["maxe_deg"] < 20.0
    # The physics claims the benchmark must show: VMM-1 fails at high |a_y| and speed.
    t2 = result.tables["table2"]["VMM-1"]
    assert t2["v>20km/h, |ay|>3"] > 3 * t2["v>20km/h, |ay|<=3"]
    assert t1["VMM-2"]["mae_deg"] < t1["VMM-1"]["mae_deg"]
    _check_table3(tmp_path, result.tables)
    _check_timings(tmp_path, result.timings_s, text)
    # The printed Table 1 is the saved one.
    saved = json.loads((tmp_path / "report" / "tables.json").read_text())
    df = saved["table1"]["UAHL-DF"]
    assert f"{'UAHL-DF':<24}{df['mae_deg']:>9.3f}{df['mse_deg2']:>9.3f}" in text
    assert "stage timings" in text
    # The identified steering ratio is near the simulator's 20.5.
    identified = json.loads((tmp_path / "sensor" / "manifest.json").read_text())["choices"][
        "identified"]
    assert identified["steering_ratio"][0] == pytest.approx(20.5, rel=0.1)


TABLE3 = {"DF (ML, VMM-1)": "DF-ml-vm1", "DF (ML, VMM-2)": "DF-ml-vm2",
          "DF (VMM-1, VMM-2)": "DF-vm1-vm2"}  # fmt: skip


def _check_table3(root, tables):
    """Table 3 recomputed: each two-component DF on the test windows (every 5th t = L)."""
    bundle = load(root / "sensor")
    split = read_split(root / "sensor" / "split.json")
    test = scenarios_of(load_dataset(root / "data"), split.test)
    w = bundle.window
    assert set(tables["table3"]) == set(TABLE3)
    errors = {name: [] for name in TABLE3}
    for rec, est in zip(test, batch_estimates(bundle, test), strict=True):
        rows = WindowDataset([rec], encoder_length=w.encoder_length,
                             context_length=w.context_length, forecast_length=w.forecast_length,
                             normalizer=bundle.normalizer, stride=DemoConfig().eval_stride).row_t
        for name, key in TABLE3.items():  # fmt: skip
            errors[name].append(np.abs(est[f"beta_{key}"][rows] - rec.target[rows]) / DEG)
    for name, parts in errors.items():
        err = np.concatenate(parts)
        assert err.size == tables["n_windows"]
        row = tables["table3"][name]
        assert row["mae_deg"] == pytest.approx(err.mean(), rel=1e-6), name
        assert row["maxe_deg"] == pytest.approx(err.max(), rel=1e-6), name


def _check_timings(root, timings, text):
    """The stages add up (each rounded to 0.1 s), and the saved and printed ones agree."""
    stages = ("simulate", "fit", "evaluate")
    # Each ML candidate's training is its own stage (fit/train_ml_<name>).
    ml_stages = [k for k in timings if k.startswith("fit/train_ml")]
    assert set(ml_stages) == {"fit/train_ml_informer_star", "fit/train_ml_ann_sse"}
    assert all(timings[k] > 0 for k in (*stages, *ml_stages, "fit/train_dnn"))
    assert timings["total"] == pytest.approx(sum(timings[k] for k in stages), abs=0.25)
    fit_parts = [v for k, v in timings.items() if k.startswith("fit/")]
    assert sum(fit_parts) <= timings["fit"] + 0.05 * len(fit_parts) + 0.1
    assert json.loads((root / "report" / "timings.json").read_text()) == timings
    printed = ", ".join(f"{k} {v}" for k, v in timings.items() if "/" not in k)
    assert f"stage timings [s]: {printed}" in text


def test_demo_config_rejects_bad_values(tmp_path):
    with pytest.raises(ConfigError, match="benchmark"):
        DemoConfig(out_dir=tmp_path, benchmark="huge")
    with pytest.raises(ConfigError, match="hours"):
        DemoConfig(out_dir=tmp_path, hours=-1.0)
    with pytest.raises(ConfigError, match="eval_stride"):
        DemoConfig(out_dir=tmp_path, eval_stride=0)


def test_cli_defaults_are_the_demo_configs():
    """`uahl demo`'s option defaults are DemoConfig's (the CLI keeps literals so that
    `uahl --help` does not import torch)."""
    from uahl.cli.demo import COMMANDS
    from uahl.demo import DemoConfig

    demo_cmd = next(c for c in COMMANDS if c.name == "demo")
    defaults = {p.name: p.default for p in demo_cmd.params}
    config = DemoConfig()
    for name in ("epochs", "train_stride", "eval_stride", "seed", "workers"):
        assert defaults[name] == getattr(config, name), name
