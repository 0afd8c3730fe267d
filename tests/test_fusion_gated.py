"""The fusion inputs' transforms, the gated DF, cross-fitting, EF's rule chosen on check,
components as outputs and the choice of the sensor's output."""

from __future__ import annotations

import numpy as np
import pytest

from uahl.errors import ConfigError
from uahl.fusion import (
    EF_COLUMNS,
    GATED_COLUMNS,
    H_COLUMNS,
    ComponentFusion,
    CrossFitFusion,
    DeepFusion,
    ExpertFusion,
    GaussianMixtureFusion,
    cross_fit,
    fitted,
    fusion_matrix,
    load_fusion,
    row_predictor,
    save_fusion,
)
from uahl.fusion.deep import gate_mean, numpy_softmax
from uahl.fusion.synthetic import synthetic_fusion_data
from uahl.signals import DEG

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _with_context(X: np.ndarray) -> np.ndarray:
    cols = {c: X[:, i] for i, c in enumerate(EF_COLUMNS)}
    cols["lat_acc"] = np.linspace(-4.0, 4.0, X.shape[0])
    return fusion_matrix(cols, GATED_COLUMNS)


@pytest.fixture(scope="module")
def data():
    (X, y, _), (Xc, yc, _) = synthetic_fusion_data(4000, 0), synthetic_fusion_data(2000, 1)
    return X, y, Xc, yc


@pytest.fixture(scope="module")
def gdf(data):
    X, y, Xc, yc = data
    est = DeepFusion(gate=True, loss="l1", clip_estimates=False, log_uncertainty=True,
                     columns=GATED_COLUMNS, epochs=20, correction=0.2 * DEG)  # fmt: skip
    return est.fit(_with_context(X), y).recalibrate(_with_context(Xc), yc)


def test_derived_context_columns():
    comps = {"beta_ml": np.array([0.01, -0.02]), "beta_vm2": np.array([0.03, -0.01]),
             "lat_acc": np.array([-2.0, 5.0])}  # fmt: skip
    M = fusion_matrix(comps, ("abs_lat_acc", "beta_gap"))
    np.testing.assert_allclose(M, [[2.0, 0.02], [5.0, 0.01]])


def test_log_transform_and_unclipped_estimates(data):
    X, y, *_ = data
    est = DeepFusion(clip_estimates=False, log_uncertainty=True, columns=H_COLUMNS, epochs=1)
    est.fit(X[:, :6], y)
    floor = est.x_log_floor_
    assert np.all(floor[[1, 3, 5]] > 0) and np.all(floor[[0, 2, 4]] == 0)
    d = X[:, 3]
    np.testing.assert_allclose(floor[3], 0.01 * np.median(d[d > 0]))
    far = X[:2, :6].copy()
    far[:, 0] = 30 * DEG  # β far outside the fit range passes, a δ far above is clipped
    far[:, 1] = 100.0
    T = est._standardise(far) * est.x_scale_ + est.x_mean_
    assert T[0, 0] == pytest.approx(30 * DEG)
    assert T[0, 1] == pytest.approx(np.log(X[:, 1].max() + floor[1]))
    with pytest.raises(ConfigError, match="column names"):
        DeepFusion(log_uncertainty=True, epochs=1).fit(X[:, :6], y)


def test_gate_is_a_bounded_convex_combination(gdf, data):
    _, _, Xc, _ = data
    Xg = _with_context(Xc)
    rng = np.random.default_rng(3)
    Xg[:200] *= rng.uniform(-20, 20, size=(200, Xg.shape[1]))  # far outside the fit data
    Xg[:200, [1, 3, 5]] = np.abs(Xg[:200, [1, 3, 5]])
    beta = gdf.predict(Xg)
    est = Xg[:, [0, 2, 4]]
    bound = 0.2 * DEG
    assert np.all(beta <= est.max(axis=1) + bound + 1e-12)
    assert np.all(beta >= est.min(axis=1) - bound - 1e-12)
    raw = np.array([[0.0, np.log(3.0), 0.0, 0.0]])
    by = np.array([[1.0, 2.0, 4.0]])
    w = numpy_softmax(raw[:, :3])
    np.testing.assert_allclose(w, [[0.2, 0.6, 0.2]])
    np.testing.assert_allclose(gate_mean(raw, by, 0.5, numpy_softmax, np.tanh), [0.2 + 1.2 + 0.8])


def test_gated_df_beats_each_component_and_its_row_form_equals_predict(gdf, data):
    _, _, Xc, yc = data
    Xg = _with_context(Xc)
    beta, var = gdf.predict(Xg, return_var=True)
    mae = np.mean(np.abs(beta - yc))
    assert all(mae < np.mean(np.abs(Xg[:, j] - yc)) for j in (0, 2, 4))
    b1, v1 = row_predictor(gdf).predict(Xg[:50], return_var=True)
    np.testing.assert_allclose(b1, beta[:50], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(v1, var[:50], rtol=1e-12)


def test_gate_needs_two_estimates_and_a_point_loss(data):
    X, y, *_ = data
    with pytest.raises(ConfigError, match="beta_"):
        DeepFusion(gate=True, columns=("beta_ml", "delta_ml"), epochs=1).fit(X[:, :2], y)
    with pytest.raises(ConfigError, match="loss"):
        DeepFusion(gate=True, loss="gaussian_nll", columns=H_COLUMNS, epochs=1).fit(X[:, :6], y)


def test_cross_fit_members_and_out_of_fold_calibration(data, tmp_path):
    X, y, Xc, yc = data
    make = lambda: DeepFusion(clip_estimates=False, columns=H_COLUMNS, epochs=5)  # noqa: E731
    est, (b_check, v_check) = cross_fit(make, X[:, :6], y, Xc[:, :6], yc)
    first, second = est.members_
    np.testing.assert_allclose(b_check, first.predict(Xc[:, :6]))  # out of fold on check
    assert not np.allclose(first.predict(Xc[:, :6]), second.predict(Xc[:, :6]))
    beta, var = est.predict(Xc[:, :6], return_var=True)
    np.testing.assert_allclose(beta, (first.predict(Xc[:, :6]) + second.predict(Xc[:, :6])) / 2)
    # The calibration hit 90 % on the out-of-fold rows of both halves together.
    oof_b = np.concatenate([second.predict(X[:, :6]), b_check])
    oof_v = est.variance_map_(np.concatenate([second._predict_mean_var(X[:, :6])[1],
                                              first._predict_mean_var(Xc[:, :6])[1]]))
    cov = np.mean(np.abs(np.concatenate([y, yc]) - oof_b) <= 1.6448536 * np.sqrt(oof_v))
    assert 0.895 <= cov <= 0.905
    save_fusion(est, tmp_path / "cf")
    back = load_fusion(tmp_path / "cf")
    assert isinstance(back, CrossFitFusion)
    b2, v2 = back.predict(Xc[:, :6], return_var=True)
    np.testing.assert_array_equal(b2, beta)
    np.testing.assert_array_equal(v2, var)
    r_b, r_v = row_predictor(back).predict(Xc[:5, :6], return_var=True)
    np.testing.assert_allclose(r_b, beta[:5], rtol=1e-12)
    np.testing.assert_allclose(r_v, var[:5], rtol=1e-12)


def test_ef_chooses_the_better_component_on_check(data):
    X, y, Xc, yc = data
    rng = np.random.default_rng(5)
    # On the check rows the ML estimate is bad while its δ says it is good: EF must
    # learn there to trust VMM-2.
    Xc = Xc.copy()
    Xc[:, 0] += rng.normal(0, 1.5 * DEG, Xc.shape[0])
    est = ExpertFusion(choose_on_check=True).fit(X, y, X_check=Xc, y_check=yc)
    assert est.trusted_ == "vm2"
    assert len(est.selection_scores_) == 30
    assert min(est.selection_scores_.values()) == pytest.approx(
        np.mean(np.abs(est.predict(Xc) - yc)) / DEG)
    paper = ExpertFusion().fit(X, y)
    assert paper.trusted_ == "ml" and paper.quantile_ == 90.0


def test_component_fusion_round_trip(data, tmp_path):
    X, y, Xc, yc = data
    est = ComponentFusion("vm2").fit(X[:, [4, 5]], y).recalibrate(Xc[:, [4, 5]], yc)
    beta, var = est.predict(Xc[:, [4, 5]], return_var=True)
    np.testing.assert_array_equal(beta, Xc[:, 4])
    assert 0.89 <= np.mean(np.abs(yc - beta) <= 1.6448536 * np.sqrt(var)) <= 0.91
    save_fusion(est, tmp_path / "c")
    np.testing.assert_array_equal(load_fusion(tmp_path / "c").predict(Xc[:, [4, 5]],
                                                                      return_var=True)[1], var)


def test_gf_chooses_its_size_by_check_crps(data):
    X, y, Xc, yc = data
    est = GaussianMixtureFusion(candidates=(1, 2), selection="crps", n_init=2,
                                clip_estimates=False, columns=H_COLUMNS)  # fmt: skip
    est.fit(X[:1500, :6], y[:1500], X_check=Xc[:800, :6], y_check=yc[:800])
    scores = est.selection_scores_
    assert set(scores) == {1, 2} and all(s < 0 for s in scores.values())
    assert est.n_components_ == max(scores, key=scores.get)


def test_choose_output_takes_a_component_when_no_fusion_beats_it():
    from uahl.sensor.fit import choose_output

    fusions = {"DF": fitted("DF", None), "GDF": fitted("GDF", None),
               "only-vm2": fitted("only-vm2", None), "DF-ml-vm1": fitted("DF-ml-vm1", None)}
    row = lambda crps: {"mae_deg": crps, "maxe_deg": 1.0, "crps_deg": crps,  # noqa: E731
                        "coverage90": 0.9}
    scores = {"DF": row(0.2), "GDF": row(0.15), "only-vm2": row(0.1), "DF-ml-vm1": row(0.01)}
    out = choose_output(fusions, scores)
    assert out["chosen"] == "only-vm2" and out["is_component"]  # an ablation never wins
    assert set(out["check_scores"]) == {"DF", "GDF", "only-vm2"}
    scores["GDF"] = row(0.05)
    out = choose_output(fusions, scores)
    assert out["chosen"] == "GDF" and not out["is_component"] and out["display"] == "UAHL-GDF"


def test_recalibration_scales_each_table2_condition_on_its_own():
    from uahl.fusion.calibration import Recalibration, condition_groups
    from uahl.metrics import unit_quantile

    rng = np.random.default_rng(7)
    n = 8000
    speed = rng.uniform(0.5, 15.0, n)
    ay = rng.uniform(0.0, 6.0, n)
    X = np.column_stack([speed, ay])
    groups = condition_groups(X, ("speed", "abs_lat_acc"))
    assert set(np.unique(groups)) == {0, 1, 2, 3}
    np.testing.assert_array_equal(groups, 2 * (speed > 20 / 3.6) + (ay > 3.0))
    assert condition_groups(X, ("speed", "beta_ml")) is None
    var = np.full(n, 1e-4)
    err = rng.normal(0, 1e-2, n) * np.array([1.0, 3.0, 0.5, 2.0])[groups]  # unequal spreads
    pooled = Recalibration().fit(var, err)
    grouped = Recalibration().fit(var, err, groups)
    assert set(grouped.group_scales) == {0, 1, 2, 3}
    # the pooled errors mix four spreads: heavy tails, a Student-t ν (the interval's factor)
    assert 3 <= grouped.nu < 100
    z = unit_quantile(0.95, grouped.nu)
    for g in range(4):
        sel = groups == g
        inside = np.abs(err[sel]) <= z * np.sqrt(grouped(var[sel], groups[sel]))
        assert 0.89 <= inside.mean() <= 0.91
    z = unit_quantile(0.95, pooled.nu)
    worst = min(np.mean(np.abs(err[groups == g]) <= z * np.sqrt(pooled(var[groups == g])))
                for g in range(4))  # fmt: skip
    assert worst < 0.8  # one pooled scale misses the widest condition
    back = Recalibration.from_dict(grouped.to_dict())
    np.testing.assert_array_equal(back(var, groups), grouped(var, groups))
    few = Recalibration().fit(var[:300], err[:300], groups[:300])  # < 200 rows each: pooled
    assert few.group_scales == {}


def test_output_rule_takes_the_bounded_candidate_of_least_worst_case_crps():
    from uahl.sensor.fit import choose_output

    rng = np.random.default_rng(3)
    groups = np.repeat(np.arange(12), 40)  # 12 check scenarios of 40 windows
    base = rng.uniform(0.1, 0.2, groups.size)
    rows = {"EF": base, "PF": base + 0.004 + rng.normal(0.0, 0.02, 12)[groups],
            "DF": base - 0.05, "only-vm2": base + 0.05}
    worst = {"EF": 0.5, "PF": 0.3, "DF": 0.1, "only-vm2": 0.4}
    fusions = {n: fitted(n, None) for n in rows}

    def scores(stress=True):
        return {n: {"mae_deg": float(np.mean(r)), "maxe_deg": 1.0, "crps_deg": float(np.mean(r)),
                    "coverage90": 0.9, **({"worst_crps_deg": worst[n]} if stress else {})}
                for n, r in rows.items()}  # fmt: skip

    out = choose_output(fusions, scores(), rows, groups, seed=0)
    # DF (unbounded) scores lowest as it is and under stress, and is never the output.
    assert out["check_scores"]["DF"]["eligible"] is False
    assert "DF" not in out["crps_difference_se_deg"]
    assert out["lowest_crps"] == "EF"  # the lowest as-is CRPS of the bounded ...
    assert out["chosen"] == "PF" and not out["is_component"]  # ... not the least worst case
    se = out["crps_difference_se_deg"]
    assert se["EF"] == 0.0 and se["PF"] > 0.0  # the standard errors, reported beside it
    # Without stress scores the rule is the lowest CRPS of the bounded candidates.
    assert choose_output(fusions, scores(stress=False))["chosen"] == "EF"
    # A component whose worst case is lowest is the output and says so.
    worst["only-vm2"] = 0.2
    out = choose_output(fusions, scores(), rows, groups, seed=0)
    assert out["chosen"] == "only-vm2" and out["is_component"]
    assert out["best_component"] == "only-vm2"
    # Nothing bounded to choose from: refused, not guessed.
    with pytest.raises(ConfigError, match="no bounded fusion"):
        choose_output({"DF": fusions["DF"]}, scores())


def test_crps_standard_errors_resample_whole_scenarios():
    from uahl.sensor.fit import crps_standard_errors

    rng = np.random.default_rng(5)
    n_groups, size = 20, 30
    groups = np.repeat(np.arange(n_groups), size)
    per_scenario = rng.normal(0.0, 0.01, n_groups)
    best = rng.uniform(0.1, 0.2, groups.size)
    rows = {"best": best, "shifted": best + 0.003,
            "noisy": best + per_scenario[groups] + rng.normal(0, 1e-4, groups.size)}
    se = crps_standard_errors(rows, groups, "best", seed=1)
    assert se["best"] == 0.0 and se["shifted"] < 1e-12  # a constant difference has none
    # Equal scenario sizes: the bootstrap SE of the mean difference is the spread of the
    # scenario means over √G (ddof 0), to resampling noise.
    means = np.array([np.mean((rows["noisy"] - best)[groups == g]) for g in range(n_groups)])
    assert se["noisy"] == pytest.approx(np.std(means) / np.sqrt(n_groups), rel=0.1)
    # Rows resampled one by one would claim far less: the windows of a scenario move together.
    assert se["noisy"] > 3 * np.std(rows["noisy"] - best) / np.sqrt(groups.size)
