"""Bad input: every case is a DataError naming file, column and row, or an opt-in repair."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uahl.data.io import read_recording, revsted_frame, write_canonical, write_revsted
from uahl.data.recording import Scenario
from uahl.data.synthetic import synthetic_recording
from uahl.data.validate import MAX_FILL_GAP_S, check_physics, check_time, fill_gaps
from uahl.errors import DataError

N = 600


@pytest.fixture(scope="module")
def rec():
    return synthetic_recording(N, seed=5, noise=0.003)


@pytest.fixture
def frame(rec):
    return revsted_frame(rec)


def _csv(tmp_path: Path, frame: pd.DataFrame, name: str = "bad.csv") -> Path:
    path = tmp_path / name
    frame.to_csv(path, index=False)
    return path


def _lines(tmp_path: Path, rec, edit) -> Path:
    path = write_revsted(rec, tmp_path / "bad.csv")
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(edit(lines)))
    return path


def _error(path, **kw) -> DataError:
    with pytest.raises(DataError) as info:
        read_recording(path, **kw)
    err = info.value
    assert err.file == str(path)
    return err


def _set(frame, row, column, value):
    """Put a raw cell value at 1-based data row ``row``."""
    frame = frame.astype({column: object})
    frame.loc[row - 1, column] = value
    return frame


# --------------------------------------------------------------- structure


def test_clean_file_loads(tmp_path, rec):
    back = read_recording(write_revsted(rec, tmp_path / "ok.csv"))
    assert len(back) == N


def test_missing_column(tmp_path, frame):
    err = _error(_csv(tmp_path, frame.drop(columns=["Yawrate_obd"])))
    assert err.column == "Yawrate_obd"
    assert "missing column" in str(err) and "'yaw_rate'" in str(err)


def test_missing_time_column(tmp_path, frame):
    err = _error(_csv(tmp_path, frame.drop(columns=["INS_time_sec"])))
    assert err.column == "INS_time_sec"


def test_unknown_schema(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("a,b\n1,2\n")
    assert "neither a ReV-StED" in str(_error(path))


def test_ambiguous_both_namings(tmp_path, frame):
    frame["yaw_rate"] = frame["Yawrate_obd"]
    err = _error(_csv(tmp_path, frame))
    assert err.column == "yaw_rate" and "ambiguous" in str(err)


def test_a_channel_named_twice_is_refused(tmp_path, rec):
    def duplicate_yaw(lines):
        head = lines[0].rstrip("\n")
        return [head + ",Yawrate_obd\n"] + [ln.rstrip("\n") + ",0.0\n" for ln in lines[1:]]

    err = _error(_lines(tmp_path, rec, duplicate_yaw))
    assert err.column == "Yawrate_obd" and "twice" in str(err)


@pytest.mark.parametrize("cell", ["nan", "NaN", "", "inf", "-inf"])
def test_nan_inf_and_empty_cells_name_the_row(tmp_path, frame, cell):
    err = _error(_csv(tmp_path, _set(frame, 37, "SW_pos_obd", cell)))
    assert (err.column, err.row) == ("SW_pos_obd", 37)
    assert "file line 38" in str(err)
    assert "NaN" in str(err)


def test_nan_in_target_names_the_target(tmp_path, frame):
    err = _error(_csv(tmp_path, _set(frame, 5, "Correvit_vehiclesideslip_angle_COG", "nan")))
    assert (err.column, err.row) == ("Correvit_vehiclesideslip_angle_COG", 5)


def test_non_numeric_cell(tmp_path, frame):
    err = _error(_csv(tmp_path, _set(frame, 12, "VelRL_obd", "12,5".replace(",", ";"))))
    assert (err.column, err.row) == ("VelRL_obd", 12)
    assert "non-numeric value '12;5'" in str(err)


def test_empty_file(tmp_path):
    for text in ("", "\n\n  \n"):
        path = tmp_path / "empty.csv"
        path.write_text(text)
        assert "empty file" in str(_error(path))


def test_header_only(tmp_path, frame):
    path = tmp_path / "h.csv"
    path.write_text(",".join(frame.columns) + "\n")
    assert "header only" in str(_error(path))
    pq = tmp_path / "h.parquet"
    frame.iloc[:0].to_parquet(pq)
    assert "header only" in str(_error(pq))


def test_truncated_last_line(tmp_path, rec):
    def cut(lines):
        return lines[:-1] + [lines[-1][:25]]

    err = _error(_lines(tmp_path, rec, cut))
    assert "truncated file" in str(err)
    assert err.row == N  # the last data row
    assert f"file line {N + 1}" in str(err)


@pytest.mark.parametrize("change", ["extra_field", "missing_field"])
def test_ragged_row(tmp_path, rec, change):
    def edit(lines):
        line = lines[100].rstrip("\n")
        line = line + ",1.0" if change == "extra_field" else line.rsplit(",", 1)[0]
        return lines[:100] + [line + "\n"] + lines[101:]

    err = _error(_lines(tmp_path, rec, edit))
    assert "ragged row" in str(err)
    assert err.row == 100 and "file line 101" in str(err)


def test_corrupt_parquet_and_missing_file(tmp_path):
    path = tmp_path / "x.parquet"
    path.write_bytes(b"PAR1 this is not parquet")
    assert "not a readable Parquet" in str(_error(path))
    assert "does not exist" in str(_error(tmp_path / "none.csv"))
    assert "unknown file type" in str(_error(tmp_path / "x.xlsx"))


# --------------------------------------------------------------- time axis


def test_duplicate_timestamp(tmp_path, frame):
    frame.loc[200, "INS_time_sec"] = frame.loc[199, "INS_time_sec"]
    err = _error(_csv(tmp_path, frame))
    assert (err.column, err.row) == ("INS_time_sec", 201)
    assert "duplicate timestamp" in str(err)


def test_non_monotonic_timestamp(tmp_path, frame):
    frame.loc[300, "INS_time_sec"] = frame.loc[298, "INS_time_sec"] - 0.005
    err = _error(_csv(tmp_path, frame))
    assert (err.column, err.row) == ("INS_time_sec", 301)
    assert "earlier than the previous" in str(err)


def test_gap_is_an_error_unless_filled(tmp_path, frame, rec):
    # Drop rows 250..259 (0-based): a 0.22 s gap before data row 251 of the new file.
    gapped = frame.drop(index=range(250, 260)).reset_index(drop=True)
    path = _csv(tmp_path, gapped)
    err = _error(path)
    assert (err.column, err.row) == ("INS_time_sec", 251)
    assert "gap of 0.22 s" in str(err) and "fill_gaps" in str(err)

    scenarios = (Scenario("first", 0, 200), Scenario("second", 200, 590))
    filled = read_recording(path, fill_gaps=True, scenarios=scenarios)
    assert len(filled) == N
    mask = filled.extra["gap_filled"]
    np.testing.assert_array_equal(np.flatnonzero(mask), np.arange(250, 260))
    np.testing.assert_allclose(filled.time, rec.time, atol=1e-6)  # regular grid restored
    # Inserted values are the straight line between the rows bounding the gap.
    t0, t1 = rec.time[249], rec.time[260]
    w = (filled.time[250:260] - t0) / (t1 - t0)
    expected = rec.inputs[249] + w[:, None] * (rec.inputs[260] - rec.inputs[249])
    np.testing.assert_allclose(filled.inputs[250:260], expected, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(filled.inputs[~mask], rec.inputs[~mask], rtol=1e-11, atol=1e-13)
    # Scenario rows moved with the inserted samples (second ends at original row 589 -> 599).
    assert [(s.start, s.stop) for s in filled.scenarios] == [(0, 200), (200, 600)]


def test_gap_longer_than_fill_limit_is_refused(tmp_path, frame):
    n_drop = int(MAX_FILL_GAP_S * 50) + 10
    gapped = frame.drop(index=range(100, 100 + n_drop)).reset_index(drop=True)
    err = _error(_csv(tmp_path, gapped), fill_gaps=True)
    assert (err.column, err.row) == ("INS_time_sec", 101)
    assert "longer than" in str(err)


def test_jitter_is_not_a_gap():
    rng = np.random.default_rng(0)
    t = np.arange(1000) * 0.02 + rng.uniform(-0.004, 0.004, 1000)
    assert check_time(t, column="t") == []
    new_t, cols, mask, idx = fill_gaps(t, [t * 2])
    assert not mask.any() and np.array_equal(idx, np.arange(1000))


# --------------------------------------------------------------- values and units


def test_out_of_plausible_range(tmp_path, frame):
    frame.loc[41, "speedo_obd"] = 900.0
    err = _error(_csv(tmp_path, frame))
    assert (err.column, err.row) == ("speedo_obd", 42)
    assert "plausible range" in str(err) and "km/h" in str(err)


def _physics_error(tmp_path, frame) -> DataError:
    err = _error(_csv(tmp_path, frame))
    assert err.row is None  # a whole-column verdict
    return err


def test_yaw_rate_in_rad_per_s_declared_deg_per_s(tmp_path, frame):
    frame["Yawrate_obd"] = np.deg2rad(frame["Yawrate_obd"])
    err = _physics_error(tmp_path, frame)
    assert err.column == "Yawrate_obd" and "rad/s where deg/s" in str(err)


def test_yaw_rate_wrong_unit_named_by_the_samples_column(tmp_path, frame):
    frame = frame.rename(columns={"Yawrate_obd": "yaw_rate"})
    frame["yaw_rate"] = np.deg2rad(frame["yaw_rate"])
    assert _physics_error(tmp_path, frame).column == "yaw_rate"


def test_speedometer_in_m_per_s_declared_km_per_h(tmp_path, frame):
    frame["speedo_obd"] = frame["speedo_obd"] / 3.6
    err = _physics_error(tmp_path, frame)
    assert err.column == "speedo_obd" and "m/s where km/h" in str(err)


def test_wheel_speeds_in_m_per_s(tmp_path, frame):
    for c in ("VelFL_obd", "VelFR_obd", "VelRL_obd", "VelRR_obd"):
        frame[c] = frame[c] / 3.6
    err = _physics_error(tmp_path, frame)
    assert err.column == "VelFL_obd" and "wheel speeds" in str(err)


def test_one_wheel_in_m_per_s(tmp_path, frame):
    frame["VelRR_obd"] = frame["VelRR_obd"] / 3.6
    err = _physics_error(tmp_path, frame)
    assert err.column == "VelRR_obd" and "m/s where km/h" in str(err)


def test_all_speeds_in_m_per_s(tmp_path, frame):
    for c in ("speedo_obd", "VelFL_obd", "VelFR_obd", "VelRL_obd", "VelRR_obd"):
        frame[c] = frame[c] / 3.6
    err = _physics_error(tmp_path, frame)
    assert "speeds look like m/s" in str(err)


def test_steering_in_rad_declared_deg(tmp_path, frame):
    frame["SW_pos_obd"] = np.deg2rad(frame["SW_pos_obd"])
    err = _physics_error(tmp_path, frame)
    assert err.column == "SW_pos_obd" and "rad where deg" in str(err)


def test_lateral_acceleration_with_iso_sign(tmp_path, frame):
    frame["LatAcc_obd"] = -frame["LatAcc_obd"]  # a simulator that forgot the dataset sign
    err = _physics_error(tmp_path, frame)
    assert err.column == "LatAcc_obd" and "wrong sign" in str(err)


def test_steering_sign_flipped(tmp_path, frame):
    frame["SW_pos_obd"] = -frame["SW_pos_obd"]
    err = _physics_error(tmp_path, frame)
    assert err.column == "SW_pos_obd" and "opposite sign" in str(err)


def test_yaw_rate_sign_flipped_is_blamed_on_the_yaw_rate(tmp_path, frame):
    # a_y, the rear wheel-speed difference and the steering all disagree with ψ̇: the yaw
    # rate is the one flipped channel, not the lateral acceleration.
    frame["Yawrate_obd"] = -frame["Yawrate_obd"]
    err = _physics_error(tmp_path, frame)
    assert err.column == "Yawrate_obd" and "yaw rate has the wrong sign" in str(err)


def test_left_right_wheels_swapped(tmp_path, frame):
    frame[["VelRL_obd", "VelRR_obd"]] = frame[["VelRR_obd", "VelRL_obd"]].to_numpy()
    err = _physics_error(tmp_path, frame)
    assert err.column == "Yawrate_obd" and "left/right wheels swapped" in str(err)


def test_rear_track_a_factor_3_6_short_means_wheel_speeds_in_m_per_s(rec):
    # All speeds in m/s and no lateral excitation: only the rear track can tell.
    inputs = rec.inputs.copy()
    inputs[:, [0, 5, 6, 7, 8]] /= 3.6
    inputs[:, 3] = 0.0
    problems = check_physics(inputs, names={})
    assert [(p.kind, p.column, p.fatal) for p in problems] == [
        ("wrong_unit", "wheel_speed_rl", True)
    ]
    assert "wheel speeds look like m/s" in problems[0].message


SAMPLE = Path(__file__).parents[2] / "shared" / "data" / "revsted-sample" / "OBD_Sample.csv"
needs_sample = pytest.mark.skipif(
    not SAMPLE.is_file(), reason=f"real ReV-StED sample not found at {SAMPLE} (../shared absent)"
)


@needs_sample
def test_real_sample_with_all_speeds_in_m_per_s_is_refused(tmp_path):
    # The sample drives at 12-36 km/h: in m/s (declared km/h) every speed is below 3 m/s,
    # yet a_y = 4.1 v ψ̇ still gives it away.
    frame = pd.read_csv(SAMPLE)
    for c in ("speedo_obd", "VelFL_obd", "VelFR_obd", "VelRL_obd", "VelRR_obd"):
        frame[c] = frame[c] / 3.6
    err = _physics_error(tmp_path, frame)
    assert err.column == "speedo_obd" and "speeds look like m/s" in str(err)


@needs_sample
@pytest.mark.parametrize(
    ("column", "blamed", "text"),
    [
        ("yaw_rate", "yaw_rate", "yaw rate has the wrong sign"),
        ("LatAcc_obd", "LatAcc_obd", "lateral acceleration has the wrong sign"),
        ("SW_pos_obd", "SW_pos_obd", "opposite sign"),
    ],
)
def test_real_sample_with_one_channel_flipped_names_that_channel(tmp_path, column, blamed, text):
    frame = pd.read_csv(SAMPLE)
    frame[column] = -frame[column]
    err = _physics_error(tmp_path, frame)
    assert err.column == blamed and text in str(err)


def test_canonical_file_with_yaw_rate_in_deg_per_s(tmp_path, rec):
    path = write_canonical(rec, tmp_path / "c.parquet")
    frame = pd.read_parquet(path)
    frame["yaw_rate"] = np.rad2deg(frame["yaw_rate"])
    frame.to_parquet(path)
    err = _error(path)
    assert err.column == "yaw_rate" and "plausible range" in str(err)
    # Below the range limit the physics test still sees the factor 57.
    inputs = rec.inputs.copy()
    inputs[:, 2] = np.rad2deg(inputs[:, 2])
    problems = check_physics(inputs, names={"yaw_rate": "yaw_rate"})
    assert [p.column for p in problems] == ["yaw_rate"]
    assert "deg/s where rad/s" in problems[0].message


def test_physics_checks_can_be_disabled(tmp_path, frame):
    frame["Yawrate_obd"] = np.deg2rad(frame["Yawrate_obd"])
    rec = read_recording(_csv(tmp_path, frame), physics_checks=False)
    assert len(rec) == N


def test_straight_driving_is_not_flagged(tmp_path, rec):
    # No excitation: the physics tests must stay silent, not guess.
    inputs = rec.inputs.copy()
    inputs[:, 1:4] = 0.0
    inputs[:, 5:] = inputs[:, [0]] / 1.04
    from uahl.data.recording import Recording

    straight = Recording(name="s", time=rec.time, inputs=inputs, target=rec.target * 0)
    assert len(read_recording(write_revsted(straight, tmp_path / "s.csv"))) == N


def test_scenario_outside_file(tmp_path, rec):
    path = write_revsted(rec, tmp_path / "ok.csv")
    err = _error(path, scenarios=(Scenario("x", 0, N + 5),))
    assert "leaves the recording" in str(err)


def test_unusual_but_not_wrong_ratio_is_a_warning(tmp_path, frame):
    from uahl.data.inspect import inspect_file

    frame["speedo_obd"] = frame["speedo_obd"] * 1.7  # odd, but no known unit mistake
    path = _csv(tmp_path, frame)
    with pytest.warns(UserWarning, match="speedometer / mean wheel speed = 1.77"):
        rec = read_recording(path)
    assert len(rec) == N
    report = inspect_file(path)
    assert report.loads
    assert any("warning, speedo_obd" in p for p in report.problems)


def test_crlf_line_endings_and_trailing_blank_lines_are_fine(tmp_path, rec):
    text = write_revsted(rec, tmp_path / "a.csv").read_text()
    path = tmp_path / "crlf.csv"
    path.write_bytes((text.replace("\n", "\r\n") + "\r\n\r\n").encode())
    back = read_recording(path)
    np.testing.assert_array_equal(back.inputs, read_recording(tmp_path / "a.csv").inputs)


def test_check_sample_for_streaming(rec):
    from uahl.data.validate import check_sample

    assert check_sample(rec.inputs[0]) == []
    bad = rec.inputs[0].copy()
    bad[2] = np.nan  # yaw rate
    bad[0] = 200.0  # speedometer 720 km/h
    problems = check_sample(bad)
    assert [(p.kind, p.column) for p in problems] == [
        ("out_of_range", "speedometer"),
        ("nan", "yaw_rate"),
    ]
    with pytest.raises(ValueError, match="shape"):
        check_sample(rec.inputs[:2])


def test_target_dropouts_kept_only_on_request(tmp_path, frame):
    path = _csv(tmp_path, _set(frame, 20, "Correvit_vehiclesideslip_angle_COG", ""))
    err = _error(path)
    assert (err.column, err.row) == ("Correvit_vehiclesideslip_angle_COG", 20)
    rec = read_recording(path, allow_target_nan=True)
    assert np.flatnonzero(np.isnan(rec.target)).tolist() == [19]
    inf = _csv(tmp_path, _set(frame, 20, "Correvit_vehiclesideslip_angle_COG", "inf"), "i.csv")
    assert _error(inf, allow_target_nan=True).row == 20
