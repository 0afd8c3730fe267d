"""Informer*, its attention, distilling, Student-t head and the baselines (issue 5)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.attention_reference import reference_prob_sparse, unfused_layer_forward
from uahl.ml.attention import (
    AttentionLayer,
    FullAttention,
    ProbAttention,
    full_attention,
    prob_sparse_attention,
    sparse_budget,
)
from uahl.ml.decoder import DecoderLayer
from uahl.ml.embedding import sinusoidal_encoding
from uahl.ml.encoder import DistillingLayer
from uahl.ml.informer import Informer, InformerConfig
from uahl.ml.registry import MODEL_NAMES, build_model, make_config
from uahl.ml.student_t import (
    DELTA_CLIP_RAD2,
    delta_ml,
    predictive_variance,
    student_t_loss,
    student_t_nll,
)
from uahl.signals import DEG

TINY = {"d_model": 16, "n_heads": 2, "d_ff": 32, "dropout": 0.0}


pytestmark = pytest.mark.usefixtures("one_thread")


def _qkv(n=2, h=2, l_q=12, l_k=12, d=8, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return tuple(
        torch.randn(n, h, length, d, generator=g, dtype=dtype) for length in (l_q, l_k, l_k)
    )


def _batch(n=3, cfg: InformerConfig | None = None, seed=0):
    cfg = cfg or InformerConfig(**TINY)
    g = torch.Generator().manual_seed(seed)
    return {
        "x_enc": torch.randn(n, cfg.encoder_length, 9, generator=g),
        "x_dec": torch.randn(n, cfg.decoder_length, 9, generator=g),
        "y": 0.02 * torch.randn(n, cfg.n_outputs, generator=g),
    }


# ------------------------------------------------------------------ attention


def test_budget_is_clamped_so_length_one_samples_one_key():
    assert sparse_budget(5, 1) == 1  # the official code gives 0 and an IndexError
    assert sparse_budget(5, 100) == 25
    assert sparse_budget(5, 50) == 20
    assert sparse_budget(5, 31) == 20
    assert sparse_budget(5, 7) == 7
    with pytest.raises(ValueError):
        sparse_budget(5, 0)


@pytest.mark.parametrize("causal", [False, True])
def test_prob_sparse_equals_full_attention_when_all_queries_active(causal):
    q, k, v = _qkv(l_q=20, l_k=20)
    full = full_attention(q, k, v, causal=causal)
    # The sparse code path itself with u = L_Q (every query active) ...
    sample = torch.randint(20, (20, 5), generator=torch.Generator().manual_seed(1))
    sparse = prob_sparse_attention(q, k, v, n_top=20, key_sample=sample, causal=causal)
    torch.testing.assert_close(sparse, full, rtol=1e-12, atol=1e-12)
    # ... and the module when c·⌈ln L⌉ >= L.
    module = ProbAttention(factor=10, causal=causal, max_len=20).eval()
    torch.testing.assert_close(module(q, k, v), full, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("causal", [False, True])
def test_prob_sparse_matches_loop_reference(causal):
    q, k, v = _qkv(n=2, h=2, l_q=16, l_k=16, d=4, seed=3)
    sample = torch.randint(16, (16, 6), generator=torch.Generator().manual_seed(2))
    got = prob_sparse_attention(q, k, v, n_top=5, key_sample=sample, causal=causal)
    want = reference_prob_sparse(q, k, v, 5, sample.tolist(), causal)
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10)


def test_masked_lazy_queries_get_the_running_mean_not_the_running_sum():
    q, k, v = _qkv(n=1, h=1, l_q=96, l_k=96, d=8, seed=4)
    sample = torch.randint(96, (96, 10), generator=torch.Generator().manual_seed(0))
    out = prob_sparse_attention(q, k, v, n_top=1, key_sample=sample, causal=True)
    running_mean = v.cumsum(2) / torch.arange(1, 97, dtype=v.dtype).view(96, 1)
    lazy = (out - running_mean).abs().amax(-1)[0, 0] < 1e-12
    assert int(lazy.sum()) == 95  # all but the one active query
    norms = out[0, 0].norm(dim=-1)
    assert float(norms[-1]) < 2.0  # the running sum would give ~ sqrt(96)·|v| here


def test_eval_key_sample_is_fixed_and_no_random_op_runs():
    torch.manual_seed(0)
    layer = ProbAttention(factor=2, max_len=64).eval()
    q, k, v = _qkv(l_q=60, l_k=60, dtype=torch.float32)
    state = torch.get_rng_state()
    a, b = layer(q, k, v), layer(q, k, v)
    assert torch.equal(torch.get_rng_state(), state)  # no draw from the global RNG
    assert torch.equal(a, b)
    assert torch.equal(layer.key_sample(60, 60, q.device), layer.key_sample(60, 60, q.device))
    # Longer than max_len still deterministic (buffer rows reused cyclically).
    s1, s2 = layer.key_sample(200, 200, q.device), layer.key_sample(200, 200, q.device)
    assert torch.equal(s1, s2) and int(s1.max()) < 200


def test_training_key_sample_follows_its_generator():
    layer = ProbAttention(factor=2, max_len=64).train()
    q, k, v = _qkv(l_q=60, l_k=60, dtype=torch.float32)
    layer.generator = torch.Generator().manual_seed(5)
    a = layer(q, k, v)
    layer.generator = torch.Generator().manual_seed(5)
    b = layer(q, k, v)
    c = layer(q, k, v)
    assert torch.equal(a, b)
    assert not torch.equal(b, c)  # a new sample each step


def test_attention_dropout_is_applied_in_training_only():
    q, k, v = _qkv(l_q=40, l_k=40, dtype=torch.float32)
    for layer in (ProbAttention(factor=2, dropout=0.5, max_len=40), FullAttention(dropout=0.5)):
        clean = type(layer)(
            **({"factor": 2, "max_len": 40} if isinstance(layer, ProbAttention) else {})
        )
        if isinstance(layer, ProbAttention):
            layer.generator = torch.Generator().manual_seed(0)
            clean.generator = torch.Generator().manual_seed(0)
        clean.train()
        layer.train()
        torch.manual_seed(0)
        dropped = layer(q, k, v)
        reference = clean(q, k, v)  # same key sample, no dropout
        assert (dropped - reference).abs().max() > 1e-3
        layer.eval()
        clean.eval()
        torch.testing.assert_close(layer(q, k, v), clean(q, k, v))


def test_one_head_and_batch_one_do_not_mix_samples():
    layer = AttentionLayer(8, 1, kind="prob", factor=1, max_len=30).eval()
    x = torch.randn(3, 30, 8)
    together = layer(x, x)
    for i in range(3):
        alone = layer(x[i : i + 1], x[i : i + 1])
        torch.testing.assert_close(alone, together[i : i + 1], rtol=1e-5, atol=1e-6)


def test_keep_last_gives_the_same_rows_as_the_full_decoder_layer():
    torch.manual_seed(0)
    layer = DecoderLayer(
        16, 2, 32, attention="prob", factor=2, dropout=0.0, max_len=31, sample_seed=0
    )
    layer.eval()
    x, memory = torch.randn(2, 31, 16), torch.randn(2, 50, 16)
    torch.testing.assert_close(
        layer(x, memory, keep_last=6), layer(x, memory)[:, -6:], rtol=1e-5, atol=1e-6
    )


# ------------------------------------------------------------------ distilling, embedding


@pytest.mark.parametrize("length", [1, 2, 3, 7, 8, 25, 50, 99, 100])
def test_distilling_halves_the_length_rounding_up(length):
    layer = DistillingLayer(8).eval()
    out = layer(torch.randn(2, length, 8))
    assert out.shape == (2, math.ceil(length / 2), 8)


def test_distilling_named_lengths():
    layer = DistillingLayer(4).eval()
    assert layer(torch.randn(1, 100, 4)).shape[1] == 50
    assert layer(torch.randn(1, 7, 4)).shape[1] == 4


def test_positional_encoding_formula():
    pe = sinusoidal_encoding(10, 6)
    p, i = 7, 1
    assert pe[p, 2 * i] == pytest.approx(math.sin(p / 10000 ** (2 * i / 6)), abs=1e-6)
    assert pe[p, 2 * i + 1] == pytest.approx(math.cos(p / 10000 ** (2 * i / 6)), abs=1e-6)


# ------------------------------------------------------------------ Student-t


def test_student_t_nll_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    y, mu = (
        torch.randn(50, 6, generator=g, dtype=torch.float64),
        torch.randn(50, 6, dtype=torch.float64, generator=g),
    )
    sigma = torch.rand(50, 6, generator=g, dtype=torch.float64) + 0.05
    nu = 3 + 10 * torch.rand(50, 6, generator=g, dtype=torch.float64)
    want = -torch.distributions.StudentT(nu, mu, sigma).log_prob(y)
    torch.testing.assert_close(student_t_nll(y, mu, sigma, nu), want, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(student_t_loss(y, mu, sigma, nu), want.sum(-1).mean())
    var = torch.distributions.StudentT(nu, mu, sigma).variance
    torch.testing.assert_close(predictive_variance(sigma, nu), var)


def test_student_t_nll_gradcheck_float64():
    g = torch.Generator().manual_seed(1)
    args = [
        torch.randn(4, 3, generator=g, dtype=torch.float64),
        torch.randn(4, 3, generator=g, dtype=torch.float64),
        torch.rand(4, 3, generator=g, dtype=torch.float64) + 0.2,
        torch.rand(4, 3, generator=g, dtype=torch.float64) * 5 + 3,
    ]
    for a in args[1:]:
        a.requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda m, s, n: student_t_loss(args[0], m, s, n), tuple(args[1:])
    )


def test_delta_ml_is_clipped_at_one_square_degree():
    var = torch.tensor([0.1 * DEG**2, DEG**2, 4 * DEG**2])
    torch.testing.assert_close(delta_ml(var), torch.tensor([0.1 * DEG**2, DEG**2, DEG**2]))
    assert DELTA_CLIP_RAD2 == pytest.approx((math.pi / 180) ** 2)


def test_head_constraints_and_si_prediction():
    cfg = InformerConfig(**TINY)
    model = Informer(cfg)
    model.set_target_scaling(0.01, 0.02)
    batch = _batch(cfg=cfg)
    with torch.no_grad():
        out = model.eval()(batch)
    assert float(out["sigma"].min()) >= cfg.sigma_eps and float(out["nu"].min()) >= 3.0
    pred = model.predict(batch)
    torch.testing.assert_close(pred.beta, out["mu"] * 0.02 + 0.01)
    torch.testing.assert_close(pred.sigma, out["sigma"] * 0.02)
    torch.testing.assert_close(
        pred.variance, out["nu"] / (out["nu"] - 2) * (0.02 * out["sigma"]) ** 2
    )
    torch.testing.assert_close(pred.delta, pred.variance.clamp(max=DEG**2))
    # The loss is in normalised units: NLL_SI = NLL_norm + (F+1)·ln(scale).
    y = batch["y"]
    si_nll = (
        -torch.distributions.StudentT(pred.nu, pred.beta, pred.sigma).log_prob(y).sum(-1).mean()
    )
    assert float(model.loss(out, y)) == pytest.approx(float(si_nll) - 6 * math.log(0.02), rel=1e-4)


# ------------------------------------------------------------------ whole models


@pytest.mark.parametrize("attention", ["prob", "full"])
@pytest.mark.parametrize(
    ("length", "context", "forecast"), [(1, 0, 0), (2, 1, 0), (7, 3, 2), (100, 25, 5)]
)
def test_shapes_batch_one_one_head_short_sequences(attention, length, context, forecast):
    cfg = InformerConfig(
        d_model=8,
        n_heads=1,
        d_ff=16,
        dropout=0.0,
        attention=attention,
        encoder_length=length,
        context_length=context,
        forecast_length=forecast,
    )
    model = Informer(cfg).eval()
    out = model(_batch(n=1, cfg=cfg))
    assert set(out) == {"mu", "sigma", "nu"}
    assert all(v.shape == (1, forecast + 1) for v in out.values())


def test_model_is_deterministic_in_eval_and_reloads_exactly():
    cfg = InformerConfig(**TINY)
    torch.manual_seed(0)
    model = Informer(cfg).eval()
    batch = _batch(cfg=cfg)
    a, b = model(batch), model(batch)
    assert all(torch.equal(a[k], b[k]) for k in a)
    clone = Informer(cfg)
    clone.load_state_dict(model.state_dict())
    c = clone.eval()(batch)
    assert all(torch.equal(a[k], c[k]) for k in a)


def test_batch_elements_are_independent_in_eval():
    cfg = InformerConfig(d_model=8, n_heads=1, d_ff=16, dropout=0.0)
    model = Informer(cfg).eval()
    batch = _batch(n=3, cfg=cfg)
    together = model(batch)["mu"]
    for i in range(3):
        alone = model({k: v[i : i + 1] for k, v in batch.items()})["mu"]
        torch.testing.assert_close(alone, together[i : i + 1], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_no_model_sees_beta(name):
    cfg = make_config(
        name, "compact", **({"d_model": 16, "n_heads": 2, "d_ff": 32} if "informer" in name else {})
    )
    torch.manual_seed(0)
    model = build_model(name, cfg).eval()
    batch = _batch(n=2, cfg=cfg)
    out = model(batch)
    perturbed = {**batch, "y": batch["y"] + 1.0, "beta": torch.ones(2)}
    out2 = model(perturbed)
    assert all(torch.equal(out[k], out2[k]) for k in out)
    assert out["mu"].shape == (2, cfg.n_outputs)
    with_beta = torch.cat([batch["x_enc"], torch.zeros(2, cfg.encoder_length, 1)], dim=-1)
    with pytest.raises(ValueError, match="onboard"):
        model({**batch, "x_enc": with_beta})


def test_outputs_at_t_L_depend_on_no_future_input_and_no_beta():
    """From a recording: changing every input after t = L and β everywhere leaves the
    estimate of window 0 bit-identical (its x_dec future rows are zeros); windows that
    contain the changed rows do change (the perturbation is seen where it may be)."""
    import dataclasses

    from uahl.data.synthetic import synthetic_recording
    from uahl.data.windows import Normalizer, WindowDataset

    cfg = InformerConfig(**{**TINY, "encoder_length": 20, "context_length": 5})
    rec = synthetic_recording(60, seed=0, noise=0.01)
    ids = [s.scenario_id for s in rec.scenarios]
    norm = Normalizer.fit([rec], ids)
    kw = {"encoder_length": 20, "context_length": 5, "forecast_length": 5, "normalizer": norm}
    row_t = int(WindowDataset([rec], **kw).window_table()["row_t"][0])
    inputs = rec.inputs.copy()
    inputs[row_t + 1 :] += 5.0
    changed = dataclasses.replace(rec, inputs=inputs, target=rec.target + 0.1)
    torch.manual_seed(0)
    model = Informer(cfg).eval()
    outs = []
    for r in (rec, changed):
        ds = WindowDataset([r], **kw)
        outs.append(model(ds.get_batch(np.arange(len(ds))))["mu"])
    assert torch.equal(outs[0][0], outs[1][0])
    assert not torch.equal(outs[0][1], outs[1][1])


def test_paper_preset_size_and_compact_preset_changes_only_width():
    paper, compact = InformerConfig.preset("paper"), InformerConfig.preset("compact")
    assert (paper.d_model, paper.n_heads, paper.d_ff, paper.factor) == (512, 8, 2048, 5)
    assert (paper.learning_rate, paper.batch_size, paper.epochs, paper.dropout) == (
        1e-4,
        128,
        20,
        0.05,
    )
    differing = {f for f in paper.to_dict() if paper.to_dict()[f] != compact.to_dict()[f]}
    assert differing == {"d_model", "n_heads", "d_ff"}
    n_params = sum(p.numel() for p in Informer(paper).parameters())
    assert 11.2e6 < n_params < 11.4e6  # the official model has 11.33 M (two embeddings)
    with pytest.raises(ValueError, match="n_heads"):
        InformerConfig(d_model=10, n_heads=3)


def test_no_squeeze_without_dim_in_ml_sources():
    src = Path(__file__).parents[1] / "src" / "uahl" / "ml"
    offenders = [p.name for p in src.glob("*.py") if re.search(r"\.squeeze\(\)", p.read_text())]
    assert offenders == []


def test_fast_dropout_rate_scale_gradient_and_eval_identity():
    from uahl.ml.dropout import Dropout, dropout

    torch.manual_seed(0)
    x = torch.ones(400_000, requires_grad=True)
    y = dropout(x, 0.05, training=True)
    dropped = (y == 0).double().mean()
    assert abs(float(dropped) - 0.05) < 5 * math.sqrt(0.05 * 0.95 / 400_000)
    kept = y[y != 0]
    assert torch.allclose(kept, torch.full_like(kept, 65536 / (65536 - 3277)))
    y.sum().backward()
    torch.testing.assert_close(x.grad, y.detach())  # d(x·m)/dx = m
    layer = Dropout(0.5).eval()
    z = torch.randn(10)
    assert layer(z) is z


def test_eval_model_exports_to_onnx_and_matches_onnxruntime():
    """No random op and no numpy in the eval graph: the traced export runs in onnxruntime."""
    import io
    import warnings

    import onnxruntime as ort  # the test extra installs it (and onnx)

    class Wrapper(torch.nn.Module):
        def __init__(self, model):
            super().__init__()
            self.model = model

        def forward(self, x_enc, x_dec):
            out = self.model({"x_enc": x_enc, "x_dec": x_dec})
            return out["mu"], out["sigma"], out["nu"]

    cfg = InformerConfig(**TINY)
    torch.manual_seed(0)
    wrapper = Wrapper(Informer(cfg).eval()).eval()
    example = _batch(n=2, cfg=cfg)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            wrapper,
            (example["x_enc"], example["x_dec"]),
            buf,
            dynamo=False,
            input_names=["x_enc", "x_dec"],
            dynamic_axes={"x_enc": {0: "n"}, "x_dec": {0: "n"}},
        )
    session = ort.InferenceSession(buf.getvalue())
    other = _batch(n=3, cfg=cfg, seed=1)  # another batch size and input
    got = session.run(None, {"x_enc": other["x_enc"].numpy(), "x_dec": other["x_dec"].numpy()})
    with torch.no_grad():
        want = wrapper(other["x_enc"], other["x_dec"])
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w.numpy(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    ("kind", "l_q", "l_k"), [("prob", 100, 100), ("prob", 50, 50), ("full", 6, 50)]
)
def test_lazy_row_and_folded_kv_projections_equal_the_unfused_layer(kind, l_q, l_k):
    """Encoder ProbSparse (lazy rows projected once) and the decoder's cross-attention
    (K/V folded into 6 queries) give the unfused values and gradients, float64."""
    torch.manual_seed(0)
    layer = AttentionLayer(64, 8, kind=kind).double().eval()
    x_q = torch.randn(2, l_q, 64, dtype=torch.float64, requires_grad=True)
    x_kv = x_q if kind == "prob" else torch.randn(2, l_k, 64, dtype=torch.float64)
    if kind == "full":
        assert layer._folds(l_q, l_k, 64)
    else:
        assert not layer.inner.all_active(l_q)
    got = layer(x_q, x_kv)
    want = unfused_layer_forward(layer, x_q, x_kv)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    params = [x_q, *layer.parameters()]
    g_got = torch.autograd.grad(got.square().sum(), params)
    g_want = torch.autograd.grad(want.square().sum(), params)
    for a, b in zip(g_got, g_want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_paper_width_informer_equals_the_unfused_layers(monkeypatch):
    """The whole Informer* at the paper width (d=512, H=8, L=100): same weights, same μ, σ, ν
    to float32 tolerance before and after the FLOP cuts, in eval and in a training step."""
    torch.manual_seed(0)
    cfg = InformerConfig(dropout=0.0)
    model = Informer(cfg)
    batch = _batch(2, cfg)
    initial = {k: v.clone() for k, v in model.state_dict().items()}

    def run():
        model.load_state_dict(initial)  # the training pass moves the BatchNorm statistics
        with torch.no_grad():
            out = model.eval()(batch)
        model.train()  # random key sample from the global RNG, BatchNorm batch statistics
        torch.manual_seed(1)
        loss = model.loss(model(batch), batch["y"])
        return out, loss, torch.autograd.grad(loss, list(model.parameters()), allow_unused=True)

    got, loss_got, grads_got = run()
    monkeypatch.setattr(AttentionLayer, "forward", unfused_layer_forward)
    want, loss_want, grads_want = run()
    for key in ("mu", "sigma", "nu"):
        torch.testing.assert_close(got[key], want[key], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(loss_got, loss_want, rtol=1e-4, atol=1e-5)
    for a, b in zip(grads_got, grads_want, strict=True):
        if a is not None:
            torch.testing.assert_close(a, b, rtol=2e-3, atol=1e-5)
