"""Mirror symmetry, the epistemic novelty term in δ_ml and the training strategies."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from helpers.ml_data import tiny_windows
from uahl.data.windows import Normalizer
from uahl.errors import ConfigError
from uahl.ml import checkpoint as ckpt
from uahl.ml import novelty
from uahl.ml.registry import build_model, make_config
from uahl.ml.symmetry import MirrorSymmetric, mirror_physical
from uahl.ml.train_loop import epoch_order, full_window_pool, regime_weights, scheduled_lr
from uahl.ml.trainer import STUDENT_T_RECIPE, TrainConfig, train
from uahl.signals import (
    I_BRAKE,
    I_LAT_ACC,
    I_SPEEDOMETER,
    I_STEERING,
    I_WHEEL_FL,
    I_WHEEL_FR,
    I_WHEEL_RL,
    I_WHEEL_RR,
    I_YAW_RATE,
    N_INPUTS,
)

WINDOW = {"encoder_length": 20, "context_length": 5}
TINY = {"d_model": 16, "n_heads": 2, "d_ff": 32, "dropout": 0.0, **WINDOW}

pytestmark = pytest.mark.usefixtures("one_thread")



def _mirror_normalised_reference(z: torch.Tensor, norm: Normalizer) -> torch.Tensor:
    """S on physical values, written out channel by channel (independent of the module)."""
    mean = torch.as_tensor(norm.input_mean, dtype=torch.float32)
    std = torch.as_tensor(norm.input_std, dtype=torch.float32)
    x = z * std + mean
    m = x.clone()
    for k in (I_STEERING, I_YAW_RATE, I_LAT_ACC):
        m[..., k] = -x[..., k]
    m[..., I_WHEEL_FL], m[..., I_WHEEL_FR] = x[..., I_WHEEL_FR], x[..., I_WHEEL_FL]
    m[..., I_WHEEL_RL], m[..., I_WHEEL_RR] = x[..., I_WHEEL_RR], x[..., I_WHEEL_RL]
    return (m - mean) / std


def _symmetric_model(name: str, norm: Normalizer, **kw):
    torch.manual_seed(0)
    cfg = make_config(name, "compact", output="student_t", mirror=True, **{**WINDOW, **kw})
    model = build_model(name, cfg)
    model.set_target_scaling(0.004, 0.02)  # a non-zero β mean must not break oddness
    model.set_input_scaling(norm.input_mean, norm.input_std)
    return model.eval()


def test_mirror_physical_negates_odd_signals_and_swaps_wheels():
    x = torch.arange(1.0, N_INPUTS + 1.0)
    m = mirror_physical(x)
    assert m[I_STEERING] == -x[I_STEERING] and m[I_YAW_RATE] == -x[I_YAW_RATE]
    assert m[I_LAT_ACC] == -x[I_LAT_ACC]
    assert m[I_WHEEL_FL] == x[I_WHEEL_FR] and m[I_WHEEL_RR] == x[I_WHEEL_RL]
    assert m[I_SPEEDOMETER] == x[I_SPEEDOMETER] and m[I_BRAKE] == x[I_BRAKE]
    assert torch.equal(mirror_physical(m), x)


@pytest.mark.parametrize(
    ("name", "kw"),
    [("informer_star", {"d_model": 16, "n_heads": 2, "d_ff": 32, "dropout": 0.0}),
     ("ann_sse", {})],
)  # fmt: skip
def test_mirror_wrapper_is_odd_in_beta_and_even_in_delta(name, kw):
    train_ds, _, norm = tiny_windows()
    model = _symmetric_model(name, norm, **kw)
    batch = train_ds.get_batch(np.arange(0, 40, 3))
    mirrored = model.mirror_batch(batch)
    known = WINDOW["context_length"] + 1
    ref_enc = _mirror_normalised_reference(batch["x_enc"], norm)
    torch.testing.assert_close(mirrored["x_enc"], ref_enc, rtol=0, atol=1e-5)
    torch.testing.assert_close(
        mirrored["x_dec"][:, :known], _mirror_normalised_reference(batch["x_dec"][:, :known], norm),
        rtol=0, atol=1e-5,
    )  # fmt: skip
    assert torch.all(mirrored["x_dec"][:, known:] == 0)  # placeholders stay the mean
    p = model.predict(batch)
    q = model.predict(mirrored)
    assert p.beta.abs().max() > 1e-4  # not trivially zero
    torch.testing.assert_close(q.beta, -p.beta, rtol=0, atol=1e-6)
    torch.testing.assert_close(q.delta, p.delta, rtol=1e-5, atol=1e-12)
    torch.testing.assert_close(q.sigma, p.sigma, rtol=1e-5, atol=1e-9)


def test_mirror_model_round_trips_through_a_checkpoint(tmp_path):
    train_ds, _, norm = tiny_windows()
    model = _symmetric_model("informer_star", norm, d_model=16, n_heads=2, d_ff=32)
    ckpt.save_model(tmp_path, model, name="informer_star", normalizer=norm)
    loaded, _, _ = ckpt.load_model(tmp_path)
    assert isinstance(loaded, MirrorSymmetric)
    batch = train_ds.get_batch(np.arange(8))
    torch.testing.assert_close(loaded.predict(batch).beta, model.predict(batch).beta)


def test_novelty_is_zero_at_the_mean_and_grows_with_the_distance():
    nov = novelty.Novelty(3)
    nov.whitening.copy_(torch.diag(torch.tensor([1.0, 2.0, 0.5])))  # Σ⁻¹ = diag(1, 4, 1/4)
    nov.threshold.fill_(2.0)
    nov.gain.fill_(0.5)
    h = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 6.0]])
    # d² = 0, 1, 4, 9 → excess max(d²/2 − 1, 0) = 0, 0, 1, 3.5 → ·0.5
    torch.testing.assert_close(nov(h), torch.tensor([0.0, 0.0, 0.5, 1.75]))


def test_choose_gain_widens_where_errors_exceed_the_head_spread():
    g = torch.Generator().manual_seed(0)
    n = 4000
    v1 = torch.rand(n, generator=g, dtype=torch.float64) * 4  # novelty excess per window
    true_var = 0.01 + 0.3 * v1  # the errors grow with the novelty
    y = torch.randn(n, generator=g, dtype=torch.float64) * true_var.sqrt()
    nu = torch.full((n,), 30.0, dtype=torch.float64)
    sigma = torch.full((n,), 0.1, dtype=torch.float64) * ((nu - 2) / nu).sqrt()
    outputs = {"mu": torch.zeros(n, dtype=torch.float64), "sigma": sigma, "nu": nu,
               "epistemic": v1, "y": y}  # fmt: skip
    gain, scores = novelty.choose_gain(outputs)
    assert 0.15 < gain < 0.6
    assert scores["nll_chosen"] < scores["nll_gain0"] - 0.1
    outputs["y"] = torch.randn(n, generator=g, dtype=torch.float64) * 0.1  # no excess error
    gain0, _ = novelty.choose_gain(outputs)
    assert gain0 <= 1e-3


def test_training_calibrates_the_novelty_and_delta_includes_it(tmp_path):
    train_ds, val_ds, norm = tiny_windows()
    cfg = make_config("informer_star", "compact", epistemic="mahalanobis", **TINY)
    tc = TrainConfig(epochs=1, batch_size=32, learning_rate=1e-3, progress=False)
    train("informer_star", cfg, train_ds, val_ds, normalizer=norm, out_dir=tmp_path, config=tc)
    meta = json.loads((tmp_path / ckpt.CONFIG_FILE).read_text())["metadata"]["epistemic"]
    model, _, _ = ckpt.load_model(tmp_path)
    assert float(model.novelty.threshold) == pytest.approx(meta["threshold_d2"])
    assert float(model.novelty.gain) == meta["gain"]
    assert meta["nll_chosen"] <= meta["nll_gain0"]
    batch = val_ds.get_batch(np.arange(len(val_ds)))
    out = model(batch)
    pred = model.to_si(out)
    aleatoric = out["nu"] / (out["nu"] - 2) * (out["sigma"] * model.target_scale) ** 2
    torch.testing.assert_close(
        pred.variance, aleatoric + out["epistemic"] * model.target_scale**2
    )
    # A window far from the training features: the novelty term dominates.
    far = {k: v * 8.0 for k, v in batch.items() if k != "y"}
    model.novelty.gain.fill_(max(meta["gain"], 1e-2))
    assert model(far)["epistemic"][:, 0].mean() > 3 * model(batch)["epistemic"][:, 0].mean()
    # One novelty per window, for all its steps.
    torch.testing.assert_close(out["epistemic"], out["epistemic"][:, :1].expand(-1, 6))


def test_fresh_sampling_draws_new_windows_each_epoch_and_weights_rare_bins():
    train_ds, _, _ = tiny_windows()
    pool = full_window_pool(train_ds)
    assert len(pool) > 3 * len(train_ds)
    # The pool holds the strided windows too (stride 4 keeps every 4th start).
    np.testing.assert_array_equal(pool.starts[::4][: len(train_ds)], train_ds.starts)
    w = regime_weights(pool, 0.5)
    assert w.mean().item() == pytest.approx(1.0)
    torch.testing.assert_close(regime_weights(pool, 0.0), torch.ones(len(pool), dtype=w.dtype))
    n = len(train_ds)
    epochs = [epoch_order(n, 0, e, w) for e in range(2)]
    for order in epochs:
        assert len(order) == n and len(set(order.tolist())) == n  # no repeats within one
        assert int(order.max()) < len(pool)
    overlap = len(set(epochs[0].tolist()) & set(epochs[1].tolist()))
    assert overlap < 0.6 * n  # mostly new windows
    torch.testing.assert_close(epoch_order(n, 0, 1, w), epochs[1])  # seeded
    fixed = epoch_order(n, 0, 0)
    assert sorted(fixed.tolist()) == list(range(n))


def test_rare_regime_weights_follow_the_bin_counts():
    # 900 windows at 25 m/s and |β| 0.5°, 100 at 3 m/s and 5°: w ∝ n_bin^-0.5, mean 1,
    # i.e. 25/30 and 25/10 (the rare bin three times as likely per window).
    n, length = 1000, 4
    inputs = np.zeros((n, N_INPUTS), dtype=np.float32)
    target = np.zeros(n, dtype=np.float32)
    inputs[:900, I_SPEEDOMETER], target[:900] = 25.0, np.radians(0.5)
    inputs[900:, I_SPEEDOMETER], target[900:] = 3.0, -np.radians(5.0)
    norm = Normalizer(np.zeros(N_INPUTS), np.ones(N_INPUTS), 0.0, 1.0)
    pool = SimpleNamespace(inputs=inputs, target=target, normalizer=norm,
                           encoder_length=length, starts=np.arange(n) - (length - 1))  # fmt: skip
    w = regime_weights(pool, 0.5).numpy()
    np.testing.assert_allclose(w[:900], 25 / 30)
    np.testing.assert_allclose(w[900:], 25 / 10)
    draws = torch.cat([epoch_order(200, 0, e, torch.from_numpy(w)) for e in range(10)])
    assert (draws >= 900).double().mean() > 0.2  # uniform draws would give 0.1


def test_fresh_sampling_and_warm_start_train_and_resume_exactly(tmp_path):
    train_ds, val_ds, norm = tiny_windows()
    cfg = make_config("informer_star", "compact", **TINY)
    kw = {"batch_size": 32, "progress": False, "window_sampling": "fresh",
          "rare_weight": 0.5, "point_warmup_epochs": 1}  # fmt: skip
    straight = train("informer_star", cfg, train_ds, val_ds, normalizer=norm,
                     out_dir=tmp_path / "a", config=TrainConfig(epochs=2, **kw))  # fmt: skip
    train("informer_star", cfg, train_ds, val_ds, normalizer=norm,
          out_dir=tmp_path / "b", config=TrainConfig(epochs=1, **kw))  # fmt: skip
    resumed = train("informer_star", cfg, train_ds, val_ds, normalizer=norm,
                    out_dir=tmp_path / "b", config=TrainConfig(epochs=2, **kw),
                    resume=True)  # fmt: skip
    assert straight.history[0]["steps"] == -(-len(train_ds) // 32)
    for key, value in straight.final_state.items():
        torch.testing.assert_close(resumed.final_state[key], value, rtol=0, atol=0)


def test_cosine_schedule_values_and_constant_default():
    cos = TrainConfig(learning_rate=1e-3, lr_schedule="cosine")
    assert scheduled_lr(cos, 0, 100) == pytest.approx(1e-3)
    assert scheduled_lr(cos, 50, 100) == pytest.approx(5e-4)  # half-way: half the rate
    assert scheduled_lr(cos, 25, 100) == pytest.approx(1e-3 * (1 + np.sqrt(0.5)) / 2)
    assert 0.0 < scheduled_lr(cos, 99, 100) < 1e-3 * 3e-4  # the last step is tiny
    assert scheduled_lr(cos, 100, 100) == 0.0  # never negative past the plan
    rates = [scheduled_lr(cos, g, 40) for g in range(40)]
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False))  # strictly falling
    constant = TrainConfig(learning_rate=1e-3)
    assert constant.lr_schedule == "constant"
    assert {scheduled_lr(constant, g, 40) for g in range(45)} == {1e-3}
    with pytest.raises(ConfigError, match="lr_schedule"):
        TrainConfig(lr_schedule="linear")


def test_compact_preset_keeps_fixed_windows_and_the_recipe_is_opt_in():
    cfg = make_config("informer_star", "compact", **TINY)
    compact = TrainConfig.preset("compact", cfg, epochs=3)
    assert (compact.window_sampling, compact.rare_weight, compact.lr_schedule,
            compact.point_warmup_epochs) == ("fixed", 0.0, "constant", 0)  # fmt: skip
    recipe = TrainConfig.preset("compact", cfg, epochs=3, **STUDENT_T_RECIPE)
    assert (recipe.window_sampling, recipe.rare_weight, recipe.lr_schedule,
            recipe.point_warmup_epochs) == ("fresh", 1.0, "cosine", 1)  # fmt: skip
    assert recipe.learning_rate == compact.learning_rate and recipe.epochs == 3
    paper = TrainConfig.preset("paper", make_config("informer_star", "paper"))
    assert (paper.lr_schedule, paper.window_sampling, paper.learning_rate) == (
        "constant", "fixed", 1e-4)  # fmt: skip


def test_the_fit_gives_the_ml_train_overrides_to_the_ml_model_alone(tmp_path):
    from helpers.sensor import TINY_INFORMER, tiny_data
    from uahl.data.splits import split_scenarios
    from uahl.sensor.fit import FitConfig
    from uahl.sensor.training import train_model

    recordings = tiny_data(tmp_path / "data", seed=0)
    split = split_scenarios(recordings, fractions=(0.5, 0.3, 0.2), seed=0)
    config = FitConfig(preset="compact", epochs=2, train_stride=10, progress=False,
                       model_overrides=dict(TINY_INFORMER),
                       ml_train_overrides=STUDENT_T_RECIPE)  # fmt: skip
    _, _, ml = train_model("informer_star", recordings, split, tmp_path / "w", config)
    _, _, dnn = train_model("dnn", recordings, split, tmp_path / "w", config)
    recipe = ("fresh", 1.0, "cosine", 1)
    keys = ("window_sampling", "rare_weight", "lr_schedule", "point_warmup_epochs")
    assert tuple(ml[k] for k in keys) == recipe
    assert tuple(dnn[k] for k in keys) == ("fixed", 0.0, "constant", 0)
    assert ml["epochs_run"] == dnn["epochs_run"] == 2
    with pytest.raises(ConfigError, match="ml_train_overrides.*lr_schedule"):
        FitConfig(ml_train_overrides={"lr_schedule": "linear"})
    with pytest.raises(ConfigError, match="ml_train_overrides"):
        FitConfig(ml_train_overrides={"no_such_setting": 1})


def test_cosine_schedule_reaches_the_optimiser_and_resumes_exactly(tmp_path):
    train_ds, val_ds, norm = tiny_windows()
    cfg = make_config("informer_star", "compact", **TINY)
    kw = {"batch_size": 32, "progress": False, "lr_schedule": "cosine", "learning_rate": 1e-3,
          "epochs": 2}  # fmt: skip

    def run(out, on_step=None, resume=False, **over):
        return train("informer_star", cfg, train_ds, val_ds, normalizer=norm, out_dir=out,
                     config=TrainConfig(**{**kw, **over}), on_step=on_step,
                     resume=resume)  # fmt: skip

    def interrupt(step):
        if step == 12:  # inside the second epoch: the rate is mid-decay
            raise KeyboardInterrupt

    straight = run(tmp_path / "a")
    steps = straight.history[0]["steps"]
    assert steps < 12 < 2 * steps
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "b", on_step=interrupt)
    resumed = run(tmp_path / "b", resume=True)
    for key, value in straight.final_state.items():
        torch.testing.assert_close(resumed.final_state[key], value, rtol=0, atol=0)
    # The optimiser's last rate is the schedule's last step (2 epochs of n steps each).
    saved = json.loads((tmp_path / "a" / "last" / "state.json").read_text())
    last = scheduled_lr(TrainConfig(**kw), 2 * steps - 1, 2 * steps)
    assert [g["lr"] for g in saved["optimizer"]["param_groups"]] == [pytest.approx(last)]
    # The weights differ from a constant-rate run: the schedule is applied, not ignored.
    constant = run(tmp_path / "c", lr_schedule="constant")
    assert any(not torch.equal(constant.final_state[k], v) for k, v in straight.final_state.items())
    # Resuming a cosine run with another budget would restart its decay: refused.
    with pytest.raises(ConfigError, match="learning-rate schedule"):
        run(tmp_path / "a", resume=True, epochs=3)


def _student_t_outputs(*, seed: int, n: int, nu_grad: bool):
    """A tiny Informer*, targets y (n, F+1) and float64 head outputs μ, σ (and ν: fixed at 5,
    or random in [4, 5) with a gradient) that autograd can differentiate."""
    cfg = make_config("informer_star", "compact", **TINY)
    model = build_model("informer_star", cfg)
    torch.manual_seed(seed)
    k = cfg.forecast_length + 1
    y = torch.randn(n, k, dtype=torch.float64) * 0.02
    mu = torch.randn(n, k, dtype=torch.float64, requires_grad=True)
    sigma = (torch.rand(n, k, dtype=torch.float64) + 0.1).requires_grad_()
    nu = ((torch.rand(n, k, dtype=torch.float64) + 4.0).requires_grad_() if nu_grad
          else torch.full((n, k), 5.0, dtype=torch.float64))
    return model, y, {"mu": mu, "sigma": sigma, "nu": nu}


def test_beta_nll_scales_each_steps_mu_gradient_by_its_variance_held_constant():
    """β-NLL: the loss of each step is the NLL × Var^β with Var not differentiated, so
    ∂loss/∂μ is the NLL's ∂/∂μ times Var^β (checked by autograd against that product),
    and β = 0 is the plain NLL."""
    from uahl.ml.student_t import predictive_variance, student_t_nll

    model, y, out = _student_t_outputs(seed=0, n=6, nu_grad=False)
    mu, sigma, nu = out["mu"], out["sigma"], out["nu"]
    plain = model.sample_losses(out, y)
    torch.testing.assert_close(model.sample_losses(out, y, nll_beta=0.0), plain)
    weighted = model.sample_losses(out, y, nll_beta=0.5)
    (g_w,) = torch.autograd.grad(weighted.sum(), mu)
    y_norm = model.normalise_target(y)
    nll = student_t_nll(y_norm, mu, sigma, nu)
    (g_p,) = torch.autograd.grad(nll.sum(), mu)
    var = predictive_variance(sigma, nu).detach()
    torch.testing.assert_close(g_w, g_p * var**0.5)
    torch.testing.assert_close(weighted, (nll * var**0.5).sum(dim=-1))
    # σ's gradient carries the weight too, but none flows through the weight itself.
    (g_s,) = torch.autograd.grad(model.sample_losses(out, y, nll_beta=0.5).sum(), sigma)
    (g_sp,) = torch.autograd.grad(student_t_nll(y_norm, mu, sigma, nu).sum(), sigma)
    torch.testing.assert_close(g_s, g_sp * var**0.5)
    with pytest.raises(ConfigError, match="nll_beta"):
        TrainConfig(nll_beta=1.5)


def test_faithful_loss_trains_mu_by_the_squared_error_and_sigma_by_the_nll():
    """Faithful (Stirn et al. 2023): ∂loss/∂μ is the squared error's alone (the NLL's μ
    gradient stopped), ∂loss/∂σ and ∂loss/∂ν the NLL's; the value is MSE + NLL."""
    from uahl.ml.student_t import student_t_nll

    model, y, out = _student_t_outputs(seed=3, n=5, nu_grad=True)
    mu, sigma, nu = out["mu"], out["sigma"], out["nu"]
    loss = model.sample_losses(out, y, faithful=True)
    y_norm = model.normalise_target(y)
    nll = student_t_nll(y_norm, mu, sigma, nu)
    torch.testing.assert_close(loss, ((mu - y_norm) ** 2 + nll).sum(dim=-1))
    g_mu, g_sigma, g_nu = torch.autograd.grad(loss.sum(), (mu, sigma, nu))
    torch.testing.assert_close(g_mu, 2 * (mu - y_norm).detach())
    g_sigma_nll, g_nu_nll = torch.autograd.grad(nll.sum(), (sigma, nu))
    torch.testing.assert_close(g_sigma, g_sigma_nll)
    torch.testing.assert_close(g_nu, g_nu_nll)
    # A point model ignores it: its loss is the squared error either way.
    point = build_model("ann_sse", make_config("ann_sse", "compact"))
    out_p = {"mu": mu}
    torch.testing.assert_close(point.sample_losses(out_p, y, faithful=True),
                               point.sample_losses(out_p, y))
    with pytest.raises(ConfigError, match="faithful"):
        TrainConfig(student_t_loss="faithful", nll_beta=0.5)
    with pytest.raises(ConfigError, match="student_t_loss"):
        TrainConfig(student_t_loss="mse")


#: Each Student-t model's last layer (the only parameters the faithful NLL reaches).
LAST_LAYER = {"informer_star": "head.projection.", "ann_sse": "head.", "rann": "head.2.",
              "dnn": "net.5."}


@pytest.mark.parametrize("name", sorted(LAST_LAYER))
def test_faithful_loss_keeps_the_nll_out_of_the_trunk(name):
    """With the faithful loss every parameter outside the last layer gets exactly the
    squared error's gradient: the trunk learns for μ alone; the last layer's σ, ν outputs
    get the NLL's. In eval mode the model gives the usual outputs only."""
    train_ds, _, norm = tiny_windows()
    window = {"encoder_length": 20, "context_length": 5, "forecast_length": 5}
    kw = TINY if name == "informer_star" else window
    cfg = make_config(name, "compact", output="student_t", **kw)
    torch.manual_seed(0)
    model = build_model(name, cfg)
    model.train()
    batch = train_ds.get_batch(torch.arange(16))

    def grads(loss_of):
        model.zero_grad(set_to_none=True)
        torch.manual_seed(1)  # the same dropout masks in both passes
        loss_of(model(batch)).sum().backward()
        return {n: (p.grad.clone() if p.grad is not None else torch.zeros_like(p))
                for n, p in model.named_parameters()}

    faithful = grads(lambda out: model.sample_losses(out, batch["y"], faithful=True))
    mse = grads(lambda out: ((out["mu"] - model.normalise_target(batch["y"])) ** 2).sum(-1))
    last = [n for n in faithful if n.startswith(LAST_LAYER[name])]
    assert last
    for n, g in faithful.items():
        if n not in last:
            torch.testing.assert_close(g, mse[n], msg=n)
    assert any(not torch.equal(faithful[n], mse[n]) for n in last)  # σ, ν learn there
    model.eval()
    with torch.no_grad():
        assert set(model(batch)) == {"mu", "sigma", "nu"}


def test_faithful_loss_reaches_training_and_keeps_the_epoch_of_the_best_mae(tmp_path):
    train_ds, val_ds, norm = tiny_windows()
    cfg = make_config("informer_star", "compact", **TINY)
    kw = {"batch_size": 32, "progress": False, "epochs": 3, "patience": 3}
    runs = [train("informer_star", cfg, train_ds, val_ds, normalizer=norm, out_dir=tmp_path / t,
                  config=TrainConfig(**kw, student_t_loss=t)) for t in ("nll", "faithful")]
    assert any(not torch.equal(runs[0].final_state[k], v)
               for k, v in runs[1].final_state.items())
    nll, faithful = runs
    best = min(faithful.history, key=lambda h: h["val_mae_deg"])
    assert faithful.best_epoch == best["epoch"]
    assert faithful.best_val_loss == pytest.approx(best["val_mae_deg"])
    assert nll.best_val_loss == pytest.approx(min(h["val_loss"] for h in nll.history))
    # The compact preset trains a Student-t head faithfully; the paper's keeps the NLL.
    assert TrainConfig.preset("compact", cfg).student_t_loss == "faithful"
    assert TrainConfig.preset("paper", cfg).student_t_loss == "nll"


def test_beta_nll_reaches_training_and_the_validation_loss_stays_the_nll(tmp_path):
    train_ds, val_ds, norm = tiny_windows()
    cfg = make_config("informer_star", "compact", **TINY)
    kw = {"batch_size": 32, "progress": False, "epochs": 1}

    def run(out, **over):
        return train("informer_star", cfg, train_ds, val_ds, normalizer=norm, out_dir=out,
                     config=TrainConfig(**{**kw, **over}))  # fmt: skip

    plain, beta = run(tmp_path / "a"), run(tmp_path / "b", nll_beta=0.5)
    assert any(not torch.equal(plain.final_state[k], v) for k, v in beta.final_state.items())
    # Validation is scored by the plain NLL of the saved model, whatever the training loss.
    from uahl.ml.checkpoint import load_model
    from uahl.ml.distributed import DistInfo
    from uahl.ml.train_loop import evaluate_loss

    model, _, _ = load_model(tmp_path / "b")
    val_loss, _ = evaluate_loss(model, val_ds, batch_size=256, info=DistInfo())
    assert beta.history[-1]["val_loss"] == pytest.approx(val_loss, rel=1e-5)


@pytest.mark.parametrize("mirror", [False, True])
def test_onnx_and_trace_give_the_same_delta_with_novelty_and_mirror(mirror):
    ort = pytest.importorskip("onnxruntime")
    from uahl.sensor.backends import TorchBackend, example_window, si_module
    from uahl.sensor.onnx_export import _export

    train_ds, _, norm = tiny_windows()
    torch.manual_seed(1)
    cfg = make_config("informer_star", "compact", mirror=mirror, epistemic="mahalanobis", **TINY)
    model = build_model("informer_star", cfg)
    model.set_target_scaling(0.003, 0.02)
    if mirror:
        model.set_input_scaling(norm.input_mean, norm.input_std)
    novelty.calibrate(model, train_ds, train_ds)
    core = model.inner if mirror else model
    core.novelty.gain.fill_(0.5)  # an active term whatever the calibration chose
    model.eval()
    batch = train_ds.get_batch(np.arange(0, 60, 7))
    want = model.predict(batch)
    assert (want.variance > want.sigma**2 * 1.0001).all()  # the epistemic part is there
    data = _export(si_module(model), example_window(model.window), ("x_enc", "x_dec"),
                   ("beta", "variance"))  # fmt: skip
    session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    traced = TorchBackend(model)
    for i in range(len(batch["x_enc"])):
        x_enc, x_dec = batch["x_enc"][i].numpy(), batch["x_dec"][i].numpy()
        beta, var = session.run(None, {"x_enc": x_enc[None], "x_dec": x_dec[None]})
        np.testing.assert_allclose(beta[0], want.beta[i].numpy(), rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(var[0], want.variance[i].numpy(), rtol=1e-4)
        t_beta, t_var = traced(x_enc, x_dec)
        np.testing.assert_allclose(t_var, want.variance[i].numpy(), rtol=1e-5)
        np.testing.assert_allclose(t_beta, want.beta[i].numpy(), rtol=1e-5, atol=1e-8)
