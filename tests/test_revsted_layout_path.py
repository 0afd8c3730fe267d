"""The full ReV-StED's path on its simulated stand-in (``uahl simulate --layout revsted``,
scaled down): the files as the real ones, the default time-continuous split, a fit, the
protocol's evaluation and the prediction files, checked against an independent
recomputation from the files themselves."""

import json

import h5py
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from helpers.sensor import TINY_INFORMER
from uahl.cli import main
from uahl.data.continuous import REVSTED_LENGTHS, pieces_of, prepare
from uahl.data.splits import read_split
from uahl.evaluation.run import load_data
from uahl.sensor.fit import FitConfig, fit_sensor
from uahl.simulate.revsted_layout import RevstedLayout

HOURS = 0.04
FULL_NAMES = ("INS_time_sec", "speedo_obd", "SW_pos_obd", "Yawrate_obd", "LatAcc_obd",
              "brake_pressure_obd", "VelFL_obd", "VelFR_obd", "VelRL_obd", "VelRR_obd",
              "Correvit_vehiclesideslip_angle_COG")  # fmt: skip


@pytest.fixture(scope="module")
def path(tmp_path_factory):
    root = tmp_path_factory.mktemp("revsted")
    data = root / "data"
    sim = CliRunner().invoke(main, ["simulate", "--layout", "revsted", "--hours", str(HOURS),
                                    "--steering-offset", "8.5", "--include-truth", "--out",
                                    str(data), "--workers", "1"])  # fmt: skip
    assert sim.exit_code == 0, sim.output
    split = CliRunner().invoke(main, ["data", "split", str(data), str(root / "split.json")])
    assert split.exit_code == 0, split.output
    chosen = prepare(data, None, load_scenario_data=load_data)
    config = FitConfig(epochs=1, train_stride=20, baselines=("dnn",), gf_components=(1, 2),
                       model_overrides=dict(TINY_INFORMER), ablations=False,
                       progress=False)  # fmt: skip
    fit_sensor(chosen.recordings, root / "sensor", config, split=chosen.split,
               echo=lambda _m: None)  # fmt: skip
    ev = CliRunner().invoke(main, [
        "evaluate", str(root / "sensor"), str(data), "--protocol", "revsted-ssa-1",
        "--export-predictions", str(root / "pred"), "--report", str(root / "report")])  # fmt: skip
    assert ev.exit_code == 0, ev.output
    tables = json.loads((root / "report" / "tables.json").read_text())
    return root, split.output, ev.output, tables


def test_the_files_are_named_and_shaped_like_the_real_ones(path):
    root, _, _, _ = path
    lengths = RevstedLayout(hours=HOURS).lengths()
    assert sorted(lengths) == sorted(REVSTED_LENGTHS)
    assert sorted(p.name for p in (root / "data").iterdir()) == sorted(
        [f"{n}.csv" for n in REVSTED_LENGTHS] + ["layout.json"])  # no manifest.json
    for name, rows in lengths.items():
        assert rows == max(round(REVSTED_LENGTHS[name] * HOURS * 3600 * 50 / 938_324), 300)
        frame = pd.read_csv(root / "data" / f"{name}.csv")
        assert len(frame) == rows and set(FULL_NAMES) <= set(frame.columns)
    frame = pd.concat([pd.read_csv(root / "data" / f"{n}.csv") for n in lengths])
    f = frame[frame["sim_speed"] > 3]
    # SAE sign: in a left turn (yaw rate > 0) LatAcc_obd is negative.
    assert np.corrcoef(f["LatAcc_obd"], f["Yawrate_obd"] * f["speedo_obd"])[0, 1] < -0.8
    offset = f["SW_pos_obd"] - np.degrees(f["sim_steering_wheel_angle"])
    assert abs(np.median(offset) - 8.5) < 0.3  # the 0.5° steps of the sensor
    speedo = f["speedo_obd"] / 3.6 / f["sim_speed"]
    wheels = f[["VelFL_obd", "VelFR_obd", "VelRL_obd", "VelRR_obd"]].mean(axis=1)
    assert 1.0 < np.median(speedo) < 1.02
    assert np.median(wheels / 3.6 / f["sim_speed"]) == pytest.approx(0.965, abs=0.01)
    rec5 = pd.read_csv(root / "data" / "ReVSTED_recording_5.csv")["INS_time_sec"]
    assert (np.diff(rec5) > 0.03).sum() == 2  # its two gaps, kept as stored rows


def test_the_split_is_time_continuous_by_default_and_printed_as_pieces(path):
    root, output, _, _ = path
    assert output.startswith("split: time-continuous (the default for the seven")
    split = read_split(root / "split.json")
    assert read_split(root / "sensor" / "split.json").pieces == split.pieces
    pieces = pieces_of(split)
    assert [p.part for p in pieces] == ["train"] * 5 + ["validation"] * 2 + ["test"] * 2
    assert [p.recording[-1] for p in pieces] == list("123455667")
    for p in pieces:
        assert f"  {p.recording}  {p.start:>9}  {p.rows:>7}  {p.part}" in output


def test_the_protocol_scores_every_estimator_on_the_test_pieces(path):
    root, _, output, tables = path
    protocol = tables["protocol"]
    test = [p for p in pieces_of(read_split(root / "split.json")) if p.part == "test"]
    assert [(p["recording"], p["first_row"], p["rows"]) for p in protocol["pieces"]] == [
        (p.recording, p.start, p.rows) for p in test]  # fmt: skip
    names = {f"UAHL sensor (streaming, {tables['default_fusion']})", "ML (Informer*)", "VMM-1",
             "VMM-2", "UAHL-EF", "UAHL-DF", "UAHL-GDF", "UAHL-GF", "UAHL-PF", "DNN"}  # fmt: skip
    assert set(protocol["estimators"]) == names
    n = sum(p.rows - 20 for p in test)
    for scores in protocol["estimators"].values():
        assert scores["n"] == n and scores["n_g5"] <= n
        assert scores["mae_g5"] <= scores["rmse_g5"] <= scores["maxe_g5"]
    assert protocol["filled_rows"]["ML (Informer*)"] == 99 * len(test)  # L = 100
    assert "VMM-2" not in protocol["filled_rows"] and protocol["notes"] == []
    assert tables["zero_shot"] is False  # the usual tables: the same test pieces
    assert "Protocol revsted-ssa-1" in output and "TCN (published)" in output
    report = (root / "report" / "report.md").read_text()
    assert "## Protocol revsted-ssa-1" in report and "(published)" in report


def test_prediction_files_give_back_the_published_scores(path):
    """The exported files and the data files alone reproduce the scores of tables.json."""
    root, _, _, tables = path
    protocol = tables["protocol"]
    sensor = f"UAHL sensor (streaming, {tables['default_fusion']})"
    for estimator, folder in ((sensor, root / "pred"),
                              ("VMM-2", root / "pred" / "VMM-2")):  # fmt: skip
        errors, speeds = [], []
        for p in protocol["pieces"]:
            frame = pd.read_csv(root / "data" / f"{p['recording']}.csv")
            part = frame.iloc[p["first_row"]:p["first_row"] + p["rows"]]
            with h5py.File(folder / f"{p['recording']}.h5", "r") as f:
                beta = f["beta_deg"][()]
            assert beta.dtype == np.float32 and beta.shape == (p["rows"],)
            truth = part["Correvit_vehiclesideslip_angle_COG"].to_numpy(np.float32)
            errors.append((beta - truth)[20:].astype(np.float64))
            speeds.append(part["speedo_obd"].to_numpy()[20:])
        e, v = np.abs(np.concatenate(errors)), np.concatenate(speeds)
        gate = v >= 5.0
        got = protocol["estimators"][estimator]
        assert got["rmse"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-5)
        assert got["mae_g5"] == pytest.approx(np.mean(e[gate]), rel=1e-5)
        assert got["p95_g5"] == pytest.approx(np.quantile(e[gate], 0.95), rel=1e-5)
        assert got["maxe"] == pytest.approx(e.max(), rel=1e-5)
