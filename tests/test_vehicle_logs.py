"""Vehicle logs (MDF4, BLF, ASC + DBC) read through a channel map onto the 50 Hz grid.

The logs are written here from a synthetic recording: every signal encoded through a DBC
made with cantools, at its message's rate (50 / 100 Hz) with CAN timing jitter."""

from __future__ import annotations

import bisect
import math
from datetime import UTC, datetime

import cantools  # the test extra installs the vehicle-logs extra (asammdf, python-can too)
import numpy as np
import pytest

from uahl import signals
from uahl.data.vehicle_logs import (
    MissingExtraError,
    channel_map_from_dict,
    load_recording,
    read_channel_map,
    read_vehicle_log,
    units,
)
from uahl.data.vehicle_logs import example as ex
from uahl.errors import DataError

SECONDS = 20.0


@pytest.fixture(scope="module")
def original():
    return ex.example_recording(SECONDS, seed=3)


@pytest.fixture(scope="module")
def logs(original, tmp_path_factory):
    return ex.write_example_logs(original, tmp_path_factory.mktemp("logs"), seed=3)


@pytest.fixture(scope="module")
def bus_off_logs(original, tmp_path_factory):
    return ex.write_example_logs(original, tmp_path_factory.mktemp("busoff"), seed=4,
                                 bus_off=(8.0, 0.5), stem="busoff")  # fmt: skip


def _read(logs, fmt, **kw):
    return read_vehicle_log(logs[fmt], channel_map=logs["map"], dbc=logs["dbc"], **kw)


def test_unit_table_is_the_revsted_conversion():
    # Each ReV-StED file unit through the table gives the reader's to_si (sign: a_y only).
    revsted_units = {"speedometer": "km/h", "steering_wheel_angle": "deg", "yaw_rate": "deg/s",
                     "lateral_acceleration": "m/s^2", "brake_pressure": "kPa", "sideslip": "deg",
                     **{k: "km/h" for k in signals.WHEEL_SPEED_KEYS}}  # fmt: skip
    for key, unit in revsted_units.items():
        sign = -1.0 if key == "lateral_acceleration" else 1.0
        assert units.factor(key, unit) * sign == signals.BY_KEY[key].to_si, key
    assert units.factor("speedometer", "m/s") == 1.0
    assert units.factor("brake_pressure", "bar") == 100.0
    assert units.factor("lateral_acceleration", "g") == signals.G
    assert units.factor("yaw_rate", "km/h") is None


@pytest.mark.parametrize("fmt", ["mf4", "blf", "asc", "can.mf4"])
def test_round_trip_gives_the_50hz_recording_within_resolution(logs, original, fmt):
    rec, report = _read(logs, fmt)
    n = len(rec)
    assert len(original) - 1 <= n <= len(original)
    # The grid: exactly 20 ms apart, a constant phase from the original's times.
    np.testing.assert_allclose(np.diff(rec.time), 0.02, atol=1e-6)
    shift = rec.time - original.time[:n]
    assert np.ptp(shift) < 1e-5 and 0 <= shift[0] < 0.02
    for j, key in enumerate(signals.INPUT_KEYS):
        err = np.abs(rec.inputs[:, j] - original.inputs[:n, j]).max()
        assert err <= 0.5 * ex.resolution_si(key) * (1 + 1e-6), key
    err = np.abs(rec.target - original.target[:n]).max()
    assert err <= 0.5 * ex.resolution_si("sideslip") * (1 + 1e-6)
    # Report: measured rates, no gaps, latency = grid phase minus the jitter (2-5 ms).
    rates = {s.key: s.rate_hz for s in report.signals}
    for m in ex.MESSAGES:
        for s in m.signals:
            assert rates[s.key] == pytest.approx(m.rate_hz, rel=1e-3), s.key
    tol = 1.1e-3 if fmt == "asc" else 2e-4  # ASC's header keeps the start time in ms
    for s in report.signals:
        assert s.gaps == [] and s.n_duplicates == 0
        assert ex.GRID_PHASE_S - ex.JITTER_S - tol <= s.latency_mean_s <= s.latency_max_s
        assert s.latency_max_s <= ex.GRID_PHASE_S + tol
    assert report.cut == [] and report.n_rows == n


@pytest.mark.parametrize("fmt", ["blf", "can.mf4"])
def test_mdf_and_can_logs_give_the_same_recording(logs, fmt):
    a, _ = _read(logs, "mf4")
    b, _ = _read(logs, fmt)
    np.testing.assert_array_equal(a.inputs, b.inputs)
    np.testing.assert_allclose(a.time, b.time, atol=1e-6)


def test_reference_sensor_in_its_own_file(logs, original, tmp_path):
    import asammdf

    log = tmp_path / "run7.blf"
    log.write_bytes(logs["blf"].read_bytes())
    rec0, _ = _read(logs, "blf")
    beta_t = np.arange(0, SECONDS, 0.01)  # a 100 Hz reference, its own clock = the log's
    beta = np.interp(beta_t, original.time - original.time[0], np.degrees(original.target))
    mdf = asammdf.MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(ex._t0(original) + 1e-3, tz=UTC)
    mdf.append([asammdf.Signal(beta, beta_t, name="Beta", unit="deg")])
    mdf.save(tmp_path / "run7_correvit.mf4")
    mdf.close()
    cmap = _map(sideslip={"signal": "Beta", "file": "{stem}_correvit.mf4"})
    rec, report = read_vehicle_log(log, channel_map=cmap, dbc=logs["dbc"])
    np.testing.assert_array_equal(rec.inputs, rec0.inputs)
    assert report.notes == []
    np.testing.assert_allclose(rec.target, original.target[: len(rec)], rtol=0, atol=1e-8)
    assert next(s for s in report.signals if s.key == "sideslip").origin == "MDF group 0"
    with pytest.raises(DataError, match=r"\[signals\]\.sideslip \('Beta'\): its file .*"
                                        r"run7_ref.mf4 does not exist"):  # fmt: skip
        read_vehicle_log(log, channel_map=_map(sideslip={"signal": "Beta", "file":
                         "{stem}_ref.mf4"}), dbc=logs["dbc"])  # fmt: skip


def test_raw_can_mdf_without_dbc_says_so(logs):
    with pytest.raises(DataError, match=r"logs raw CAN frames: give the DBC"):
        read_vehicle_log(logs["can.mf4"], channel_map=logs["map"])


def test_each_row_is_the_closest_preceding_frame(logs):
    # Independent of uahl.data.sync: decode the BLF with cantools, bisect per grid row.
    import can

    rec, _ = _read(logs, "blf")
    db = cantools.database.load_file(str(logs["dbc"]))
    frames = {}
    for msg in can.BLFReader(str(logs["blf"])):
        frames.setdefault(msg.arbitration_id, []).append(
            (msg.timestamp, db.decode_message(msg.arbitration_id, msg.data))
        )
    for key, sig in ex.SIGNALS.items():
        m = next(m for m in ex.MESSAGES if sig in m.signals)
        stamps = [f[0] for f in frames[m.frame_id]]
        picked = [frames[m.frame_id][bisect.bisect_right(stamps, t) - 1][1][sig.name]
                  for t in rec.time]  # fmt: skip
        expected = np.array(picked) * units.factor(key, sig.unit) * sig.sign
        np.testing.assert_allclose(rec.channel(key), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("fmt", ["mf4", "blf", "asc", "can.mf4"])
def test_bus_off_gap_is_a_one_line_error_naming_the_time(bus_off_logs, fmt):
    with pytest.raises(DataError) as err:
        _read(bus_off_logs, fmt)
    msg = str(err.value)
    assert "\n" not in msg and "every mapped signal" in msg and "--gaps split" in msg
    a = float(msg.split("from t = ")[1].split(" ")[0])
    assert 8.0 <= a <= 8.1


def test_bus_off_split_cuts_the_gap_and_reports_it(bus_off_logs, original):
    rec, report = _read(bus_off_logs, "blf", gaps="split")
    assert [sc.scenario_id for sc in rec.scenarios] == ["busoff/part000", "busoff/part001"]
    rel = rec.time - rec.time[0]
    # No row holds a value older than max_age_s (0.1 s) inside the silence.
    assert not np.any((rel > 8.0 + 0.1 + 0.005) & (rel < 8.49))
    (a, b, keys), = report.cut
    assert 8.0 <= a < 8.1 and 8.4 < b <= 8.5 and len(keys) == len(ex.SIGNALS)
    for s in report.signals:
        assert max(g[1] for g in s.gaps) == pytest.approx(0.5, abs=0.03), s.key
    assert report.n_error_frames == 1
    # Away from the silence (where rows hold up to max_age_s) the original's samples.
    k = np.rint(rel * 50).astype(int)
    away = (rel < 8.0) | (rel > 8.5)
    err = np.abs(rec.channel("yaw_rate") - original.channel("yaw_rate")[k])[away].max()
    assert err <= 0.5 * ex.resolution_si("yaw_rate") * (1 + 1e-6)


def test_a_dropped_frame_is_held_and_reported(original, tmp_path):
    db = ex.example_dbc()
    frames = ex._frames(original, db, np.random.default_rng(0), None)
    yaw_id = 0x101
    stamps = [f[0] for f in frames if f[1] == yaw_id]
    dropped = stamps[200]
    frames = [f for f in frames if not (f[1] == yaw_id and f[0] == dropped)]
    paths = ex.write_example_logs(original, tmp_path, formats=())
    path = ex.write_can_log(tmp_path / "drop.blf", frames, ex._t0(original))
    rec, report = read_vehicle_log(path, channel_map=paths["map"], dbc=paths["dbc"])
    yaw = next(s for s in report.signals if s.key == "yaw_rate")
    assert len(yaw.gaps) == 1 and yaw.gaps[0][1] == pytest.approx(0.04, abs=0.004)
    assert report.cut == [] and len(rec.scenarios) == 1


def test_a_signal_ending_early_ends_the_recording_and_is_noted(original, tmp_path):
    frames = ex._frames(original, ex.example_dbc(), np.random.default_rng(0), None)
    frames = [f for f in frames if not (f[1] == 0x101 and f[0] > 12.0)]  # ESP_21 stops
    paths = ex.write_example_logs(original, tmp_path, formats=())
    path = ex.write_can_log(tmp_path / "early.blf", frames, ex._t0(original))
    rec, report = read_vehicle_log(path, channel_map=paths["map"], dbc=paths["dbc"])
    assert rec.duration == pytest.approx(12.0, abs=0.06)
    assert [n.split(" ends")[0] for n in report.notes] == [
        "[signals].yaw_rate ('ESP_Gierrate')", "[signals].lateral_acceleration "
        "('ESP_Querbeschleunigung')"]  # fmt: skip
    assert "ends 8 s before" in report.notes[0] and "note      " in report.to_text()


def _map(**changes):
    m = ex.example_map()
    for key, fields in changes.items():
        m["signals"][key].update(fields)
    return m


@pytest.mark.parametrize("fmt", ["mf4", "blf"])
def test_missing_signal_names_the_map_entry(logs, fmt):
    with pytest.raises(DataError, match=r"\[signals\]\.yaw_rate \('ESP_Gierrate_X'\)"):
        read_vehicle_log(logs[fmt], channel_map=_map(yaw_rate={"signal": "ESP_Gierrate_X"}),
                         dbc=logs["dbc"])  # fmt: skip


@pytest.mark.parametrize("fmt", ["mf4", "blf"])
def test_unit_contradicting_the_log_is_an_error(logs, fmt):
    with pytest.raises(DataError, match=r"yaw_rate.*map says unit 'rad/s'.*declares 'deg/s'"):
        read_vehicle_log(logs[fmt], channel_map=_map(yaw_rate={"unit": "rad/s"}),
                         dbc=logs["dbc"])  # fmt: skip


@pytest.mark.parametrize(
    ("fields", "pattern"),
    [
        ({"unit": "furlong/s"}, r"\[signals\]\.yaw_rate: unit 'furlong/s' is unknown"),
        ({"unit": "km/h"}, r"yaw_rate: unit 'km/h' is a unit of speed, not of angular rate"),
        ({"sign": 2}, r"yaw_rate: sign must be 1 or -1"),
        ({"signal": ""}, r"yaw_rate: 'signal'"),
        ({"gain": 2}, r"yaw_rate: unknown field"),
    ],
)
def test_bad_map_entries_are_named(fields, pattern):
    with pytest.raises(DataError, match=pattern):
        channel_map_from_dict(_map(yaw_rate=fields))


def test_map_needs_every_input_and_known_keys(tmp_path):
    m = ex.example_map()
    del m["signals"]["brake_pressure"]
    with pytest.raises(DataError, match=r"lacks the input\(s\) \['brake_pressure'\]"):
        channel_map_from_dict(m)
    m = ex.example_map()
    m["signals"]["yawrate"] = m["signals"].pop("yaw_rate")
    with pytest.raises(DataError, match="unknown key"):
        channel_map_from_dict(m)
    bad = tmp_path / "bad.toml"
    bad.write_text("[signals\nyaw_rate = 1")
    with pytest.raises(DataError, match="not a valid TOML"):
        read_channel_map(bad)
    m = ex.example_map()
    del m["signals"]["sideslip"]
    assert not channel_map_from_dict(m).has_target


def test_wrong_sign_is_caught_by_the_physics_checks(logs):
    with pytest.raises(DataError, match=r"yaw_rate.*wrong sign"):
        read_vehicle_log(logs["mf4"], channel_map=_map(yaw_rate={"sign": 1}))


def test_dbc_message_absent_from_the_log(logs, tmp_path):
    db = cantools.database.load_file(str(logs["dbc"]))
    extra = cantools.database.can.Signal(name="ESP_Gierrate_Roh", start=0, length=16,
                                         is_signed=True, unit="deg/s")  # fmt: skip
    db.messages.append(cantools.database.can.Message(frame_id=0x1F0, name="ESP_99", length=8,
                                                     signals=[extra]))  # fmt: skip
    dbc = tmp_path / "more.dbc"
    cantools.database.dump_file(db, str(dbc))
    cmap = _map(yaw_rate={"signal": "ESP_Gierrate_Roh"})
    with pytest.raises(DataError, match=r"yaw_rate.*no frame of DBC message ESP_99 \(0x1F0\)"):
        read_vehicle_log(logs["blf"], channel_map=cmap, dbc=dbc)


def test_frames_the_dbc_does_not_define_are_reported(logs, tmp_path):
    db = cantools.database.load_file(str(logs["dbc"]))
    db.messages[:] = [m for m in db.messages if m.name != "CORREVIT_01"]
    dbc = tmp_path / "no_ref.dbc"
    cantools.database.dump_file(db, str(dbc))
    m = ex.example_map()
    del m["signals"]["sideslip"]
    rec, report = read_vehicle_log(logs["blf"], channel_map=m, dbc=dbc)
    assert rec.target is None
    assert list(report.unknown_ids) == [0x600] and report.unknown_ids[0x600] > 1900
    assert "not in the DBC" in report.to_text()


def test_corrupted_files_are_one_line_errors(logs, tmp_path):
    rng = np.random.default_rng(0)
    cases = {
        "garbage.mf4": rng.bytes(4000),
        "cut.mf4": logs["mf4"].read_bytes()[: logs["mf4"].stat().st_size // 2],
        "garbage.blf": rng.bytes(4000),
        "cut.blf": logs["blf"].read_bytes()[: logs["blf"].stat().st_size // 2],
    }
    for name, data in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(DataError) as err:
            read_vehicle_log(path, channel_map=logs["map"], dbc=logs["dbc"])
        assert str(path) in str(err.value) and "\n" not in str(err.value), name
        if name == "cut.blf":
            assert "truncated BLF file" in str(err.value)


def test_can_log_needs_a_dbc_and_log_needs_a_map(logs):
    with pytest.raises(DataError, match="needs the car's DBC"):
        read_vehicle_log(logs["blf"], channel_map=logs["map"])
    with pytest.raises(DataError, match="needs a channel map"):
        load_recording(logs["mf4"])
    rec = load_recording(logs["mf4"], channel_map=logs["map"])
    assert rec.has_target and math.isclose(rec.sample_rate, 50.0, rel_tol=1e-6)


def test_missing_library_names_the_extra(logs, monkeypatch):
    import importlib

    from uahl.data.vehicle_logs import _extra

    real = importlib.import_module

    def fake(name, *a):
        if name == "asammdf":
            raise ImportError("No module named 'asammdf'")
        return real(name, *a)

    monkeypatch.setattr(_extra.importlib, "import_module", fake)
    with pytest.raises(MissingExtraError, match=r"pip install 'uahl\[vehicle-logs\]'"):
        read_vehicle_log(logs["mf4"], channel_map=logs["map"])


def test_same_signal_name_in_several_groups(original, tmp_path):
    # Four wheel-speed groups with one channel name: the map's `message` picks the group.
    import asammdf

    from uahl.data.vehicle_logs.template import map_template

    t = original.time - original.time[0]
    mdf = asammdf.MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(original.time[0], tz=UTC)
    groups = {"RAD_VL": "wheel_speed_fl", "RAD_VR": "wheel_speed_fr", "RAD_HL": "wheel_speed_rl",
              "RAD_HR": "wheel_speed_rr"}  # fmt: skip
    for group, key in groups.items():
        mdf.append([asammdf.Signal(original.channel(key) * 3.6, t, name="Radgeschw",
                                   unit="km/h")], acq_name=group)  # fmt: skip
    others = {k: s for k, s in ex.SIGNALS.items() if k not in groups.values()}
    mdf.append([asammdf.Signal(original.channel(k) / units.factor(k, s.unit) * s.sign, t,
                               name=s.name, unit=s.unit) for k, s in others.items()])  # fmt: skip
    path = tmp_path / "wheels.mf4"
    mdf.save(path)
    mdf.close()
    m = ex.example_map()
    for group, key in groups.items():
        m["signals"][key] = {"signal": "Radgeschw", "unit": "km/h", "message": group}
    rec, _ = read_vehicle_log(path, channel_map=m)
    for key in groups.values():
        np.testing.assert_allclose(rec.channel(key), original.channel(key)[: len(rec)],
                                   rtol=1e-12)  # fmt: skip
    del m["signals"]["wheel_speed_rr"]["message"]
    with pytest.raises(DataError, match=r"wheel_speed_rr.*occurs in groups .*RAD_VL"):
        read_vehicle_log(path, channel_map=m)
    guessed = {k: (e.signal, e.message) for k, e in map_template(path).entries.items()}
    assert {guessed[k] for k in groups.values()} == {("Radgeschw", g) for g in groups}


def test_vectorised_decoding_equals_cantools_on_random_layouts():
    from cantools.database.conversion import BaseConversion

    from uahl.data.vehicle_logs.can_decode import decode_frames, vectorisable

    rng = np.random.default_rng(7)
    for _ in range(200):
        n_bytes = int(rng.integers(1, 9))
        order = str(rng.choice(["little_endian", "big_endian"]))
        length = int(rng.integers(1, 8 * n_bytes + 1))
        first = int(rng.integers(0, 8 * n_bytes - length + 1))  # LSB (Intel) / MSB (Motorola)
        start = first if order == "little_endian" else (first // 8) * 8 + 7 - first % 8
        sig = cantools.database.can.Signal(
            name="S", start=start, length=length, byte_order=order,
            is_signed=bool(rng.integers(2)),
            conversion=BaseConversion.factory(scale=float(rng.choice([1, 0.01, 0.5])),
                                              offset=float(rng.choice([0, -40.0]))),
        )  # fmt: skip
        msg = cantools.database.can.Message(frame_id=1, name="M", length=n_bytes, signals=[sig])
        assert vectorisable(msg)
        payload = rng.integers(0, 256, size=(40, n_bytes), dtype=np.uint8)
        _, got = decode_frames(msg, np.arange(40.0), payload, np.full(40, n_bytes), "f")["S"]
        want = [msg.decode(bytes(row), decode_choices=False)["S"] for row in payload]
        np.testing.assert_array_equal(got, np.array(want, dtype=np.float64))
    # A frame shorter than the DBC's message length is an error naming its time.
    msg8 = cantools.database.can.Message(frame_id=2, name="M8", length=8, signals=[])
    dlc = np.r_[np.full(3, 8), np.full(37, 7)]
    with pytest.raises(DataError, match=r"at t = 3\.000000 does not decode: 7 data bytes"):
        decode_frames(msg8, np.arange(40.0), np.zeros((40, 8), np.uint8), dlc, "f")


def _write_example_mdf(original, path, change=None):
    """The example car's signals as one 50 Hz MDF4 group; ``change(key, values)`` edits."""
    import asammdf

    t = original.time - original.time[0]
    mdf = asammdf.MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(original.time[0], tz=UTC)
    sigs = []
    for key, s in ex.SIGNALS.items():
        values = original.channel(key) / units.factor(key, s.unit) * s.sign
        if change is not None:
            values = change(key, values.copy())
        sigs.append(asammdf.Signal(values, t, name=s.name, unit=s.unit))
    mdf.append(sigs)
    mdf.save(path)
    mdf.close()
    return path


def test_nan_in_an_input_is_an_error_in_the_reference_a_dropout(original, tmp_path):
    def nan_at(target_key, rows):
        def change(key, values):
            if key == target_key:
                values[rows] = np.nan
            return values
        return change

    path = _write_example_mdf(original, tmp_path / "nan_yaw.mf4", nan_at("yaw_rate", [100]))
    with pytest.raises(DataError, match=r"\[signals\]\.yaw_rate .*sample 101 is nan"):
        read_vehicle_log(path, channel_map=ex.example_map())
    path = _write_example_mdf(original, tmp_path / "nan_beta.mf4",
                              nan_at("sideslip", slice(100, 150)))  # fmt: skip
    rec, report = read_vehicle_log(path, channel_map=ex.example_map())
    assert np.flatnonzero(np.isnan(rec.target)).tolist() == list(range(100, 150))
    assert any("50 row(s) without a reference value" in n for n in report.notes)


def test_float_signals_are_decoded_frame_by_frame():
    from cantools.database.conversion import BaseConversion

    from uahl.data.vehicle_logs.can_decode import decode_frames, vectorisable

    sig = cantools.database.can.Signal(
        name="F", start=0, length=32,
        conversion=BaseConversion.factory(scale=1, offset=0, is_float=True),
    )  # fmt: skip
    msg = cantools.database.can.Message(frame_id=3, name="MF", length=4, signals=[sig])
    assert not vectorisable(msg)
    values = np.array([1.5, -2.25, 1e6], dtype="<f4")
    payload = np.frombuffer(values.tobytes(), dtype=np.uint8).reshape(3, 4)
    t, got = decode_frames(msg, np.arange(3.0), payload, np.full(3, 4), "f")["F"]
    np.testing.assert_array_equal(got, values.astype(np.float64))
    np.testing.assert_array_equal(t, [0.0, 1.0, 2.0])
