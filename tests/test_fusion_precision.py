"""Precision-weighted fusion: the inverse-variance mean of the calibrated components."""

import numpy as np
import pytest

from uahl.errors import DataError
from uahl.fusion import PF_COLUMNS, ComponentFusion, PrecisionFusion, load_fusion, save_fusion
from uahl.fusion.synthetic import synthetic_fusion_data
from uahl.signals import DEG


def _pf_matrix(n: int, seed: int):
    """Synthetic X with PF_COLUMNS (|a_y| drawn so that every condition has rows)."""
    X, y, sd = synthetic_fusion_data(n, seed)
    abs_lat_acc = np.random.default_rng(seed + 100).uniform(0.0, 6.0, n)
    return np.column_stack([X, abs_lat_acc]), y, sd


@pytest.fixture(scope="module")
def fitted():
    X, y, _ = _pf_matrix(6000, 0)
    Xc, yc, _ = _pf_matrix(3000, 1)
    return PrecisionFusion(columns=PF_COLUMNS).fit(X, y).recalibrate(Xc, yc)


def test_pf_is_close_to_the_oracle_inverse_variance_mean(fitted):
    """The synthetic data's best linear fusion weights by the true noise variances; PF,
    which learns those variances from δ, must come within 5 % of it and beat each part."""
    X, y, sd = _pf_matrix(20000, 2)
    beta = fitted.predict(X)
    est = X[:, [0, 2, 4]]
    oracle = np.sum(est / sd**2, axis=1) / np.sum(1 / sd**2, axis=1)
    mae = np.mean(np.abs(beta - y))
    assert mae <= 1.05 * np.mean(np.abs(oracle - y))
    assert mae < min(np.mean(np.abs(est[:, k] - y)) for k in range(3))


def test_pf_interval_covers_after_recalibration(fitted):
    X, y, _ = _pf_matrix(20000, 3)
    beta, var = fitted.predict(X, return_var=True)
    cover = np.mean(np.abs(beta - y) <= 1.6448536 * np.sqrt(var))
    assert 0.88 <= cover <= 0.92


def test_pf_weights_fall_without_bound_as_an_uncertainty_grows(fitted):
    """An ML δ far beyond the fit range takes the ML model out, where a clipped input cannot."""
    X, _, _ = _pf_matrix(200, 4)
    w = fitted.weights(X)
    np.testing.assert_allclose(w["ml"] + w["vm1"] + w["vm2"], 1.0, rtol=1e-12)
    X_far = X.copy()
    X_far[:, 1] = 1e3 * DEG**2
    w_far = fitted.weights(X_far)
    assert np.all(w_far["ml"] < 1e-3) and np.all(w_far["ml"] < w["ml"])
    beta = fitted.predict(X_far)
    rest = (w_far["vm1"] * X[:, 2] + w_far["vm2"] * X[:, 4]) / (w_far["vm1"] + w_far["vm2"])
    np.testing.assert_allclose(beta, rest, atol=1e-3 * DEG)


def test_pf_maps_differ_by_condition(fitted):
    """VMM-1's synthetic error doubles above 20 km/h: at equal δ_vm1 its fitted variance
    there is about four times the low-speed one."""
    X, _, _ = _pf_matrix(2, 5)
    X[:, 3] = 0.002
    X[:, 7] = 1.0
    X[0, 6], X[1, 6] = 3.0, 25.0
    v = fitted.component_variances(X)["vm1"]
    assert 2.5 < v[1] / v[0] < 6.0


def test_pf_with_one_component_is_that_component():
    X, y, _ = _pf_matrix(3000, 6)
    pf = PrecisionFusion(components=("vm2",), columns=PF_COLUMNS).fit(X, y)
    np.testing.assert_allclose(pf.predict(X), X[:, 4], rtol=1e-12, atol=0)
    comp = ComponentFusion("vm2").fit(X[:, [4, 5]], y)
    # Pooled over conditions (the synthetic VMM-2 error does not depend on them), the
    # per-condition maps agree with the single map to within the fit's noise.
    ratio = pf.component_variances(X)["vm2"] / comp.predict(X[:, [4, 5]], return_var=True)[1]
    assert 0.8 < np.median(ratio) < 1.25


def test_pf_round_trips_and_refuses_bad_input(tmp_path, fitted):
    X, _, _ = _pf_matrix(500, 7)
    save_fusion(fitted, tmp_path / "pf")
    back = load_fusion(tmp_path / "pf")
    for a, b in zip(back.predict(X, return_var=True), fitted.predict(X, return_var=True),
                    strict=True):  # fmt: skip
        np.testing.assert_array_equal(a, b)
    with pytest.raises(DataError, match="needs the 8 columns"):
        PrecisionFusion().fit(X[:, :7], np.zeros(500))
    with pytest.raises(DataError, match="subset of"):
        PrecisionFusion(components=("vm3",)).fit(X, np.zeros(500))


def test_pf_per_row_form_is_the_array_form_row_by_row(fitted):
    """The streaming sensor's one-row PF (plain floats) equals the batch prediction in
    every condition, the recalibrated variance included; more rows fall back to it."""
    from uahl.fusion import row_predictor
    from uahl.fusion.crossfit import cross_fit
    from uahl.fusion.precision import RowPrecisionFusion

    X, y, _ = _pf_matrix(400, 4)
    X[:5, 1] = 0.0  # δ_ml at 0: the maps' floor a
    row = row_predictor(fitted)
    assert isinstance(row, RowPrecisionFusion)
    beta, var = fitted.predict(X, return_var=True)
    for i in range(len(X)):
        b, v = row.predict(X[i : i + 1], return_var=True)
        np.testing.assert_allclose(b, beta[i : i + 1], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(v, var[i : i + 1], rtol=1e-13)
    np.testing.assert_array_equal(row.predict(X), fitted.predict(X))  # many rows: the same
    Xc, yc, _ = _pf_matrix(3000, 5)
    cf, _ = cross_fit(lambda: PrecisionFusion(columns=PF_COLUMNS), X[:300], y[:300], Xc, yc)
    cf_row = row_predictor(cf)
    b, v = cf.predict(X[300:], return_var=True)
    for i in range(300, 310):
        rb, rv = cf_row.predict(X[i : i + 1], return_var=True)
        np.testing.assert_allclose(rb, b[i - 300 : i - 299], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(rv, v[i - 300 : i - 299], rtol=1e-13)
