"""Deep fusion: beats each source, repeatable, standardised inputs, variances, coverage."""

import numpy as np
import pytest
import torch

from uahl.errors import ConfigError
from uahl.fusion import DeepFusion, VarianceMap, row_predictor
from uahl.fusion.deep import EPS, RowDeepFusion, head_outputs, numpy_softplus
from uahl.fusion.synthetic import synthetic_fusion_data
from uahl.metrics import gaussian_interval, gaussian_nll, interval_coverage, point_metrics


@pytest.fixture(scope="module")
def data():
    fit, check, test = (
        synthetic_fusion_data(n, seed=s) for n, s in ((8000, 0), (4000, 1), (20000, 2))
    )
    return fit[0][:, :6], fit[1], check[0][:, :6], check[1], test[0][:, :6], test[1]


@pytest.fixture(scope="module")
def df(data):
    H, y, *_ = data
    return DeepFusion().fit(H, y)


def test_paper_architecture(df):
    linears = [m for m in df.net_ if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(6, 20), (20, 10), (10, 1)]
    assert sum(isinstance(m, torch.nn.ReLU) for m in df.net_) == 2
    assert len(df.loss_curve_) == 100 and df.loss_curve_[-1] < df.loss_curve_[0]


def test_beats_every_source(data, df):
    *_, Ht, yt = data
    mae = point_metrics(df.predict(Ht), yt).mae_deg
    for j in (0, 2, 4):
        assert mae < 0.8 * point_metrics(Ht[:, j], yt).mae_deg


def test_repeatable_for_a_seed(data):
    """Same random_state: the same nets bit for bit, whatever the global torch RNG; another
    random_state, all else equal: other nets (point and variance head)."""
    H, y, *_, Ht, _ = data
    fits = []
    for random_state, global_seed in ((0, 1), (0, 123), (1, 1)):
        torch.manual_seed(global_seed)
        est = DeepFusion(epochs=3, random_state=random_state).fit(H, y)
        fits.append(est.predict(Ht, return_var=True))
    (beta0, var0), (beta0_again, var0_again), (beta1, var1) = fits
    np.testing.assert_array_equal(beta0_again, beta0)
    np.testing.assert_array_equal(var0_again, var0)
    assert np.max(np.abs(beta1 - beta0)) > 1e-3 * np.std(beta0)
    assert np.max(np.abs(var1 / var0 - 1)) > 1e-3


def test_inputs_standardised_on_fit_data(data, df):
    H, y, *_, Ht, _ = data
    np.testing.assert_allclose(df.x_mean_, H.mean(axis=0))
    scale = np.array([1.0, 1e4, 1.0, 1e-3, 1.0, 1e6])  # δ in other units: the same net
    rescaled = DeepFusion(epochs=3).fit(H * scale, y)
    plain = DeepFusion(epochs=3).fit(H, y)
    np.testing.assert_allclose(rescaled.predict(Ht * scale), plain.predict(Ht), atol=1e-12)


@pytest.mark.parametrize("loss", ["l2", "gaussian_nll", "student_t_nll"])
def test_variance_and_recalibrated_coverage(data, df, loss):
    H, y, Hc, yc, Ht, yt = data
    est = df if loss == "l2" else DeepFusion(loss=loss, epochs=40).fit(H, y)
    beta, var = est.predict(Ht, return_var=True)
    np.testing.assert_array_equal(beta, est.predict(Ht))
    assert np.all(var > 0)
    # The variance carries information: it ranks the errors.
    rho = np.corrcoef(np.argsort(np.argsort(var)), np.argsort(np.argsort(np.abs(beta - yt))))[0, 1]
    assert rho > 0.3
    est.recalibrate(Hc, yc)
    _, var_cal = est.predict(Ht, return_var=True)
    cov = interval_coverage(*gaussian_interval(beta, var_cal), yt)
    assert 0.88 <= cov <= 0.92
    # Better than VMM-2 with its δ mapped to a variance on the same check data. (The ML
    # column's δ is the synthetic truth's own variance, an oracle DF nearly reaches:
    # NLL −4.51 vs −4.53 at this fit size.)
    vmm2 = VarianceMap().fit(Hc[:, 5], yc - Hc[:, 4])
    assert gaussian_nll(beta, var_cal, yt) < gaussian_nll(Ht[:, 4], vmm2(Ht[:, 5]), yt) - 0.1
    est.variance_map_ = None  # leave the shared fixture as it was


def test_bad_loss_is_a_config_error(data):
    H, y, *_ = data
    with pytest.raises(ConfigError, match="loss"):
        DeepFusion(loss="huber").fit(H, y)
    with pytest.raises(ConfigError, match="epochs"):
        DeepFusion(epochs=0).fit(H, y)


@pytest.mark.parametrize("loss", ["l2", "gaussian_nll", "student_t_nll"])
@pytest.mark.parametrize("clip", [True, False])
def test_per_row_numpy_form_and_torch_module_equal_predict(data, loss, clip):
    """The streaming sensor's per-row DF (numpy) and the module the ONNX graph is traced
    from run the same heads as ``predict``: equal inside and outside the fit range."""
    H, y, Hc, yc, *_ = data
    est = DeepFusion(loss=loss, epochs=2, clip_inputs=clip).fit(H[:3000], y[:3000])
    est.recalibrate(Hc[:1000], yc[:1000])
    rng = np.random.default_rng(0)
    X = est.x_mean_ + est.x_scale_ * rng.normal(0.0, 3.0, size=(300, H.shape[1]))
    want_beta, want_var = est.predict(X, return_var=True)
    row = row_predictor(est)
    assert isinstance(row, RowDeepFusion)
    got = [row.predict(X[i : i + 1], return_var=True) for i in range(len(X))]
    np.testing.assert_allclose(np.concatenate([b for b, _ in got]), want_beta,
                               rtol=1e-9, atol=1e-15)  # fmt: skip
    np.testing.assert_allclose(np.concatenate([v for _, v in got]), want_var, rtol=1e-9)
    with torch.no_grad():
        beta, var = est.torch_module()(torch.from_numpy(X))
    raw_beta, raw_var = est._predict_mean_var(X)
    np.testing.assert_array_equal(beta.numpy(), raw_beta)
    np.testing.assert_array_equal(var.numpy(), raw_var)


def test_other_fusions_are_their_own_per_row_form(data):
    from uahl.fusion import GaussianMixtureFusion

    H, y, *_ = data
    gf = GaussianMixtureFusion(n_components=1).fit(H[:500], y[:500])
    assert row_predictor(gf) is gf


def test_student_t_head_is_the_ml_heads_formula(data):
    """DF's Student-t head: σ = softplus + ε, ν = 3 + softplus, variance ν/(ν−2)·σ²."""
    raw = torch.tensor([[0.1, -2.0, 0.5], [3.0, 25.0, -30.0]], dtype=torch.float64)
    out = head_outputs(raw, "student_t_nll")
    sigma = torch.log1p(torch.exp(raw[:, 1])) + EPS
    nu = 3.0 + torch.log1p(torch.exp(raw[:, 2]))
    torch.testing.assert_close(out["sigma"], sigma, rtol=1e-12, atol=0)
    torch.testing.assert_close(out["var"], nu / (nu - 2) * sigma**2, rtol=1e-10, atol=0)
    same = head_outputs(raw.numpy(), "student_t_nll", numpy_softplus)
    np.testing.assert_allclose(same["var"], out["var"].numpy(), rtol=1e-10)


@pytest.mark.parametrize(
    "params, field",
    [({"hidden": ()}, "hidden"), ({"hidden": (20, 0)}, "hidden"), ({"lr": 0.0}, "lr"),
     ({"batch_size": True}, "batch_size"), ({"weight_decay": -1.0}, "weight_decay"),
     ({"variance_epochs": 0}, "variance_epochs"), ({"random_state": -1}, "random_state")],
)  # fmt: skip
def test_declared_constraints_name_the_parameter(data, params, field):
    H, y, *_ = data
    with pytest.raises(ConfigError, match=rf"DeepFusion\.{field} must be"):
        DeepFusion(**params).fit(H[:50], y[:50])
