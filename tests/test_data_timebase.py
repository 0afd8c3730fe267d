"""Time bases: units, datetimes, precision; jitter against missing frames; resampling."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from uahl.cli import main
from uahl.data import resample
from uahl.data.io import read_recording, revsted_frame, write_canonical
from uahl.data.recording import Scenario
from uahl.data.synthetic import synthetic_recording
from uahl.data.timebase import missing_frames
from uahl.errors import DataError

N = 600
T0 = 1_716_990_839.85


@pytest.fixture(scope="module")
def rec():
    return synthetic_recording(N, seed=5, noise=0.003, t0=T0)


@pytest.fixture
def frame(rec):
    return revsted_frame(rec)


def _write(tmp_path: Path, frame: pd.DataFrame, name: str) -> Path:
    path = tmp_path / name
    if name.endswith(".parquet"):
        frame.to_parquet(path, index=False)
    else:
        frame.to_csv(path, index=False)
    return path


# ------------------------------------------------------------------ units


@pytest.mark.parametrize(("unit", "per_second"), [("ms", 10**3), ("us", 10**6), ("ns", 10**9)])
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_integer_epoch_time_in_a_finer_unit_is_converted_exactly(
    tmp_path, frame, rec, unit, per_second, suffix
):
    ticks = np.rint((rec.time - T0) * per_second).astype(np.int64) + 1_716_990_839 * per_second
    frame["INS_time_sec"] = ticks
    back = read_recording(_write(tmp_path, frame, f"t{suffix}"))
    expected = 1_716_990_839 + (ticks - 1_716_990_839 * per_second) / per_second
    np.testing.assert_array_equal(back.time, expected)
    assert back.sample_period == pytest.approx(0.02, rel=1e-5)
    assert any(f"converted {unit} -> s" in note for note in back.notes)


def test_relative_float_milliseconds(tmp_path, frame):
    frame["INS_time_sec"] = np.arange(N) * 20.0
    back = read_recording(_write(tmp_path, frame, "rel.csv"))
    np.testing.assert_allclose(back.time, np.arange(N) * 0.02, rtol=0, atol=1e-12)


def test_seconds_stay_untouched(tmp_path, frame, rec):
    back = read_recording(_write(tmp_path, frame, "s.csv"))
    np.testing.assert_array_equal(back.time, rec.time)
    assert back.notes == ()


@pytest.mark.parametrize("step", [1.0, 1000.0, 2.5e-4, 5e9])
def test_ambiguous_period_is_refused_with_the_measured_period(tmp_path, frame, step):
    frame["INS_time_sec"] = np.arange(N) * step
    with pytest.raises(DataError, match="cannot tell the time unit") as info:
        read_recording(_write(tmp_path, frame, "amb.csv"))
    assert f"median step {step:.6g}" in str(info.value)
    assert info.value.column == "INS_time_sec"


@pytest.mark.parametrize("tz", [None, "UTC", "Europe/Berlin", "America/New_York"])
def test_parquet_datetimes_become_exact_utc_epoch_seconds(tmp_path, frame, tz):
    ns = 1_716_990_839_850_000_000 + np.arange(N, dtype=np.int64) * 20_000_000
    stamps = pd.to_datetime(ns, unit="ns")
    if tz is not None:
        stamps = stamps.tz_localize("UTC").tz_convert(tz)
    frame["INS_time_sec"] = stamps
    back = read_recording(_write(tmp_path, frame, "dt.parquet"))
    expected = (ns // 10**9).astype(np.float64) + (ns % 10**9) / 1e9
    np.testing.assert_array_equal(back.time, expected)
    assert back.time[0] == pytest.approx(T0, abs=1e-6)


def test_iso_datetime_text_in_csv(tmp_path, frame, rec):
    frame["INS_time_sec"] = pd.to_datetime(rec.time, unit="s").strftime("%Y-%m-%dT%H:%M:%S.%f")
    back = read_recording(_write(tmp_path, frame, "iso.csv"))
    np.testing.assert_allclose(back.time, rec.time, rtol=0, atol=2e-6)


def test_float32_time_is_named_as_such(tmp_path, frame):
    frame["INS_time_sec"] = frame["INS_time_sec"].astype(np.float32)
    with pytest.raises(DataError, match="float32") as info:
        read_recording(_write(tmp_path, frame, "f32.parquet"))
    assert "duplicate" not in str(info.value)


def test_small_float32_time_that_resolves_the_period_loads(tmp_path, frame):
    frame["INS_time_sec"] = (np.arange(N) * 0.02).astype(np.float32)
    back = read_recording(_write(tmp_path, frame, "f32rel.parquet"))
    assert back.sample_period == pytest.approx(0.02, rel=1e-5)


@pytest.mark.parametrize("digits", ["%.10g", "%.11g"])
def test_too_few_digits_is_low_precision_not_duplicate(tmp_path, frame, digits):
    path = tmp_path / "lowp.csv"
    frame.to_csv(path, index=False, float_format=digits)
    with pytest.raises(DataError, match="low-precision time column") as info:
        read_recording(path)
    assert "duplicate" not in str(info.value)


def test_one_real_duplicate_stays_a_duplicate(tmp_path, frame):
    frame.loc[300, "INS_time_sec"] = frame.loc[299, "INS_time_sec"]
    with pytest.raises(DataError, match="duplicate timestamp"):
        read_recording(_write(tmp_path, frame, "dup.csv"))


# ------------------------------------------------------------------ jitter vs gaps


def _jittered(n: int, jitter: float, seed: int, period: float = 0.02) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return T0 + np.arange(n) * period + rng.uniform(-jitter, jitter, n)


@pytest.mark.parametrize("jitter", [0.0, 0.003, 0.006])
def test_jitter_alone_is_never_a_gap(jitter):
    for seed in range(20):
        missing, period = missing_frames(_jittered(3000, jitter, seed))
        assert missing.sum() == 0
        assert period == pytest.approx(0.02, rel=1e-3)


@pytest.mark.parametrize("jitter", [0.0, 0.002, 0.004])
def test_missing_frames_are_counted_exactly_under_jitter(jitter):
    for seed in range(20):
        t = _jittered(3000, jitter, seed)
        rng = np.random.default_rng(100 + seed)
        drop = np.sort(rng.choice(np.arange(50, 2950), 6, replace=False))
        drop = np.unique(np.concatenate([drop, drop[:2] + 1, drop[:1] + 2]))  # runs of 2-3
        keep = np.setdiff1d(np.arange(3000), drop)
        missing, _ = missing_frames(t[keep])
        # Per step keep[j] -> keep[j + 1]: exactly the frames dropped between the two.
        np.testing.assert_array_equal(missing, np.diff(keep) - 1)


def test_fill_gaps_on_a_jittered_file_inserts_only_the_missing_frames(tmp_path, frame):
    frame["INS_time_sec"] = _jittered(N, 0.009, seed=0)
    path = _write(tmp_path, frame, "jit.csv")
    assert len(read_recording(path)) == N  # jitter of ±9 ms at 50 Hz: no gap
    gapped = frame.drop(index=range(300, 303)).reset_index(drop=True)
    path = _write(tmp_path, gapped, "jitgap.csv")
    with pytest.raises(DataError, match="3 frame") as info:
        read_recording(path)
    assert info.value.row == 301
    filled = read_recording(path, fill_gaps=True)
    assert int(filled.extra["gap_filled"].sum()) == 3 and len(filled) == N


def test_fill_gaps_hint_only_when_frames_are_missing(tmp_path, frame):
    frame["INS_time_sec"] = _jittered(N, 0.009, seed=0)
    path = _write(tmp_path, frame, "jit.csv")
    runner = CliRunner()
    inspect = runner.invoke(main, ["data", "inspect", str(path)])
    convert = runner.invoke(main, ["data", "convert", str(path), str(tmp_path / "o.csv")])
    assert inspect.exit_code == 0 and convert.exit_code == 0
    assert "fill-gaps" not in inspect.output + convert.output
    assert "gaps      none" in inspect.output


# ------------------------------------------------------------------ resampling


def _independent_preceding(grid: np.ndarray, time: np.ndarray) -> np.ndarray:
    return np.array([max(j for j in range(time.size) if time[j] <= t) for t in grid])


@pytest.mark.parametrize(("rate", "period"), [(100.0, 0.01), (10.0, 0.1), (25.0, 0.04)])
def test_resample_takes_the_closest_preceding_sample(rate, period):
    rec = synthetic_recording(400, seed=2, rate_hz=rate, scenario_length=150)
    out, note = resample(rec, 50.0)
    assert out.sample_period == pytest.approx(0.02, rel=1e-5)
    assert out.time[0] == rec.time[0] and out.time[-1] <= rec.time[-1]
    idx = _independent_preceding(out.time, rec.time)
    np.testing.assert_array_equal(out.inputs, rec.inputs[idx])
    np.testing.assert_array_equal(out.target, rec.target[idx])
    assert f"{rate:.4g} Hz -> 50 Hz" in note and note in out.notes
    assert ("held" in note) == (rate < 50)
    # Scenario boundaries keep their times (within one grid step).
    for old, new in zip(rec.scenarios, out.scenarios, strict=True):
        assert abs(out.time[new.start] - rec.time[old.start]) < 0.02 + 1e-9
        assert new.maneuver == old.maneuver


def test_resample_100hz_keeps_every_other_sample():
    rec = synthetic_recording(400, seed=3, rate_hz=100.0)
    out, _ = resample(rec)
    np.testing.assert_array_equal(out.inputs, rec.inputs[::2])


def test_resample_at_the_rate_is_unchanged():
    rec = synthetic_recording(300, seed=1)
    out, note = resample(rec, 50.0)
    assert out is rec and "unchanged" in note


@pytest.mark.parametrize("rate", [0.0, -5.0, float("nan")])
def test_resample_refuses_a_bad_rate(rate):
    with pytest.raises(DataError, match="positive number of Hz"):
        resample(synthetic_recording(50, seed=1), rate)


def test_sample_period_of_a_file_at_another_rate(tmp_path):
    rec = synthetic_recording(300, seed=4, rate_hz=100.0, scenario_length=300)
    back = read_recording(write_canonical(rec, tmp_path / "r100.csv"),
                          scenarios=[Scenario("x", 0, 300)])  # fmt: skip
    assert back.sample_period == pytest.approx(0.01, rel=1e-5)
    assert back.sample_rate == pytest.approx(100.0, rel=1e-5)


def test_inspect_names_the_rate_and_convert_resamples(tmp_path):
    rec = synthetic_recording(500, seed=8, rate_hz=100.0)
    src = write_canonical(rec, tmp_path / "r100.csv")
    runner = CliRunner()
    inspect = runner.invoke(main, ["data", "inspect", str(src)])
    assert inspect.exit_code == 0 and "--resample 50" in inspect.output
    out = tmp_path / "r50.csv"
    convert = runner.invoke(main, ["data", "convert", str(src), str(out), "--resample", "50"])
    assert convert.exit_code == 0 and "100 Hz -> 50 Hz" in convert.output
    back = read_recording(out)
    assert len(back) == 250
    np.testing.assert_array_equal(back.inputs, rec.inputs[::2])


@pytest.mark.parametrize(("rate", "scale", "unit"), [(500.0, 1.0, None), (200.0, 1e3, "ms"),
                                                     (2.0, 1.0, None), (800.0, 1e6, "us")])
def test_rates_from_1hz_to_1khz_are_read(tmp_path, frame, rate, scale, unit):
    frame["INS_time_sec"] = np.arange(N) / rate * scale
    back = read_recording(_write(tmp_path, frame, "r.csv"), physics_checks=False)
    assert back.sample_rate == pytest.approx(rate, rel=1e-6)
    assert any(f"converted {unit}" in n for n in back.notes) == (unit is not None)
