"""Variance maps and the recalibration: known answers on synthetic errors."""

import numpy as np
import pytest
from scipy import stats

from uahl.errors import DataError
from uahl.fusion import H_COLUMNS, Recalibration, VarianceMap, fusion_matrix
from uahl.fusion.calibration import conformal_quantile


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
