"""A fitted sensor moved to another car (uahl.sensor.transfer, ``uahl fit --init``):
the k minutes are whole scenarios of train/validation in a seeded order; the onboard
copy has no β; (b) re-identifies the physics with the target's wheelbase and keeps the
ML model and fusions; (c)/(d) refit the fusions / fine-tune the model (``-m slow``)."""

from __future__ import annotations

import pytest
import torch

from uahl.data.splits import SplitManifest
from uahl.data.synthetic import synthetic_recording
from uahl.errors import ConfigError
from uahl.sensor.transfer import ML_FREE_SCALE, TransferConfig, first_minutes, onboard_only


def test_the_finetuning_minutes_are_whole_training_and_validation_scenarios():
    split = SplitManifest(train=["a", "b", "c"], validation=["d"], test=["e"],
                          durations={"a": 100.0, "b": 200.0, "c": 50.0, "d": 400.0,
                                     "e": 900.0})
    chosen = first_minutes(split, 5.0, seed=0)
    assert "e" not in chosen and len(set(chosen)) == len(chosen)
    total = sum(split.durations[s] for s in chosen)
    assert total >= 300.0 and total - split.durations[chosen[-1]] < 300.0
    assert first_minutes(split, 5.0, seed=0) == chosen  # deterministic
    assert set(first_minutes(split, 100.0, seed=1)) == {"a", "b", "c", "d"}


def test_onboard_only_drops_beta_and_keeps_everything_else():
    rec = synthetic_recording(200, seed=1)
    (copy,) = onboard_only([rec])
    assert rec.has_target and not copy.has_target
    assert (copy.inputs == rec.inputs).all() and copy.scenarios == rec.scenarios


def test_finetuning_the_model_needs_minutes():
    with pytest.raises(ConfigError, match="finetune_minutes > 0"):
        TransferConfig(finetune_ml=True)


@pytest.mark.slow
def test_a_smart_sensor_moved_to_the_golf_step_by_step(tmp_path):
    from click.testing import CliRunner

    from helpers.sensor import tiny_bundle
    from uahl.cli import main
    from uahl.sensor import load
    from uahl.simulate import VEHICLES, benchmark_config, generate_benchmark

    torch.set_num_threads(1)
    source = tiny_bundle(tmp_path)
    generate_benchmark(benchmark_config("small", "vw_golf", hours=0.05), out_dir=tmp_path / "golf",
                       workers=1)
    sensor = tmp_path / "sensor"
    runner = CliRunner()
    b = runner.invoke(main, ["fit", str(tmp_path / "golf"), "--init", str(sensor),
                             "--out", str(tmp_path / "b"), "--no-progress"])
    assert b.exit_code == 0, b.output
    assert "from the sensor in" in b.output and "vw_golf (wheelbase 2.637 m" in b.output
    moved = load(tmp_path / "b")
    golf = VEHICLES["vw_golf"].vehicle.params
    assert moved.params.wheelbase == golf.wheelbase and moved.params.lr == golf.lr
    assert moved.params.steering_ratio == pytest.approx(golf.steering_ratio, rel=0.1)
    assert moved.vmm2.params == moved.params
    assert moved.vmm2.noise.q == source.vmm2.noise.q  # VMM-2's noise stays the source's
    assert moved.manifest["vehicle"]["name"] == "vw_golf"
    assert moved.manifest["transfer"]["source_vehicle"] == "smart_fortwo"
    trust = moved.manifest["transfer"]["ml_trust"]  # the β-free check of the ML model
    assert trust["scale"] >= 1.0 and moved.ml_variance_scale == trust["scale"]
    assert trust["source"] == source.manifest["fusion_data"]["ml_vmm2_disagreement"]
    assert sum(trust["target"]["rows"]) > 0 and "ML variance ×" in b.output
    if trust["scale"] >= ML_FREE_SCALE:  # the output then reads no ML column
        assert moved.manifest["transfer"]["output"]["chosen"] == moved.default_fusion
        assert not {"beta_ml", "delta_ml"} & set(moved.fusions[moved.default_fusion].columns)
    else:
        assert moved.default_fusion == source.default_fusion
    for name, fusion in source.fusions.items():  # (b) keeps the fusions
        assert moved.fusions[name].columns == fusion.columns
    w0 = next(source.ml_model.parameters()).detach().clone()  # a weight, not a buffer
    assert torch.equal(next(moved.ml_model.parameters()), w0)
    d = runner.invoke(main, ["fit", str(tmp_path / "golf"), "--init", str(sensor),
                             "--finetune-minutes", "1", "--finetune-ml",
                             "--out", str(tmp_path / "d"), "--no-progress"])
    assert d.exit_code == 0, d.output
    tuned = load(tmp_path / "d")
    record = tuned.manifest["transfer"]
    assert record["finetune_minutes_used"] >= 1.0
    assert record["ml_finetune"]["epochs"] == 3
    assert not torch.equal(next(tuned.ml_model.parameters()).detach(), w0)
    assert record["fusions"]["fusion_fit_windows"] > 0
    assert tuned.default_fusion == record["fusions"]["sensor_output"]["chosen"]  # on the Golf
    bad = runner.invoke(main, ["fit", str(tmp_path / "golf"), "--finetune-minutes", "1",
                               "--out", str(tmp_path / "x")])
    assert bad.exit_code != 0 and "--init" in bad.output
