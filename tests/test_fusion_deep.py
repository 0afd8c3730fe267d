"""Deep fusion: beats each source, repeatable, standardised inputs, variances, coverage."""

import numpy as np
import pytest
import torch

from uahl.errors import ConfigError
from uahl.fusion import DeepFusion, VarianceMap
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
        DeepFusion(loss="l1").fit(H, y)
    with pytest.raises(ConfigError, match="epochs"):
        DeepFusion(epochs=0).fit(H, y)
