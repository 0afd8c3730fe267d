import math

import numpy as np
import pytest
from scipy import integrate, stats

from uahl import metrics


def test_point_metrics_in_degrees():
    truth = np.radians([0.0, 1.0, -2.0, 3.0])
    est = np.radians([0.5, 1.0, -1.0, 1.0])
    m = metrics.point_metrics(est, truth)
    assert m.mae_deg == pytest.approx((0.5 + 0 + 1 + 2) / 4)
    assert m.mse_deg2 == pytest.approx((0.25 + 0 + 1 + 4) / 4)
    assert m.maxe_deg == pytest.approx(2.0)
    with pytest.raises(ValueError, match="shape"):
        metrics.point_metrics(est[:2], truth)


def test_table2_masks_partition_at_thresholds():
    v = np.array([20 / 3.6, 20 / 3.6 + 1e-9, 1.0, 30.0])
    ay = np.array([3.0, -3.5, -3.0001, 0.0])
    masks = metrics.table2_masks(v, ay)
    stacked = np.stack(list(masks.values()))
    assert np.all(stacked.sum(axis=0) == 1)  # every sample in exactly one condition
    assert masks["v<=20km/h, |ay|<=3"][0] and masks["v>20km/h, |ay|>3"][1]
    assert masks["v<=20km/h, |ay|>3"][2] and masks["v>20km/h, |ay|<=3"][3]


def test_gaussian_crps_matches_numerical_integral():
    mean, var, y = 0.3, 0.49, -0.4
    cdf = lambda x: stats.norm.cdf(x, mean, math.sqrt(var))  # noqa: E731
    below, _ = integrate.quad(lambda x: cdf(x) ** 2, -20, y)
    above, _ = integrate.quad(lambda x: (1 - cdf(x)) ** 2, y, 20)
    assert metrics.gaussian_crps(np.array([mean]), np.array([var]), np.array([y])) == pytest.approx(
        below + above, rel=1e-6
    )


def test_nll_and_coverage():
    rng = np.random.default_rng(1)
    y = rng.normal(size=200_000)
    lo, hi = metrics.gaussian_interval(np.zeros_like(y), np.ones_like(y), 0.9)
    assert metrics.interval_coverage(lo, hi, y) == pytest.approx(0.9, abs=0.005)
    assert metrics.gaussian_nll(0.0, np.ones(3), np.zeros(3)) == pytest.approx(
        0.5 * math.log(2 * math.pi)
    )
    # Student-t with huge dof equals the Gaussian.
    assert metrics.student_t_nll(0.0, 1.0, 1e9, np.zeros(3)) == pytest.approx(
        0.5 * math.log(2 * math.pi), rel=1e-6
    )
