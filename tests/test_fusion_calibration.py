"""Variance maps and the recalibration: known answers on synthetic errors."""

import numpy as np
import pytest
from scipy import stats

from uahl.errors import DataError
from uahl.fusion import H_COLUMNS, Recalibration, VarianceMap, fusion_matrix
from uahl.fusion.calibration import conformal_quantile, fit_tail, min_units


def test_variance_map_recovers_a_known_map():
    rng = np.random.default_rng(0)
    u = rng.lognormal(0.0, 1.0, 40000) * 1e-3  # an uncertainty in rad/s, say
    true = 2e-8 + 3e-4 * (u / 1e-3) ** 1.5 * 1e-2
    e = rng.standard_normal(u.size) * np.sqrt(true)
    m = VarianceMap().fit(u, e)
    assert m.p == pytest.approx(1.5, abs=0.05)
    np.testing.assert_allclose(m(u), true, rtol=0.1)


def test_recalibration_hits_the_level_on_held_out_data():
    rng = np.random.default_rng(1)

    def draw(n):
        raw = rng.lognormal(0, 1, n)  # an over-confident, wrongly shaped variance
        e = rng.standard_t(5, n) * 0.3 * raw**0.7
        return raw, e

    raw_c, e_c = draw(5000)
    raw_t, e_t = draw(50000)
    z = stats.norm.ppf(0.95)
    before = np.mean(np.abs(e_t) <= z * np.sqrt(raw_t))
    rec = Recalibration().fit(raw_c, e_c)
    after = np.mean(np.abs(e_t) <= z * np.sqrt(rec(raw_t)))
    assert abs(before - 0.9) > 0.05
    assert 0.88 <= after <= 0.92
    assert rec.shape.p == pytest.approx(1.4, abs=0.15)  # variance ∝ raw^1.4
    assert Recalibration.from_dict(rec.to_dict()).to_dict() == rec.to_dict()


def test_conformal_quantile():
    s = np.arange(1.0, 20.0)  # n = 19: ⌈20·0.9⌉ = 18th smallest
    assert conformal_quantile(s, 0.9) == 18.0
    assert conformal_quantile(np.arange(1.0, 5.0), 0.9) == 4.0


def test_bad_inputs():
    with pytest.raises(DataError, match="negative"):
        VarianceMap().fit(np.array([1.0, -1.0, 2.0]), np.zeros(3))
    with pytest.raises(DataError, match="errors"):
        Recalibration().fit(np.ones(4), np.ones(3))


def test_fusion_matrix_orders_columns():
    comp = {c: np.full(3, i, float) for i, c in enumerate(reversed(H_COLUMNS))}
    comp["extra"] = np.zeros(3)
    H = fusion_matrix(comp)
    assert H.shape == (3, 6) and H.dtype == np.float64
    np.testing.assert_array_equal(H[0], [5, 4, 3, 2, 1, 0])
    np.testing.assert_array_equal(fusion_matrix(comp, ("beta_vm2", "beta_ml"))[0], [1, 5])
    with pytest.raises(DataError, match="speed"):
        fusion_matrix(comp, H_COLUMNS + ("speed",))
    comp["beta_ml"] = np.zeros(4)
    with pytest.raises(DataError, match="length"):
        fusion_matrix(comp)


def test_min_units_is_the_smallest_count_with_a_finite_conformal_quantile():
    for level in (0.5, 0.8, 0.9, 0.95):
        n = min_units(level)
        assert np.ceil((n + 1) * level - 1e-9) <= n < np.ceil(n * level - 1e-9) + 1
    assert min_units(0.9) == 9 and min_units(0.95) == 19


def _grouped_errors(rng, n_per, scale_by_group):
    """Unit-variance raw variances; group g's errors have sd scale_by_group[g]."""
    groups = np.repeat(np.arange(len(scale_by_group)), n_per)
    raw = np.ones(groups.size)
    e = rng.standard_normal(groups.size) * np.asarray(scale_by_group)[groups]
    return raw, e, groups


def test_a_condition_in_few_scenarios_may_widen_its_interval_but_never_narrow_it():
    rng = np.random.default_rng(2)
    # group 0 calm (sd 1), group 1 narrow (sd 0.3), group 2 wide (sd 2)
    raw, e, groups = _grouped_errors(rng, 4000, (1.0, 0.3, 2.0))
    rows_only = Recalibration().fit(raw, e, groups)
    many = np.arange(groups.size) % 40  # every group in 40 scenarios
    few = np.where(groups == 0, many, np.arange(groups.size) % 3)  # groups 1, 2 in 3
    with_many = Recalibration().fit(raw, e, groups, units=many)
    with_few = Recalibration().fit(raw, e, groups, units=few)
    assert with_many.group_scales == rows_only.group_scales
    assert rows_only.group_scales[1] < 0.2 * rows_only.scale  # would narrow it
    assert with_few.group_scales[1] == with_few.scale  # too few scenarios: the pooled
    assert with_few.group_scales[2] == rows_only.group_scales[2] > with_few.scale  # widens
    assert with_few.group_scales[0] == rows_only.group_scales[0]
    # exactly min_units scenarios are enough
    edge = np.where(groups == 1, np.arange(groups.size) % min_units(0.9), many)
    assert Recalibration().fit(raw, e, groups, units=edge).group_scales[1] == \
        rows_only.group_scales[1]
    with pytest.raises(DataError, match="units"):
        Recalibration().fit(raw, e, groups, units=few[:-1])


def test_cross_fit_counts_the_two_halves_scenarios_apart():
    """Both halves label their scenarios 0–4: ten scenarios in all, enough for a scale
    of its own; counted by label they would be five."""
    from uahl.fusion.crossfit import ComponentFusion, cross_fit

    rng = np.random.default_rng(3)
    n = 6000

    def half():
        speed = np.where(rng.random(n) < 0.5, 3.0, 15.0)  # conditions 0 and 2 (calm)
        beta = rng.normal(0, 0.02, n)
        e = rng.normal(0, 1e-3, n) * np.where(speed > 10, 0.2, 1.0)  # fast: narrower
        X = np.column_stack([beta + e, np.full(n, 1e-6), speed, np.zeros(n)])
        return X, beta, np.arange(n) % 5

    (Xf, yf, uf), (Xc, yc, uc) = half(), half()
    cols = ("beta_vm2", "delta_vm2", "speed", "abs_lat_acc")

    def make():
        return ComponentFusion("vm2", columns=cols)

    apart, _ = cross_fit(make, Xf, yf, Xc, yc, units=(uf, uc))
    plain, _ = cross_fit(make, Xf, yf, Xc, yc)
    assert apart.variance_map_.group_scales == plain.variance_map_.group_scales
    assert apart.variance_map_.group_scales[2] < 0.2 * apart.variance_map_.scale
    one_each = (np.zeros(n, int), np.zeros(n, int))  # one scenario per half: two in all
    thin, _ = cross_fit(make, Xf, yf, Xc, yc, units=one_each)
    assert thin.variance_map_.group_scales[2] == thin.variance_map_.scale


@pytest.mark.parametrize("nu", [3.0, 5.0, 12.0])
def test_fit_tail_recovers_nu_and_a_gaussian_is_gaussian(nu):
    rng = np.random.default_rng(int(nu))
    assert fit_tail(rng.standard_t(nu, 60000) * 0.3) == pytest.approx(nu, rel=0.12)
    assert fit_tail(rng.standard_normal(60000) * 3.0) == np.inf


def test_heavy_tails_keep_the_interval_and_lower_the_nll():
    """Student-t errors (ν = 4) around an honest raw variance: the recalibration with
    tails finds ν, covers 90 % of held-out errors with the same interval as the Gaussian
    one (the same conformal quantile), and scores a lower NLL and CRPS."""
    from uahl.evaluation.scores import Prediction, coverage, crps_deg, nll
    from uahl.metrics import unit_quantile

    rng = np.random.default_rng(5)

    def draw(n):
        raw = rng.lognormal(0, 0.7, n) * 1e-5
        return raw, rng.standard_t(4, n) * np.sqrt(raw / 2.0)  # Var of t_4 = 2

    raw_c, e_c = draw(20000)
    raw_t, e_t = draw(100000)
    tails, gauss = Recalibration().fit(raw_c, e_c), Recalibration(tails=False).fit(raw_c, e_c)
    assert tails.nu == pytest.approx(4.0, rel=0.2) and gauss.nu == np.inf
    half_t = unit_quantile(0.95, tails.nu) * np.sqrt(tails(raw_t))
    half_g = unit_quantile(0.95) * np.sqrt(gauss(raw_t))
    np.testing.assert_allclose(half_t, half_g, rtol=1e-9)
    p_t = Prediction(np.zeros(raw_t.size), tails(raw_t), tails.nu)
    p_g = Prediction(np.zeros(raw_t.size), gauss(raw_t))
    assert coverage(p_t, e_t) == pytest.approx(0.9, abs=0.01) == coverage(p_g, e_t)
    assert nll(p_t, e_t) < nll(p_g, e_t) - 0.05
    assert crps_deg(p_t, e_t) < crps_deg(p_g, e_t)
    back = Recalibration.from_dict(tails.to_dict())
    assert back.nu == tails.nu and back.to_dict() == tails.to_dict()
    assert Recalibration.from_dict(gauss.to_dict()).nu == np.inf
    old = {k: v for k, v in tails.to_dict().items() if k != "nu"}  # saved before the tails
    assert Recalibration.from_dict(old).nu == np.inf
    with pytest.raises(DataError, match="nu"):
        Recalibration.from_dict({**tails.to_dict(), "nu": 1.5})


def test_predictive_crps_is_the_evaluations_and_gaussian_at_infinite_nu():
    from uahl.evaluation.scores import Prediction, crps_deg
    from uahl.metrics import gaussian_crps_rows, predictive_crps_rows
    from uahl.signals import DEG

    rng = np.random.default_rng(6)
    mean, var = rng.normal(0, 0.01, 500), rng.uniform(1e-6, 1e-4, 500)
    y = mean + rng.standard_t(5, 500) * np.sqrt(var * 3 / 5)
    rows = predictive_crps_rows(mean, var, y, 5.0)
    evaluated = crps_deg(Prediction(mean, var, 5.0), y)
    assert np.mean(rows) / DEG == pytest.approx(evaluated, rel=1e-12)
    gaussian = gaussian_crps_rows(mean, var, y)
    np.testing.assert_array_equal(predictive_crps_rows(mean, var, y), gaussian)
    # ν → ∞ approaches the Gaussian
    np.testing.assert_allclose(predictive_crps_rows(mean, var, y, 1e6),
                               gaussian_crps_rows(mean, var, y), rtol=1e-4)
