"""Gaussian-mixture fusion: conditioning against gmr, the MAP against a grid, selection."""

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import norm
from sklearn.mixture import GaussianMixture

from uahl.fusion import GaussianMixtureFusion, mixture_mode, select_components
from uahl.fusion.synthetic import synthetic_fusion_data
from uahl.metrics import gaussian_interval, gaussian_nll, interval_coverage, point_metrics


@pytest.fixture(scope="module")
def data():
    fit, check, test = (
        synthetic_fusion_data(n, seed=s) for n, s in ((8000, 0), (4000, 1), (10000, 2))
    )
    return fit[0][:, :6], fit[1], check[0][:, :6], check[1], test[0][:, :6], test[1]


@pytest.fixture(scope="module")
def gf(data):
    H, y, Hc, yc, *_ = data
    return GaussianMixtureFusion(candidates=(1, 3, 6)).fit(H, y, X_check=Hc, y_check=yc)


def _gmm(gf, standardised: bool):
    """gmr's GMM of GF's joint mixture, in GF's standardised units or in raw units."""
    import gmr  # the test extra installs it; only the two tests against gmr need it
    s = np.append(gf.x_scale_, gf.y_scale_) if not standardised else np.ones(gf.means_.shape[1])
    m = np.append(gf.x_mean_, gf.y_mean_) if not standardised else np.zeros(gf.means_.shape[1])
    return gmr.GMM(
        n_components=gf.n_components_,
        priors=gf.weights_,
        means=gf.means_ * s + m,
        covariances=gf.covariances_ * s[:, None] * s[None, :],
    )


def _check_against_gmr(gf, Hs, standardised):
    Hs = np.clip(Hs, gf.x_min_, gf.x_max_)  # GF clips to the fit range (clip_inputs)
    ours = gf.conditional(Hs)
    ref = _gmm(gf, standardised)
    if standardised:  # gmr gets standardised h; its y comes back in standardised units
        Hs = (Hs - gf.x_mean_) / gf.x_scale_
        for k in ("mean", "means", "map"):
            ours[k] = (ours[k] - gf.y_mean_) / gf.y_scale_
        for k in ("variance", "variances"):
            ours[k] = ours[k] / gf.y_scale_**2
    d = Hs.shape[1]
    for i, h in enumerate(Hs):
        cond = ref.condition(np.arange(d), h)
        np.testing.assert_allclose(ours["weights"][i], cond.priors, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(ours["means"][i], cond.means[:, 0], rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(ours["variances"], cond.covariances[:, 0, 0], rtol=1e-8)
        mean = np.sum(cond.priors * cond.means[:, 0])
        var = np.sum(cond.priors * (cond.covariances[:, 0, 0] + cond.means[:, 0] ** 2)) - mean**2
        assert ours["mean"][i] == pytest.approx(mean, rel=1e-8, abs=1e-12)
        assert ours["variance"][i] == pytest.approx(var, rel=1e-8)
    np.testing.assert_allclose(
        ours["mean"], ref.predict(np.arange(d), Hs)[:, 0], rtol=1e-8, atol=1e-12
    )


def test_conditioning_equals_gmr(data, gf):
    *_, Ht, _ = data
    _check_against_gmr(gf, Ht[:40], standardised=True)


def test_raw_unit_conditioning_equals_gmr(data):
    """Back in raw units too, with the δ columns in units where gmr's unscaled linear
    algebra is well conditioned (in rad² the covariance spans 10 decades)."""
    H, y, *_, Ht, _ = data
    unit = np.array([1.0, 1e5, 1.0, 1e2, 1.0, 1e5])
    gf = GaussianMixtureFusion(n_components=3).fit(H * unit, y)
    _check_against_gmr(gf, Ht[:40] * unit, standardised=False)


@pytest.mark.parametrize("alpha", [1.0, 0.01])  # 0.01: many negligible weights, pruned
def test_map_is_the_global_mode(alpha):
    rng = np.random.default_rng(3)
    n, k = 300, 5
    log_w = np.log(np.maximum(rng.dirichlet(np.full(k, alpha), n), 1e-300))
    means = rng.normal(0, 2, (n, k))
    var = rng.uniform(0.05, 1.5, k)
    mode = mixture_mode(log_w, means, var)
    grid = np.linspace(-9, 9, 4001)

    def logpdf(y):  # (n, G)
        return logsumexp(
            log_w[:, None, :] + norm.logpdf(y[..., None], means[:, None, :], np.sqrt(var)), axis=2
        )

    best = grid[np.argmax(logpdf(grid[None, :].repeat(n, 0)), axis=1)]
    # refine the grid's best point to the local optimum, then compare with the MAP
    step = grid[1] - grid[0]
    fine = best[:, None] + np.linspace(-step, step, 201)[None, :]
    best = fine[np.arange(n), np.argmax(logpdf(fine), axis=1)]
    np.testing.assert_allclose(mode, best, atol=2 * step / 200)
    assert np.all(logpdf(mode[:, None])[:, 0] >= logpdf(best[:, None])[:, 0] - 1e-12)


def test_map_mean_and_variance(data, gf):
    *_, Ht, yt = data
    c = gf.conditional(Ht)
    beta, var = gf.predict(Ht, return_var=True)
    np.testing.assert_array_equal(beta, c["map"])
    np.testing.assert_allclose(var, c["variance"] + (c["mean"] - c["map"]) ** 2)
    mae = point_metrics(beta, yt).mae_deg
    for j in (0, 2, 4):
        assert mae < 0.8 * point_metrics(Ht[:, j], yt).mae_deg


def test_components_chosen_on_check_data(data, gf):
    H, y, Hc, yc, *_ = data
    scores = gf.selection_scores_
    assert set(scores) == {1, 3, 6} and gf.n_components_ == max(scores, key=scores.get)
    one = GaussianMixtureFusion(n_components=1).fit(H, y)
    assert scores[1] == pytest.approx(np.mean(one.conditional_log_likelihood(Hc, yc)))
    k, s = select_components(H, y, Hc, yc, candidates=(1, 3, 6))
    assert k == gf.n_components_ and s == scores


def test_components_recovered_from_a_known_mixture():
    rng = np.random.default_rng(4)

    def draw(n):  # three linear regimes of y on h, well separated in h
        c = rng.integers(0, 3, n)
        h = rng.normal(np.array([-6.0, 0.0, 6.0])[c], 1.0)
        y = np.array([1.0, -2.0, 0.5])[c] * h + rng.normal(0, 0.1, n)
        return h[:, None], y

    (h, y), (hc, yc) = draw(3000), draw(2000)
    k, _ = select_components(h, y, hc, yc, candidates=(1, 2, 3))
    assert k == 3


def test_recalibrated_coverage(data, gf):
    *_, Hc, yc, Ht, yt = data
    gf.recalibrate(Hc, yc)
    beta, var = gf.predict(Ht, return_var=True)
    assert 0.88 <= interval_coverage(*gaussian_interval(beta, var), yt) <= 0.92
    # below even the ML column's oracle variance (its δ is the synthetic truth's variance)
    assert gaussian_nll(beta, var, yt) < gaussian_nll(Ht[:, 0], Ht[:, 1], yt)
    gf.variance_map_ = None


def test_auto_without_check_data_uses_bic(data):
    """Without check data each size scores −BIC of the joint (scikit-learn's BIC of the
    same EM fit on the standardised [h, y]), and the lowest BIC wins."""
    H, y, *_ = data
    H, y = H[:2000], y[:2000]
    est = GaussianMixtureFusion(candidates=(1, 2, 3)).fit(H, y)
    Z = np.column_stack([(H - est.x_mean_) / est.x_scale_, (y - est.y_mean_) / est.y_scale_])
    bic = {
        k: GaussianMixture(k, covariance_type="full", reg_covar=1e-6, max_iter=200, tol=1e-4,
                           random_state=0).fit(Z).bic(Z)
        for k in (1, 2, 3)
    }  # fmt: skip
    assert est.selection_scores_ == pytest.approx({k: -b for k, b in bic.items()}, rel=1e-9)
    assert est.n_components_ == min(bic, key=bic.get)


def test_bic_picks_the_size_of_a_known_mixture():
    """Three well separated linear regimes, no check data: BIC finds three components."""
    rng = np.random.default_rng(4)
    c = rng.integers(0, 3, 3000)
    h = rng.normal(np.array([-6.0, 0.0, 6.0])[c], 1.0)
    y = np.array([1.0, -2.0, 0.5])[c] * h + rng.normal(0, 0.1, c.size)
    est = GaussianMixtureFusion(candidates=(1, 2, 3, 4, 6)).fit(h[:, None], y)
    assert est.n_components_ == 3


@pytest.mark.parametrize(
    "params, field",
    [({"n_components": 0}, "n_components"), ({"n_components": "two"}, "n_components"),
     ({"candidates": ()}, "candidates"), ({"reg_covar": -1.0}, "reg_covar"),
     ({"max_iter": 0}, "max_iter"), ({"clip_inputs": 1}, "clip_inputs")],
)  # fmt: skip
def test_declared_constraints_name_the_parameter(data, params, field):
    from uahl.errors import ConfigError

    H, y, *_ = data
    with pytest.raises(ConfigError, match=rf"GaussianMixtureFusion\.{field} must be"):
        GaussianMixtureFusion(**params).fit(H[:50], y[:50])
