"""One contract every registered ML model keeps, with either output head.

Shapes for both horizons, eval determinism and batch independence, the save/load round
trip through safetensors + JSON, a positive Student-t variance with δ_ml clipped at
1 deg², the loss each head trains with, gradients reaching every parameter, and
``predict_windows`` equal to the per-batch path it replaced.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uahl.data.synthetic import synthetic_recording
from uahl.data.windows import Normalizer, WindowDataset
from uahl.errors import ConfigError
from uahl.ml.checkpoint import load_model, save_model
from uahl.ml.pipeline import predict_windows
from uahl.ml.registry import DEFAULT_OUTPUT, MODEL_NAMES, MODELS, build_model, make_config
from uahl.ml.student_t import DELTA_CLIP_RAD2, student_t_nll

pytestmark = pytest.mark.usefixtures("one_thread")

WINDOW = {"encoder_length": 12, "context_length": 4, "forecast_length": 2}
SMALL = {
    "informer_star": {"d_model": 16, "n_heads": 2, "d_ff": 32, "dropout": 0.0},
    "informer": {"d_model": 16, "n_heads": 2, "d_ff": 32, "dropout": 0.0},
    "dnn": {"taps": 5, "hidden": (8, 8)},
    "ann_sse": {"hidden": 8},
    "rann": {"projection": 8, "hidden": 8, "head_hidden": 8},
}
CASES = [(name, out) for name in MODEL_NAMES for out in ("student_t", "point")]


def _model(name, output, seed=0):
    torch.manual_seed(seed)
    cfg = make_config(name, "compact", output=output, **WINDOW, **SMALL[name])
    model = build_model(name, cfg)
    model.set_target_scaling(0.001, 0.02)
    return model


def _batch(model, n=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    w = model.window
    return {
        "x_enc": torch.randn(n, w.encoder_length, 9, generator=g),
        "x_dec": torch.randn(n, w.decoder_length, 9, generator=g),
        "y": 0.02 * torch.randn(n, w.n_outputs, generator=g),
    }


@pytest.fixture(scope="module")
def windows():
    rec = synthetic_recording(700, scenario_length=350, noise=0.01)
    norm = Normalizer.fit([rec])
    return norm, WindowDataset([rec], normalizer=norm, stride=3, **WINDOW)


def test_every_model_has_its_paper_head_by_default():
    assert {n: make_config(n, "compact").output for n in MODEL_NAMES} == DEFAULT_OUTPUT
    assert DEFAULT_OUTPUT["informer_star"] == "student_t"
    assert all(DEFAULT_OUTPUT[n] == "point" for n in ("informer", "dnn", "ann_sse", "rann"))
    assert [n for n in MODEL_NAMES if MODELS[n].student_t] == ["informer_star"]


def test_the_registry_names_table_1_and_its_classes():
    """Table 1's baselines in its order with its names; every entry's classes exist in
    uahl.ml and fit together; the sensor's ML row is starred."""
    from uahl.ml.interface import SideslipModel, WindowSpec
    from uahl.ml.registry import BASELINE_DISPLAY_NAMES, BASELINES, entry, ml_display_name

    assert BASELINES == ("dnn", "ann_sse", "rann", "informer")
    assert BASELINE_DISPLAY_NAMES == ("DNN", "ANN-SSE", "RANN", "Informer")
    assert MODEL_NAMES == (*BASELINES, "informer_star")
    assert MODELS["informer_star"].display_name == "Informer*"
    assert ml_display_name("informer_star") == "ML (Informer*)"
    assert ml_display_name("ann_sse") == "ML (ANN-SSE*)"
    for name, e in MODELS.items():
        assert e.name == name and e.module.startswith("uahl.ml.")
        assert issubclass(e.config_class, WindowSpec) and issubclass(e.model_class, SideslipModel)
        assert isinstance(build_model(name, make_config(name, "compact", **SMALL[name])),
                          e.model_class)  # fmt: skip
    with pytest.raises(ConfigError, match="unknown model 'lstm'; known: dnn, ann_sse"):
        entry("lstm")
    with pytest.raises(ConfigError, match="needs a DNNConfig"):
        build_model("dnn", make_config("rann", "compact"))


@pytest.mark.parametrize(("name", "output"), CASES)
def test_shapes_and_horizons(name, output):
    model = _model(name, output).eval()
    batch = _batch(model)
    keys = {"mu", "sigma", "nu"} if output == "student_t" else {"mu"}
    if output == "student_t" and getattr(model.config, "epistemic", "none") != "none":
        keys |= {"epistemic"}  # the novelty term's added variance (uahl.ml.novelty)
    with torch.no_grad():
        full = model(batch)
        first = model(batch, horizon="L")
    assert set(full) == keys and set(first) == keys
    for k in keys:
        assert full[k].shape == (5, 3) and first[k].shape == (5, 1)
        # t = L alone (the decoder computes one row) equals column 0 of all steps.
        torch.testing.assert_close(first[k][:, 0], full[k][:, 0], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(("name", "output"), CASES)
def test_eval_is_deterministic_and_batch_rows_independent(name, output):
    model = _model(name, output).eval()
    batch = _batch(model)
    a, b = model.predict(batch), model.predict(batch)
    assert torch.equal(a.beta, b.beta)
    one = model.predict({k: v[2:3] for k, v in batch.items()})
    torch.testing.assert_close(one.beta[0], a.beta[2], rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize(("name", "output"), CASES)
def test_save_load_round_trip(name, output, tmp_path, windows):
    norm, _ = windows
    model = _model(name, output).eval()
    save_model(tmp_path, model, name=name, normalizer=norm, sample_rate_hz=50.0)
    loaded, norm2, meta = load_model(tmp_path)
    assert loaded.config == model.config and meta["sample_rate_hz"] == 50.0
    assert not list(tmp_path.glob("*.pt")) and not list(tmp_path.glob("*.pkl"))
    batch = _batch(model, seed=3)
    for key in ("beta", "variance", "sigma", "nu"):
        a, b = getattr(model.predict(batch), key), getattr(loaded.predict(batch), key)
        assert (a is None) == (b is None) == (output == "point" and key != "beta")
        if a is not None:
            assert torch.equal(a, b)
    np.testing.assert_array_equal(norm2.input_std, norm.input_std)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_student_t_variance_positive_delta_clipped(name):
    model = _model(name, "student_t").eval()
    batch = _batch(model, n=64)
    batch = {k: v * 30 for k, v in batch.items()}  # far outside the training range
    p = model.predict(batch)
    assert (p.sigma > 0).all() and (p.nu >= 3).all()
    torch.testing.assert_close(p.variance, p.nu / (p.nu - 2) * p.sigma**2)
    assert (p.variance > 0).all()
    assert (p.delta <= DELTA_CLIP_RAD2).all()
    torch.testing.assert_close(p.delta, p.variance.clamp(max=DELTA_CLIP_RAD2))


@pytest.mark.parametrize(("name", "output"), CASES)
def test_loss_is_the_heads_own(name, output):
    """Student-t heads train by the NLL of Eq. 4 (summed over steps), point heads by MSE."""
    model = _model(name, output).eval()
    batch = _batch(model)
    out = model(batch)
    y = (batch["y"] - 0.001) / 0.02
    if output == "student_t":
        want = student_t_nll(y, out["mu"], out["sigma"], out["nu"]).sum(-1).mean()
    else:
        want = ((out["mu"] - y) ** 2).sum(-1).mean()
    torch.testing.assert_close(model.loss(out, batch["y"]), want)


@pytest.mark.parametrize(("name", "output"), CASES)
def test_gradients_reach_every_parameter(name, output):
    model = _model(name, output).train()
    batch = _batch(model, n=16)
    model.loss(model(batch), batch["y"]).backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None, pname
        assert torch.isfinite(p.grad).all(), pname
        assert p.grad.abs().sum() > 0, pname


def _old_predict_windows(model, dataset, batch_size=512):
    """The per-batch path predict_windows replaced: all F+1 steps, column 0 kept."""
    parts = {}
    with torch.inference_mode():
        for start in range(0, len(dataset), batch_size):
            idx = np.arange(start, min(start + batch_size, len(dataset)))
            pred = model.predict(dataset.get_batch(idx))
            for key in ("beta", "variance", "delta", "sigma", "nu"):
                value = getattr(pred, key)
                if value is not None:
                    parts.setdefault(key, []).append(value[:, 0].double().numpy())
    return {k: np.concatenate(v) for k, v in parts.items()}


@pytest.mark.parametrize(("name", "output"), CASES)
def test_predict_windows_equals_the_old_path(name, output, windows):
    _, ds = windows
    model = _model(name, output).train()  # predict_windows switches to eval and back
    want = _old_predict_windows(model, ds)
    got = predict_windows(model, ds, batch_size=7)
    assert model.training
    assert set(got) == set(want)
    # 1e-6 in normalised target units (float32 round-off of other batch sizes): 2e-8 rad.
    beta_tol = 1e-6 * float(model.target_scale)
    for key, value in want.items():
        assert got[key].shape == (len(ds),)
        if key == "beta":
            np.testing.assert_allclose(got[key], value, rtol=0, atol=beta_tol)
        else:
            np.testing.assert_allclose(got[key], value, rtol=1e-5, atol=0)
    threads = torch.get_num_threads()
    every = predict_windows(model, ds, horizon="all", num_threads=2)
    assert torch.get_num_threads() == threads
    assert every["beta"].shape == (len(ds), 3)
    np.testing.assert_allclose(every["beta"][:, 0], want["beta"], rtol=0, atol=beta_tol)
