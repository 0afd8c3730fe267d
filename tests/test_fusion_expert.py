"""Expert fusion: Eq. 11 exactly, its fitted threshold, its variance rule."""

import numpy as np
import pytest

from uahl.errors import DataError
from uahl.fusion import EF_COLUMNS, ExpertFusion, VarianceMap
from uahl.fusion.synthetic import synthetic_fusion_data
from uahl.metrics import point_metrics
from uahl.signals import DEG

I = {c: i for i, c in enumerate(EF_COLUMNS)}


def eq11_reference(row, delta_th, v_th):
    """Eq. 11 for one row, written out (δ_ml in deg² as weight; a tie counts as uncertain)."""
    b_ml, d_ml, b_vm1, _, b_vm2, _, v = row
    d = min(d_ml / DEG**2, 1.0)
    if d_ml < delta_th:
        return b_ml
    if v <= v_th:
        return b_vm1 * d + b_ml * (1 - d)
    return b_vm2 * d + b_ml * (1 - d)


@pytest.fixture(scope="module")
def data():
    return synthetic_fusion_data(4000, seed=0), synthetic_fusion_data(4000, seed=2)


def test_follows_eq11_row_by_row(data):
    (X, y, _), (Xt, _, _) = data
    ef = ExpertFusion().fit(X, y)
    ref = np.array([eq11_reference(r, ef.delta_th_, ef.v_th) for r in Xt])
    np.testing.assert_array_equal(ef.predict(Xt), ref)
    cases = ef.cases(Xt)
    assert set(np.unique(cases)) == {1, 2, 3}  # every line of Eq. 11 is exercised
    np.testing.assert_array_equal(ef.predict(Xt)[cases == 3], Xt[cases == 3, I["beta_ml"]])


def test_threshold_is_the_90th_percentile_of_fit_delta_ml(data):
    (X, y, _), _ = data
    ef = ExpertFusion().fit(X, y)
    assert ef.delta_th_ == np.percentile(X[:, I["delta_ml"]], 90)
    assert np.mean(ef.cases(X) != 3) == pytest.approx(0.10, abs=1e-3)
    assert ExpertFusion(delta_th=1e-6).fit(X, y).delta_th_ == 1e-6
    assert ExpertFusion().v_th == pytest.approx(20 / 3.6)


def test_rows_at_the_clip_go_to_the_vmms_when_the_threshold_is_the_clip(data):
    """δ_ml clipped at 1 deg² on over 10 % of the fit rows puts δ_th at the clip; those
    rows must still reach the VMM lines of Eq. 11 (with weight 1: pure VMM)."""
    (X, y, _), _ = data
    Xc = X.copy()
    clipped = np.arange(len(Xc)) % 5 == 0  # 20 % of the rows at the clip
    Xc[clipped, I["delta_ml"]] = DEG**2
    Xc[~clipped, I["delta_ml"]] = np.minimum(Xc[~clipped, I["delta_ml"]], 0.5 * DEG**2)
    ef = ExpertFusion().fit(Xc, y)
    assert ef.delta_th_ == DEG**2
    assert np.all(ef.cases(Xc)[clipped] != 3) and np.all(ef.cases(Xc)[~clipped] == 3)
    beta = ef.predict(Xc)
    slow = Xc[:, I["speed"]] <= ef.v_th
    np.testing.assert_array_equal(beta[clipped & slow], Xc[clipped & slow, I["beta_vm1"]])
    np.testing.assert_array_equal(beta[clipped & ~slow], Xc[clipped & ~slow, I["beta_vm2"]])


def test_speed_threshold_switches_vmm(data):
    (X, y, _), _ = data
    ef = ExpertFusion(delta_th=0.0).fit(X, y)  # every row uncertain
    Xs = X.copy()
    Xs[:, I["speed"]] = 20 / 3.6  # v_s ≤ v_th: VMM-1
    assert np.all(ef.cases(Xs) == 1)
    Xs[:, I["speed"]] = np.nextafter(20 / 3.6, 100)
    assert np.all(ef.cases(Xs) == 2)


def test_variance_rule(data):
    (X, y, _), (Xt, _, _) = data
    ef = ExpertFusion().fit(X, y)
    for c in ("ml", "vm1", "vm2"):
        ref = VarianceMap().fit(X[:, I[f"delta_{c}"]], y - X[:, I[f"beta_{c}"]])
        assert ef.component_maps_[c].to_dict() == ref.to_dict()
    _, var = ef.predict(Xt, return_var=True)
    case = ef.cases(Xt)
    w = np.where(case == 3, 0, np.minimum(Xt[:, I["delta_ml"]] / DEG**2, 1))
    vm = np.where(
        case == 1,
        ef.component_maps_["vm1"](Xt[:, I["delta_vm1"]]),
        ef.component_maps_["vm2"](Xt[:, I["delta_vm2"]]),
    )
    expected = w**2 * vm + (1 - w) ** 2 * ef.component_maps_["ml"](Xt[:, I["delta_ml"]])
    np.testing.assert_allclose(var, expected, rtol=1e-12)
    # The ML map found the synthetic truth: var ≈ δ_ml (σ_ml² = δ_ml below the clip).
    m = ef.component_maps_["ml"]
    assert m.p == pytest.approx(1.0, abs=0.1)
    assert m(np.array([m.u_ref]))[0] == pytest.approx(m.u_ref, rel=0.15)


def test_beats_every_source(data):
    (X, y, _), (Xt, yt, _) = data
    ef = ExpertFusion().fit(X, y)
    blended = ef.cases(Xt) != 3
    mae_ef = point_metrics(ef.predict(Xt)[blended], yt[blended]).mae_deg
    mae_ml = point_metrics(Xt[blended, I["beta_ml"]], yt[blended]).mae_deg
    assert mae_ef < 0.8 * mae_ml
    overall = point_metrics(ef.predict(Xt), yt).mae_deg
    for c in ("beta_ml", "beta_vm1", "beta_vm2"):
        assert overall < point_metrics(Xt[:, I[c]], yt).mae_deg


def test_not_fitted_and_feature_count(data):
    from sklearn.exceptions import NotFittedError

    (X, y, _), _ = data
    with pytest.raises(NotFittedError):
        ExpertFusion().predict(X)
    ef = ExpertFusion().fit(X, y)
    with pytest.raises(ValueError, match="features"):
        ef.predict(X[:, :6])


def test_wrong_column_count_is_a_data_error(data):
    (X, y, _), _ = data
    with pytest.raises(DataError, match="7 columns"):
        ExpertFusion().fit(X[:, :6], y)
