"""The one evaluator: windows as the ML data loader cuts them, metrics against hand values
and independent implementations (scipy quadrature, Monte Carlo)."""

import math

import numpy as np
import pytest
from scipy import integrate, stats

from uahl.data.recording import EXACT_BETA, Recording, Scenario
from uahl.data.windows import Normalizer, WindowDataset
from uahl.evaluation import Prediction, evaluate, mae_by_beta_bin, scores, window_set
from uahl.signals import DEG, IDX, N_INPUTS


def _recording(n=400, seed=0, nan_rows=(), name="r"):
    rng = np.random.default_rng(seed)
    inputs = rng.normal(size=(n, N_INPUTS))
    inputs[:, IDX["speedometer"]] = np.linspace(2.0, 12.0, n)  # crosses 20 km/h
    inputs[:, IDX["lateral_acceleration"]] = np.linspace(-5.0, 5.0, n)
    target = rng.normal(scale=0.02, size=n)
    target[list(nan_rows)] = np.nan
    scen = (Scenario(f"{name}a", 0, n // 2, maneuver="slalom"),
            Scenario(f"{name}b", n // 2, n, maneuver="figure_eight"))  # fmt: skip
    return Recording(name, np.arange(n) / 50.0, inputs, target, scenarios=scen)


def test_window_set_is_the_data_loaders_windows():
    recs = [_recording(nan_rows=(150, 151)), _recording(seed=1, name="q")]
    norm = Normalizer(np.zeros(N_INPUTS), np.ones(N_INPUTS), 0.0, 1.0)
    for stride in (1, 3):
        ds = WindowDataset(recs, encoder_length=20, context_length=5, forecast_length=3,
                           normalizer=norm, stride=stride)  # fmt: skip
        ws = window_set(recs, (20, 5, 3), stride=stride)
        assert np.array_equal(ws.row, ds.row_t)
        assert np.array_equal(ws.recording_index, ds.recording_index)
        y = ds.get_batch(np.arange(len(ds)))["y"][:, 0].double().numpy()
        np.testing.assert_allclose(ws.truth, y, atol=1e-8)
    ws = window_set(recs, (20, 5, 3), scenario_ids=["qb"])
    assert set(ws.scenario) == {"qb"} and np.all(ws.recording_index == 1)
    assert ws.row.min() == 200 + 19


def _windows(truth, speed, lat_acc):
    n = truth.size
    rec = Recording("h", np.arange(n) / 50.0, np.zeros((n, N_INPUTS)), truth)
    rec.inputs[:, IDX["speedometer"]] = speed
    rec.inputs[:, IDX["lateral_acceleration"]] = lat_acc
    return window_set([rec], (1, 0, 0))


def test_point_metrics_and_table2_by_hand():
    truth = np.radians([0.0, 1.0, -2.0, 0.5])
    ws = _windows(truth, speed=np.array([1.0, 1.0, 10.0, 10.0]),
                  lat_acc=np.array([0.0, 4.0, 0.0, -4.0]))  # fmt: skip
    est = truth + np.radians([0.5, -1.0, 0.25, 2.0])
    ev = evaluate({"A": Prediction(est)}, ws)
    row = ev.table1["A"]
    assert row["mae_deg"] == pytest.approx((0.5 + 1.0 + 0.25 + 2.0) / 4)
    assert row["mse_deg2"] == pytest.approx((0.25 + 1.0 + 0.0625 + 4.0) / 4)
    assert row["maxe_deg"] == pytest.approx(2.0)
    assert list(ev.table2["A"].values()) == pytest.approx([0.5, 1.0, 0.25, 2.0])
    assert list(ev.condition_shares.values()) == pytest.approx([0.25] * 4)
    assert "A" not in ev.uncertainty  # a point estimator has no uncertainty row


def _crps_numeric(cdf, y):
    """CRPS = ∫ (F(x) − 1{x ≥ y})² dx by quadrature on both sides of y."""
    below = integrate.quad(lambda x: cdf(x) ** 2, -np.inf, y)[0]
    above = integrate.quad(lambda x: (cdf(x) - 1.0) ** 2, y, np.inf)[0]
    return below + above


def test_gaussian_scores_against_closed_forms_and_quadrature():
    truth = np.radians(np.array([0.3, -0.2, 1.1]))
    mean = np.radians(np.array([0.0, 0.1, 0.5]))
    sd_deg = np.array([0.2, 0.5, 1.0])
    pred = Prediction(mean, (sd_deg * DEG) ** 2)
    y, mu = truth / DEG, mean / DEG
    assert scores.nll(pred, truth) == pytest.approx(-np.mean(stats.norm.logpdf(y, mu, sd_deg)))
    crps = [_crps_numeric(stats.norm(m, s).cdf, t) for m, s, t in zip(mu, sd_deg, y, strict=True)]
    assert scores.crps_deg(pred, truth) == pytest.approx(np.mean(crps), rel=1e-6)
    assert scores.mean_width_deg(pred, 0.9) == pytest.approx(
        np.mean(2 * stats.norm.ppf(0.95) * sd_deg))
    inside = np.abs(y - mu) <= stats.norm.ppf(0.95) * sd_deg
    assert scores.coverage(pred, truth) == pytest.approx(inside.mean())


def test_student_t_scores_against_quadrature():
    nu = np.array([3.5, 6.0, 30.0])
    scale = np.array([0.3, 0.2, 0.7])
    mu, y = np.array([0.1, -0.4, 0.0]), np.array([0.5, -0.3, -1.2])
    var = scale**2 * nu / (nu - 2)
    pred = Prediction(mu * DEG, var * DEG**2, nu)
    np.testing.assert_allclose(pred.scale_deg(), scale)
    assert scores.nll(pred, y * DEG) == pytest.approx(
        -np.mean(stats.t.logpdf(y, nu, mu, scale)))
    crps = [_crps_numeric(stats.t(n, m, s).cdf, t)
            for n, m, s, t in zip(nu, mu, scale, y, strict=True)]  # fmt: skip
    assert scores.crps_deg(pred, y * DEG) == pytest.approx(np.mean(crps), rel=1e-6)
    half = scores.interval_half_width_deg(pred, 0.9)
    np.testing.assert_allclose(half, stats.t.ppf(0.95, nu) * scale)


def test_calibrated_distributions_cover_their_nominal_levels():
    rng = np.random.default_rng(0)
    n = 40_000
    sd = rng.uniform(0.05, 0.5, n) * DEG
    nu = rng.uniform(3.0, 10.0, n)
    mean = rng.normal(size=n) * DEG
    gauss = Prediction(mean, sd**2)
    t_scale = sd
    t_pred = Prediction(mean, t_scale**2 * nu / (nu - 2), nu)
    y_gauss = mean + sd * rng.normal(size=n)
    y_t = mean + t_scale * rng.standard_t(nu)
    for pred, y in ((gauss, y_gauss), (t_pred, y_t)):
        observed = scores.reliability(pred, y)
        np.testing.assert_allclose(observed, scores.RELIABILITY_LEVELS, atol=0.01)
    # An over-confident Gaussian (half the true σ) covers far less than 90 %.
    assert scores.coverage(Prediction(mean, (sd / 2) ** 2), y_gauss) == pytest.approx(
        2 * stats.norm.cdf(stats.norm.ppf(0.95) / 2) - 1, abs=0.01)


def test_evaluate_uncertainty_rows_and_spearman():
    rng = np.random.default_rng(1)
    n = 2000
    truth = rng.normal(size=n) * 0.02
    ws = _windows(truth, speed=np.full(n, 10.0), lat_acc=np.zeros(n))
    sd = rng.uniform(0.001, 0.01, n)
    est = truth + sd * rng.normal(size=n)
    ev = evaluate({"G": Prediction(est, sd**2), "P": Prediction(est, delta=-sd)}, ws)
    u = ev.uncertainty["G"]
    assert set(u) == {"nll", "coverage90", "width90_deg", "crps_deg"}
    assert u["coverage90"] == pytest.approx(0.9, abs=0.03)
    # |e| grows with σ: positive rank correlation; the negated signal is its mirror.
    assert ev.spearman["G"] > 0.3
    assert ev.spearman["P"] == pytest.approx(-ev.spearman["G"])
    assert "P" not in ev.uncertainty
    assert len(ev.reliability["G"]) == len(scores.RELIABILITY_LEVELS)
    with pytest.raises(ValueError, match="estimates for"):
        evaluate({"bad": Prediction(est[:-1])}, ws)


def test_mae_by_beta_bin_by_hand():
    truth = np.radians([0.01, 0.1, 0.2, -0.3, 0.26])
    est = truth + np.radians([0.1, 0.3, -0.2, 0.4, 0.0])
    edges, mae, share = mae_by_beta_bin(est, truth)
    # Bins of 0.125° from −0.375°: [−0.375, −0.25), …, [0.25, 0.375).
    assert edges[0] == pytest.approx(-0.375)
    assert share.sum() == pytest.approx(1.0)
    k = lambda b: int(math.floor((b + 0.375) / 0.125))  # noqa: E731
    assert mae[k(-0.3)] == pytest.approx(0.4)
    assert mae[k(0.1)] == pytest.approx((0.1 + 0.3) / 2)  # 0.01° and 0.1° share a bin
    assert mae[k(0.2)] == pytest.approx(0.2)
    assert mae[k(0.26)] == pytest.approx(0.0)
    assert np.isnan(mae[k(-0.2)]) and np.isnan(mae[k(-0.05)])


def _with_exact(truth, exact, speed, lat_acc):
    ws_rec = Recording("x", np.arange(truth.size) / 50.0, np.zeros((truth.size, N_INPUTS)),
                       truth, extra={EXACT_BETA: exact})  # fmt: skip
    ws_rec.inputs[:, IDX["speedometer"]] = speed
    ws_rec.inputs[:, IDX["lateral_acceleration"]] = lat_acc
    return window_set([ws_rec], (1, 0, 0))


def test_exact_beta_scores_by_hand():
    exact = np.radians([0.0, 1.0, -2.0, 0.5])
    noise = np.radians([0.1, -0.2, 0.3, -0.4])
    ws = _with_exact(exact + noise, exact, speed=np.array([1.0, 1.0, 10.0, 10.0]),
                     lat_acc=np.array([0.0, 4.0, 0.0, -4.0]))  # fmt: skip
    np.testing.assert_allclose(ws.exact, exact)
    ev = evaluate({"exact": Prediction(exact), "ref": Prediction(exact + noise),
                   "off": Prediction(exact + np.radians(1.0))}, ws)  # fmt: skip
    x = ev.exact_beta
    assert x["reference_error"]["mae_deg"] == pytest.approx(0.25)
    assert x["reference_error"]["maxe_deg"] == pytest.approx(0.4)
    assert list(x["reference_error"]["by_condition"].values()) == pytest.approx(
        [0.1, 0.2, 0.3, 0.4])
    assert x["table1"]["exact"]["mae_deg"] == pytest.approx(0.0, abs=1e-12)
    assert x["table1"]["ref"]["mae_deg"] == pytest.approx(0.25)
    assert x["table1"]["off"]["mae_deg"] == pytest.approx(1.0)
    assert list(x["table2"]["off"].values()) == pytest.approx([1.0] * 4)
    # Against the reference (Table 1) the exact β scores the reference's own error.
    assert ev.table1["exact"]["mae_deg"] == pytest.approx(0.25)
    assert ev.to_tables()["exact_beta"] is x


def test_exact_beta_is_absent_unless_every_recording_holds_it():
    truth = np.radians(np.linspace(-1, 1, 50))
    ws = _windows(truth, speed=np.full(50, 5.0), lat_acc=np.zeros(50))
    assert ws.exact is None and evaluate({"A": Prediction(truth)}, ws).exact_beta is None
    with_exact = Recording("x", np.arange(50) / 50.0, np.zeros((50, N_INPUTS)), truth,
                           extra={EXACT_BETA: truth})  # fmt: skip
    without = Recording("y", np.arange(50) / 50.0, np.zeros((50, N_INPUTS)), truth)
    assert window_set([with_exact, without], (1, 0, 0)).exact is None


def test_the_reference_error_is_the_floor_of_every_estimators_mae():
    """Symmetric reference noise whose scale depends on the speed (as a Correvit's): no
    estimate of the inputs, however it is biased or blended with the noisy reference of
    other rows, scores a lower MAE against the reference than the exact β does."""
    rng = np.random.default_rng(3)
    n = 40_000
    speed = rng.uniform(1.0, 25.0, n)
    exact = rng.normal(scale=np.radians(2.0), size=n)
    ref = exact + rng.normal(size=n) * 0.01 / speed  # 0.01 m/s on v_y
    ws = _with_exact(ref, exact, speed=speed, lat_acc=np.zeros(n))
    floor = evaluate({"e": Prediction(exact)}, ws).exact_beta["reference_error"]["mae_deg"]
    # The neighbours' references (not the row's own): their noise, averaged, is independent.
    smooth = np.convolve(ref, np.array([1, 1, 0, 1, 1]) / 4, mode="same")
    candidates = {"shrunk": 0.9 * exact, "biased": exact + np.radians(0.02),
                  "smoothed": smooth, "noisy": exact + rng.normal(size=n) * np.radians(0.05)}
    ev = evaluate({k: Prediction(v) for k, v in candidates.items()}, ws)
    for name in candidates:
        assert ev.table1[name]["mae_deg"] > floor, name
        # Its Table 1 MAE exceeds the floor by less than its own error against the exact β.
        assert ev.table1[name]["mae_deg"] - floor <= ev.exact_beta["table1"][name]["mae_deg"]
