"""The protocol revsted-ssa-1: its scores against values worked out by hand on a known
array, how errors are pooled, the first samples filled, and the prediction files as
h5py reads them back."""

import math

import h5py
import numpy as np
import pytest

from uahl.data.continuous import Piece
from uahl.evaluation.protocol import (
    ProtocolRun,
    _filled,
    add_to_report,
    export_predictions,
    folder_name,
    markdown,
    metrics,
    pooled_errors,
    speed_in_kmh,
)
from uahl.signals import KMH

#: Errors (deg) and speedometer readings (km/h): gated are the rows at 5.0, 7.5, 12, 25 and
#: 55 km/h; 4.999 km/h and the reversing −3 km/h are below the gate, in the first bin.
ERRORS = np.array([0.5, -1.0, 0.25, 2.0, -0.1, 3.0, 0.0, -0.75])
SPEEDS = np.array([0.0, 4.999, 5.0, 7.5, 12.0, 25.0, 55.0, -3.0])


def test_scores_equal_the_hand_computation():
    m = metrics(ERRORS, SPEEDS)
    # gated |e| = 0.25, 2, 0.1, 3, 0; sorted 0, 0.1, 0.25, 2, 3: P95 at rank 0.95·4 = 3.8
    assert m["n_g5"] == 5
    assert m["rmse_g5"] == pytest.approx(math.sqrt((0.0625 + 4 + 0.01 + 9) / 5))
    assert m["mae_g5"] == pytest.approx(5.35 / 5)
    assert m["p95_g5"] == pytest.approx(2.0 + 0.8 * (3.0 - 2.0))
    assert m["maxe_g5"] == 3.0
    # all |e|, sorted 0, 0.1, 0.25, 0.5, 0.75, 1, 2, 3: P95 at rank 0.95·7 = 6.65
    assert m["n"] == 8
    assert m["rmse"] == pytest.approx(math.sqrt((0.25 + 1 + 0.0625 + 4 + 0.01 + 9 + 0.5625) / 8))
    assert m["mae"] == pytest.approx(7.6 / 8)
    assert m["p95"] == pytest.approx(2.0 + 0.65 * 1.0)
    assert m["maxe"] == 3.0
    bins = m["speed_bins"]
    assert list(bins) == ["0-5", "5-10", "10-20", "20-30", "30-50", "50-inf"]
    assert bins["0-5"] == pytest.approx({"n": 3, "mae": 0.75, "p95": 0.75 + 0.9 * 0.25,
                                         "maxe": 1.0})  # fmt: skip
    assert bins["5-10"] == pytest.approx({"n": 2, "mae": 1.125, "p95": 0.25 + 0.95 * 1.75,
                                          "maxe": 2.0})  # fmt: skip
    assert bins["10-20"] == pytest.approx({"n": 1, "mae": 0.1, "p95": 0.1, "maxe": 0.1})
    assert bins["20-30"]["maxe"] == 3.0 and bins["50-inf"]["mae"] == 0.0
    assert bins["30-50"]["n"] == 0 and math.isnan(bins["30-50"]["mae"])


def test_a_stored_5_kmh_comes_back_exactly_and_is_gated_in():
    stored = np.array([5.0, 4.9375, 0.0625, 88.625])  # 1/16 km/h steps
    assert np.array_equal(speed_in_kmh(stored * KMH), stored)
    assert metrics(np.zeros(4), speed_in_kmh(stored * KMH))["n_g5"] == 2


def test_errors_are_pooled_after_the_warmup_in_float32():
    truth = [np.full(25, 1.0), np.arange(22, dtype=float)]
    truth[1][21] = np.nan  # a missing Correvit sample is left out and counted
    pred = [np.full(25, 1.1), np.arange(22, dtype=float) + 0.5]
    speed = [np.full(25, 10.0), np.full(22, 3.0)]
    err, v, missing = pooled_errors(pred, truth, speed, warmup=20)
    assert err.dtype == np.float32 and missing == 1
    assert err.size == 5 + 1 and np.array_equal(v, [10.0] * 5 + [3.0])
    assert err[0] == np.float32(1.1) - np.float32(1.0) != 1.1 - 1.0
    assert err[5] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="not finite"):
        pooled_errors([np.full(25, np.nan)], [np.ones(25)], [np.ones(25)])


def test_first_samples_take_the_fallback_and_a_later_gap_is_a_bug():
    beta = np.array([np.nan, np.nan, 0.3, 0.4])
    vm2 = np.array([0.1, 0.2, 9.0, 9.0])
    (filled,), n = _filled([beta], [vm2], 3, "M")
    assert np.array_equal(filled, [0.1, 0.2, 0.3, 0.4]) and n == 2
    with pytest.raises(AssertionError, match="no output at a sample with a full window"):
        _filled([np.array([np.nan, np.nan, np.nan, 0.4])], [vm2], 3, "M")


def _run():
    pieces = [Piece("ReVSTED_recording_6", 47_394, 30, "test"),
              Piece("ReVSTED_recording_7", 0, 25, "test")]  # fmt: skip
    rng = np.random.default_rng(0)
    truth = [rng.normal(size=30).astype(np.float32), rng.normal(size=25).astype(np.float32)]
    sensor = "UAHL sensor (streaming, DF)"
    preds = {sensor: [t + np.float32(0.1) for t in truth],
             "ML (Informer*)": [t - np.float32(0.2) for t in truth]}  # fmt: skip
    run = ProtocolRun(pieces, truth, [np.full(30, 12.0), np.full(25, 2.0)], preds, sensor)
    run.score()
    return run


def test_prediction_files_read_back_with_h5py(tmp_path):
    run = _run()
    files = export_predictions(run, tmp_path / "pred")
    assert len(files) == 4
    for estimator, folder in (("UAHL sensor (streaming, DF)", tmp_path / "pred"),
                              ("ML (Informer*)", tmp_path / "pred" / "ML_Informer")):
        for k, (piece, rows) in enumerate((("ReVSTED_recording_6", 30),
                                           ("ReVSTED_recording_7", 25))):  # fmt: skip
            with h5py.File(folder / f"{piece}.h5", "r") as f:
                assert list(f.keys()) == ["beta_deg"]
                data = f["beta_deg"]
                assert data.ndim == 1 and data.shape == (rows,) and data.dtype == np.float32
                assert np.array_equal(data[()], run.predictions[estimator][k])
    assert sorted(p.name for p in (tmp_path / "pred").iterdir()) == [
        "ML_Informer", "ReVSTED_recording_6.h5", "ReVSTED_recording_7.h5"]  # fmt: skip


def test_scores_tables_and_report_section(tmp_path):
    run = _run()
    # (30 − 20) + (25 − 20) errors; only the first piece is at or above 5 km/h.
    s = run.scores["ML (Informer*)"]
    assert (s["n"], s["n_g5"]) == (15, 10)
    assert s["mae"] == pytest.approx(0.2, abs=1e-6) and s["maxe_g5"] == pytest.approx(0.2, 1e-6)
    tables = run.to_tables()
    assert tables["name"] == "revsted-ssa-1"
    keys = {"rmse_g5", "mae_g5", "p95_g5", "maxe_g5", "rmse", "mae", "p95", "maxe", "n_g5", "n",
            "speed_bins"}  # fmt: skip
    assert set(tables["estimators"]["ML (Informer*)"]) == keys
    assert tables["published"]["TCN"] == {"rmse_g5": 0.270, "mae_g5": 0.200, "p95_g5": 0.531,
                                          "maxe_g5": 2.24}  # fmt: skip
    (tmp_path / "report.md").write_text("# r\n\n## Table 1\n\n## Figures\n\n![x](x.png)\n")
    add_to_report(tmp_path, markdown(run, "data"))
    text = (tmp_path / "report.md").read_text()
    assert text.index("## Table 1") < text.index("## Protocol revsted-ssa-1") < text.index(
        "## Figures")  # fmt: skip
    assert "| TCN (published) | 0.270 | 0.200 | 0.531 | 2.240 |" in text
    assert "medians over 10 seeds" in text


def test_folder_names():
    assert folder_name("ML (Informer*)") == "ML_Informer"
    assert folder_name("UAHL-DF") == "UAHL-DF"
    assert folder_name("ANN-SSE") == "ANN-SSE"
