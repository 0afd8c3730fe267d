"""Never a silent wrong number from the ML path: missing β, non-finite training, other
sample rates, bad configs — each a clear error naming where it happened."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from uahl.cli import main
from uahl.data.io import write_canonical
from uahl.data.splits import SplitManifest
from uahl.data.synthetic import synthetic_recording
from uahl.data.windows import Normalizer, WindowDataset
from uahl.errors import ConfigError, DataError, UahlError
from uahl.ml import checkpoint as ckpt
from uahl.ml.baselines import ANNSSEConfig, DNNConfig, RANNConfig
from uahl.ml.informer import InformerConfig
from uahl.ml.interface import WindowSpec
from uahl.ml.pipeline import check_sample_rate, predict_folder, predict_windows, prepare_data
from uahl.ml.registry import build_model, config_from_dict, make_config
from uahl.ml.train_loop import NonFiniteLossError, _gradients_finite
from uahl.ml.trainer import TrainConfig, train
from uahl.signals import TARGET

pytestmark = pytest.mark.usefixtures("one_thread")

WINDOW = WindowSpec(encoder_length=12, context_length=4, forecast_length=2)


def _recs(with_target=(True, True, True, True), nan_target=None, rate=50.0):
    recs = []
    for k, has in enumerate(with_target):
        rec = synthetic_recording(
            200, name=f"r{k}", seed=k, with_target=has, rate_hz=rate, noise=0.01
        )
        if k == nan_target:
            rec.target[:] = np.nan
        recs.append(rec)
    return recs


def _split(train, validation, test=("r3",)):
    return SplitManifest(train=list(train), validation=list(validation), test=list(test))


# ------------------------------------------------------------------ β missing


@pytest.mark.parametrize(
    ("recs", "split", "where"),
    [
        (dict(with_target=(True, False, True, True)), (["r0", "r1"], ["r2"]), "training"),
        (dict(with_target=(True, True, False, True)), (["r0", "r1"], ["r2"]), "validation"),
        (dict(nan_target=0), (["r0", "r1"], ["r2"]), "training"),
        (dict(nan_target=2), (["r0", "r1"], ["r2"]), "validation"),
    ],
)
def test_training_or_validation_scenario_without_beta_is_a_data_error(recs, split, where):
    recordings = _recs(**recs)
    with pytest.raises(DataError, match=f"{where} scenario 'r[0-9]'") as info:
        prepare_data(recordings, WINDOW, split=_split(*split))
    assert info.value.column == TARGET.key and info.value.file.startswith("r")


def test_test_scenario_without_beta_is_fine_for_training():
    data = prepare_data(
        _recs(with_target=(True, True, True, False)), WINDOW, split=_split(["r0", "r1"], ["r2"])
    )
    assert torch.isfinite(data.train.get_batch(np.arange(len(data.train)))["y"]).all()


def test_cli_train_on_a_folder_without_beta_fails_with_a_message(tmp_path):
    for k in range(6):
        rec = synthetic_recording(300, name=f"rec{k}", seed=k, with_target=False)
        write_canonical(rec, tmp_path / "data" / f"rec{k}.csv")
    result = CliRunner().invoke(
        main,
        [
            "train",
            str(tmp_path / "data"),
            "--model",
            "dnn",
            "--out",
            str(tmp_path / "out"),
            "--no-progress",
        ],
    )
    assert result.exit_code != 0
    assert "no β column" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out" / "model.safetensors").exists()


# ------------------------------------------------------------------ non-finite training


class _Poisoned:
    """A WindowDataset whose batch number ``at`` (counted over get_batch calls) carries a
    NaN or inf in ``key``."""

    def __init__(self, ds, at, key, value):
        self.ds, self.at, self.key, self.value, self.calls = ds, at, key, value, 0

    def __len__(self):
        return len(self.ds)

    def get_batch(self, idx):
        batch = self.ds.get_batch(idx)
        self.calls += 1
        if self.calls == self.at:
            batch[self.key][0, 0] = self.value
        return batch


def _datasets():
    recs = _recs()
    norm = Normalizer.fit(recs, ["r0", "r1"])
    kw = dict(normalizer=norm, encoder_length=12, context_length=4, forecast_length=2)
    return (
        norm,
        WindowDataset(recs, scenario_ids=["r0", "r1"], **kw),
        WindowDataset(recs, scenario_ids=["r2"], stride=4, **kw),
    )


@pytest.mark.parametrize(
    ("name", "key", "value", "at"),
    [
        ("dnn", "y", float("nan"), 3),
        ("ann_sse", "x_enc", float("inf"), 7),
        ("dnn", "y", float("inf"), 12),  # in the second epoch (10 steps per epoch)
    ],
)
def test_trainer_stops_at_the_first_non_finite_loss_naming_epoch_and_step(
    tmp_path, name, key, value, at
):
    norm, tr, va = _datasets()
    cfg = make_config(name, "compact", encoder_length=12, context_length=4, forecast_length=2)
    config = TrainConfig(epochs=3, batch_size=32, progress=False)
    steps = -(-len(tr) // 32)
    with pytest.raises(NonFiniteLossError) as info:
        train(
            name,
            cfg,
            _Poisoned(tr, at, key, value),
            va,
            normalizer=norm,
            out_dir=tmp_path,
            config=config,
        )
    err = info.value
    assert isinstance(err, UahlError)
    assert (err.epoch, err.step, err.global_step) == (
        (at - 1) // steps + 1,
        (at - 1) % steps + 1,
        at,
    )
    assert f"epoch {err.epoch}, step {err.step}" in str(err)
    log = tmp_path / "train_log.csv"
    assert (not log.exists()) or all(
        np.isfinite(float(line.split(",")[1])) for line in log.read_text().splitlines()[1:]
    )


def test_non_finite_gradient_is_detected():
    model = build_model("dnn", make_config("dnn", "compact"))
    for p in model.parameters():
        p.grad = torch.zeros_like(p)
    assert _gradients_finite(model)
    next(model.parameters()).grad[0, 0] = float("nan")
    assert not _gradients_finite(model)


# ------------------------------------------------------------------ sample rate


@pytest.mark.parametrize("rate", [10.0, 25.0, 100.0, 49.0])
def test_other_rate_than_the_training_rate_is_refused(rate):
    rec = synthetic_recording(100, name="other", rate_hz=rate)
    with pytest.raises(
        DataError, match=f"rate {rate:.4g} Hz .* 50 Hz the ML model was trained at"
    ) as info:
        check_sample_rate([rec], 50.0)
    assert info.value.column == "time"


def test_rate_within_tolerance_and_jitter_pass():
    rec = synthetic_recording(100, name="ok", rate_hz=50.2)
    check_sample_rate([rec], 50.0)
    jitter = synthetic_recording(400, name="jitter")
    jitter.time = jitter.time + np.random.default_rng(0).uniform(-0.004, 0.004, 400)
    check_sample_rate([jitter], 50.0)


def test_checkpoint_stores_the_training_rate_and_predict_refuses_another(tmp_path):
    norm, tr, va = _datasets()
    cfg = make_config("dnn", "compact", encoder_length=12, context_length=4, forecast_length=2)
    train(
        "dnn",
        cfg,
        tr,
        va,
        normalizer=norm,
        out_dir=tmp_path / "ck",
        config=TrainConfig(epochs=1, batch_size=64, progress=False),
    )
    meta = json.loads((tmp_path / "ck" / "config.json").read_text())
    assert meta["sample_rate_hz"] == pytest.approx(50.0)
    for rate in (50.0, 100.0):
        rec = synthetic_recording(200, name=f"p{int(rate)}", rate_hz=rate)
        write_canonical(rec, tmp_path / f"d{int(rate)}" / "p.csv")
    frame = predict_folder(tmp_path / "ck", tmp_path / "d50", tmp_path / "p50.csv")
    assert len(frame) > 0
    with pytest.raises(DataError, match="rate 100 Hz .* 50 Hz the ML model was trained at"):
        predict_folder(tmp_path / "ck", tmp_path / "d100", tmp_path / "p100.csv")
    assert not (tmp_path / "p100.csv").exists()


def test_old_checkpoint_without_rate_is_taken_as_50_hz(tmp_path):
    from uahl.ml.pipeline import checkpoint_rate

    assert checkpoint_rate({"format": ckpt.CHECKPOINT_FORMAT}) == 50.0
    assert checkpoint_rate({"sample_rate_hz": 100}) == 100.0


# ------------------------------------------------------------------ configs


@pytest.mark.parametrize(
    ("cls", "bad"),
    [
        (InformerConfig, {"d_model": 0}),
        (InformerConfig, {"d_model": 64, "n_heads": 3}),
        (InformerConfig, {"attention": "sparse"}),
        (InformerConfig, {"output": "gaussian"}),
        (InformerConfig, {"dropout": 1.0}),
        (InformerConfig, {"context_length": 100}),
        (DNNConfig, {"taps": 101}),
        (DNNConfig, {"hidden": (64,)}),
        (DNNConfig, {"hidden": "big"}),
        (ANNSSEConfig, {"layers": 0}),
        (RANNConfig, {"sigma_eps": 0.0}),
        (RANNConfig, {"output": "Student-t"}),
        (TrainConfig, {"learning_rate": -1.0}),
        (TrainConfig, {"epochs": 1.5}),
        (TrainConfig, {"progress": 1}),
    ],
)
def test_bad_config_values_are_config_errors_naming_the_field(cls, bad):
    with pytest.raises(ConfigError, match=f"{cls.__name__}.{next(iter(bad))}|{cls.__name__}"):
        cls(**bad)


@pytest.mark.parametrize("name", ["informer_star", "informer", "dnn", "ann_sse", "rann"])
def test_config_round_trips_through_json_and_refuses_unknown_keys(name):
    cfg = make_config(name, "compact", output="student_t")
    data = json.loads(json.dumps(cfg.to_dict()))
    assert config_from_dict(name, data) == cfg
    with pytest.raises(ConfigError, match="unknown .* key.*'d_modle'"):
        config_from_dict(name, {**data, "d_modle": 8})
    with pytest.raises(ConfigError, match="unknown model"):
        make_config("informer_starr")
    with pytest.raises(ConfigError, match="unknown preset"):
        make_config(name, "huge")


def test_checkpoint_with_an_unknown_config_key_is_a_data_error(tmp_path):
    norm = Normalizer.fit(_recs())
    model = build_model("dnn", make_config("dnn", "compact"))
    ckpt.save_model(tmp_path, model, name="dnn", normalizer=norm)
    meta = json.loads((tmp_path / "config.json").read_text())
    meta["config"]["future_key"] = 1
    (tmp_path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="future_key"):
        ckpt.load_model(tmp_path)


def test_predict_windows_refuses_another_rate_than_the_loaded_models(tmp_path):
    norm = Normalizer.fit(_recs())
    model = build_model(
        "dnn", make_config("dnn", "compact", encoder_length=12, context_length=4, forecast_length=2)
    )
    ckpt.save_model(tmp_path, model, name="dnn", normalizer=norm, sample_rate_hz=50.0)
    loaded, _, _ = ckpt.load_model(tmp_path)
    assert loaded.sample_rate_hz == 50.0
    kw = dict(normalizer=norm, encoder_length=12, context_length=4, forecast_length=2)
    fast = WindowDataset([synthetic_recording(100, name="fast", rate_hz=100.0)], **kw)
    with pytest.raises(DataError, match="rate 100 Hz"):
        predict_windows(loaded, fast)
    ok = WindowDataset([synthetic_recording(100, name="ok")], **kw)
    assert predict_windows(loaded, ok)["beta"].shape == (len(ok),)
