"""ReV-StED / canonical readers and writers, on synthetic data and on the real sample."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uahl import signals
from uahl.data.io import (
    detect_schema,
    load_dataset,
    read_recording,
    write_canonical,
    write_revsted,
)
from uahl.data.manifest import DatasetManifest, RecordingEntry, write_manifest
from uahl.data.recording import EXACT_BETA, Scenario
from uahl.data.synthetic import synthetic_recording
from uahl.errors import DataError

SAMPLE_DIR = Path(__file__).parents[2] / "shared" / "data" / "revsted-sample"
OBD = SAMPLE_DIR / "OBD_Sample.csv"
needs_sample = pytest.mark.skipif(
    not OBD.is_file(), reason=f"real ReV-StED sample not found at {OBD} (../shared absent)"
)


# ------------------------------------------------------------------ real sample


@needs_sample
def test_real_sample_loads_with_units_converted():
    rec = read_recording(OBD)
    raw = pd.read_csv(OBD)
    assert len(rec) == 999
    assert rec.sample_rate == pytest.approx(50.0, abs=0.05)
    assert rec.has_target
    # First row: speedometer 20.875 km/h, LatAcc -0.675 (dataset sign), SW 54.863 deg.
    assert rec.inputs[0, signals.IDX["speedometer"]] == pytest.approx(20.875 / 3.6)
    assert rec.inputs[0, signals.IDX["speedometer"]] == pytest.approx(5.7986, abs=1e-4)
    assert rec.inputs[0, signals.IDX["lateral_acceleration"]] == pytest.approx(+0.675)
    assert rec.inputs[0, signals.IDX["steering_wheel_angle"]] == pytest.approx(np.deg2rad(54.863))
    assert rec.inputs[0, signals.IDX["yaw_rate"]] == pytest.approx(np.deg2rad(6.4))
    assert rec.inputs[0, signals.IDX["wheel_speed_fr"]] == pytest.approx(19.95 / 3.6)
    assert rec.inputs[0, signals.IDX["brake_pressure"]] == pytest.approx(1.909)
    # Every channel equals the file column times its factor (independent of the reader).
    for ch in signals.INPUT_CHANNELS:
        col = "yaw_rate" if ch.key == "yaw_rate" else ch.file_name
        np.testing.assert_allclose(rec.channel(ch.key), raw[col].to_numpy() * ch.to_si)
    np.testing.assert_allclose(
        rec.target, np.deg2rad(raw["Correvit_slip_angle_COG_corrvittiltcorrected"])
    )
    np.testing.assert_array_equal(rec.time, raw["INS_time_sec"].to_numpy())


@needs_sample
def test_real_sample_signs_follow_physics():
    rec = read_recording(OBD)
    x = rec.inputs
    v = x[:, [signals.IDX[k] for k in signals.WHEEL_SPEED_KEYS]].mean(axis=1)
    yaw = x[:, signals.IDX["yaw_rate"]]
    ay = x[:, signals.IDX["lateral_acceleration"]]
    slope = np.polyfit(v * yaw, ay, 1)[0]
    assert 0.85 < slope < 1.2  # README: -0.99 before the flip
    assert np.corrcoef(v * yaw, ay)[0, 1] > 0.95
    dv_rear = x[:, signals.IDX["wheel_speed_rr"]] - x[:, signals.IDX["wheel_speed_rl"]]
    track = np.dot(dv_rear, yaw) / np.dot(yaw, yaw)
    assert track == pytest.approx(1.32, abs=0.1)  # README: 1.32 m
    # Right-hand turn: negative yaw rate, steering and sideslip.
    turn = slice(0, 300)
    assert np.mean(yaw[turn]) < 0
    assert rec.target.min() == pytest.approx(np.deg2rad(-9.5), abs=np.deg2rad(0.6))


@needs_sample
def test_real_sample_full_naming_any_order_extra_columns(tmp_path):
    raw = pd.read_csv(OBD)
    renamed = raw.rename(
        columns={
            "yaw_rate": "Yawrate_obd",
            "Correvit_slip_angle_COG_corrvittiltcorrected": "Correvit_vehiclesideslip_angle_COG",
        }
    )
    renamed["unrelated"] = "text"
    renamed = renamed[renamed.columns[::-1]]
    path = tmp_path / "full.csv"
    renamed.to_csv(path, index=False)
    a, b = read_recording(OBD), read_recording(path)
    np.testing.assert_array_equal(a.inputs, b.inputs)
    np.testing.assert_array_equal(a.target, b.target)
    np.testing.assert_array_equal(a.time, b.time)
    assert detect_schema(path) == "revsted"


@needs_sample
def test_real_sample_revsted_round_trip_reproduces_file_values(tmp_path):
    rec = read_recording(OBD)
    out = tmp_path / "out.csv"
    write_revsted(rec, out)
    raw, back = pd.read_csv(OBD), pd.read_csv(out)
    assert "Yawrate_obd" in back and "Correvit_vehiclesideslip_angle_COG" in back
    pairs = {"yaw_rate": "Yawrate_obd"}
    pairs["Correvit_slip_angle_COG_corrvittiltcorrected"] = "Correvit_vehiclesideslip_angle_COG"
    for col in raw.columns:
        if col == "INSTimestamp_ADMA":
            continue
        # Exact: the written text parses to the very numbers of the original file.
        np.testing.assert_array_equal(back[pairs.get(col, col)].to_numpy(), raw[col].to_numpy())


# ------------------------------------------------------------------ round trips


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_canonical_round_trip_is_bitwise(tmp_path, suffix):
    rec = synthetic_recording(700, noise=0.01, seed=3)
    rec.extra["truth_vy"] = np.linspace(-1, 1, len(rec)) / 3.0
    path = write_canonical(rec, tmp_path / f"c{suffix}")
    back = read_recording(path)
    assert detect_schema(path) == "canonical"
    np.testing.assert_array_equal(back.inputs, rec.inputs)
    np.testing.assert_array_equal(back.target, rec.target)
    np.testing.assert_array_equal(back.time, rec.time)
    np.testing.assert_array_equal(back.extra["truth_vy"], rec.extra["truth_vy"])


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_revsted_round_trip_exact_to_file_precision(tmp_path, suffix):
    rec = synthetic_recording(700, noise=0.01, seed=4)
    path = write_revsted(rec, tmp_path / f"r{suffix}")
    back = read_recording(path)
    np.testing.assert_array_equal(back.time, rec.time)  # time written exactly
    # 12 significant digits in CSV; float64 in Parquet.
    rtol = 1e-11 if suffix == ".csv" else 1e-14
    np.testing.assert_allclose(back.inputs, rec.inputs, rtol=rtol, atol=1e-14)
    np.testing.assert_allclose(back.target, rec.target, rtol=rtol, atol=1e-14)
    # The file is in the dataset's units and sign.
    frame = pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
    np.testing.assert_allclose(
        frame["LatAcc_obd"], -rec.channel("lateral_acceleration"), rtol=rtol, atol=1e-12
    )
    np.testing.assert_allclose(frame["speedo_obd"], rec.channel("speedometer") * 3.6, rtol=rtol)
    np.testing.assert_allclose(
        frame["Yawrate_obd"], np.rad2deg(rec.channel("yaw_rate")), rtol=rtol, atol=1e-12
    )
    # Writing the read-back file again gives the identical bytes (stable text).
    again = write_revsted(back, tmp_path / f"again{suffix}")
    if suffix == ".csv":
        assert again.read_bytes() == path.read_bytes()


def test_target_is_optional(tmp_path):
    rec = synthetic_recording(400, with_target=False)
    for writer, name in ((write_revsted, "r.csv"), (write_canonical, "c.parquet")):
        back = read_recording(writer(rec, tmp_path / name))
        assert back.target is None
    with pytest.raises(DataError, match="target"):
        read_recording(tmp_path / "r.csv", require_target=True)


def test_write_is_atomic_and_leaves_no_temp_files(tmp_path):
    rec = synthetic_recording(300)
    write_revsted(rec, tmp_path / "a.csv")
    write_canonical(rec, tmp_path / "b.parquet")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.parquet"]
    with pytest.raises(DataError, match="unknown file type"):
        write_canonical(rec, tmp_path / "c.xlsx")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.parquet"]


def test_written_files_get_the_umask_permissions_not_mkstemps_0600(tmp_path):
    import os

    mask = os.umask(0o022)
    try:
        path = write_canonical(synthetic_recording(50), tmp_path / "p.parquet")
    finally:
        os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o644


def test_write_revsted_with_extra_channels(tmp_path):
    rec = synthetic_recording(300)
    rec.extra["vy_true"] = np.full(len(rec), 0.25)
    path = write_revsted(rec, tmp_path / "a.csv", include_extra=True)
    assert "vy_true" in pd.read_csv(path)
    back = read_recording(path)  # extra columns of the ReV-StED schema are ignored
    assert "vy_true" not in back.extra


# ------------------------------------------------------------------ datasets


def test_load_dataset_with_manifest_attaches_scenarios(tmp_path):
    recs = [synthetic_recording(600, name=f"rec{i}", seed=i) for i in range(2)]
    entries = []
    for i, rec in enumerate(recs):
        write_revsted(rec, tmp_path / f"rec{i}.csv")
        entries.append(
            RecordingEntry(
                file=f"rec{i}.csv",
                scenarios=[
                    Scenario(f"r{i}a", 0, 250, maneuver="slalom"),
                    Scenario(f"r{i}b", 250, 600, maneuver="step_steer"),
                ],
            )
        )
    write_manifest(tmp_path, DatasetManifest(recordings=entries, seed=1))
    loaded = load_dataset(tmp_path)
    assert [r.name for r in loaded] == ["rec0", "rec1"]
    assert [s.scenario_id for s in loaded[1].scenarios] == ["r1a", "r1b"]
    assert loaded[0].scenarios[1].maneuver == "step_steer"
    np.testing.assert_allclose(loaded[1].inputs, recs[1].inputs, rtol=1e-11, atol=1e-14)


def test_load_dataset_without_manifest_one_scenario_per_file(tmp_path):
    write_revsted(synthetic_recording(300, seed=1), tmp_path / "b.csv")
    write_canonical(synthetic_recording(200, seed=2), tmp_path / "a.parquet")
    (tmp_path / "notes.txt").write_text("ignored")
    loaded = load_dataset(tmp_path, cut=False)
    assert [r.name for r in loaded] == ["a", "b"]
    assert [len(r) for r in loaded] == [200, 300]
    assert [(s.scenario_id, s.start, s.stop) for s in loaded[1].scenarios] == [("b", 0, 300)]
    with pytest.raises(DataError, match="no manifest.json and no CSV"):
        load_dataset(_empty(tmp_path))


def _empty(tmp_path: Path) -> Path:
    d = tmp_path / "empty"
    d.mkdir()
    return d


def test_round_significant_matches_printf_and_prints_short():
    from uahl.data.io_write import round_significant

    rng = np.random.default_rng(1)
    x = rng.normal(size=20_000) * 10.0 ** rng.integers(-8, 12, 20_000)
    x[:4] = [20.875 / 3.6 * 3.6, 0.0, -0.0, 1716990839.85]
    got = round_significant(x)
    ref = np.array([float(f"{v:.12g}") for v in x])
    assert np.mean(got == ref) > 0.999  # differs only at near-ties, by one last digit
    np.testing.assert_allclose(got, ref, rtol=1e-11)
    assert got[0] == 20.875 and repr(float(got[0])) == "20.875"
    big = got[4:][np.abs(got[4:]) >= 1e-11]  # smaller values are left as they are
    digits = [len(repr(abs(float(v))).split("e")[0].replace(".", "").strip("0")) for v in big]
    assert max(digits) <= 12
    nan_inf = round_significant(np.array([np.nan, np.inf, 1e-300]))
    assert np.isnan(nan_inf[0]) and nan_inf[1] == np.inf and nan_inf[2] == 1e-300


@needs_sample
def test_real_sample_physics_ratios_are_normal():
    from uahl.data.validate import physics_ratios

    stats = physics_ratios(read_recording(OBD).inputs)
    assert 1.0 < stats.speedometer_over_wheels < 1.1  # over-reads by design
    assert all(0.9 < w < 1.1 for w in stats.wheel_over_median)
    assert 0.9 < stats.lat_acc_over_v_yaw < 1.3
    assert stats.rear_track_m == pytest.approx(1.35, abs=0.1)
    # Steering ratio ~20.5 x wheelbase 1.873 m = 38 m (README: ratio about 21).
    assert stats.steering_ratio_x_wheelbase_m == pytest.approx(38.4, rel=0.15)
    assert stats.steering_same_sign > 0.95


def test_write_revsted_with_named_extra_channels_keeps_the_exact_beta_on_reading(tmp_path):
    rec = synthetic_recording(300)
    rec.extra[EXACT_BETA] = rec.target + 0.001
    rec.extra["vy_true"] = np.full(len(rec), 0.25)
    path = write_revsted(rec, tmp_path / "a.csv", include_extra=(EXACT_BETA,))
    assert EXACT_BETA in pd.read_csv(path) and "vy_true" not in pd.read_csv(path)
    back = read_recording(path)  # of a ReV-StED file's extra columns, the exact β is kept
    assert list(back.extra) == [EXACT_BETA]
    np.testing.assert_allclose(back.extra[EXACT_BETA], rec.extra[EXACT_BETA])
    with pytest.raises(DataError, match="no extra channel 'sim_vx'"):
        write_revsted(rec, tmp_path / "b.csv", include_extra=("sim_vx",))
    assert not (tmp_path / "b.csv").exists()
