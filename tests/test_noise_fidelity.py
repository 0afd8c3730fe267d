"""Noise fidelity: the measures on known noise, the real sample's figures, the simulator's
Correvit chain against its bounds, and `uahl noise-fidelity`."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.signal import periodogram

from helpers.sensor import sample_dir
from uahl.cli import main
from uahl.data.noise_fidelity import (
    band_psd_db,
    band_stretches,
    fidelity_rows,
    measure_noise,
    reference_floor,
    second_difference_autocorr,
    smallest_step,
    white_level,
)
from uahl.errors import ConfigError
from uahl.simulate.benchmark import generate_benchmark
from uahl.simulate.config import BenchmarkConfig, SensorParams
from uahl.simulate.sensors import correvit_velocity_error

RATE = 50.0


def test_white_level_reads_white_noise_under_a_smooth_signal():
    rng = np.random.default_rng(0)
    t = np.arange(20_000) / RATE
    noise = rng.normal(0, 0.01, t.size)
    assert white_level([noise]) == pytest.approx(0.01, rel=0.03)
    # A maneuver's smooth motion barely moves the second difference at 50 Hz.
    assert white_level([noise + 0.5 * np.sin(2 * np.pi * 0.3 * t)]) == pytest.approx(0.01,
                                                                                      rel=0.03)
    # Pooled stretches: no second difference spans two stretches.
    halves = [noise[:10_000], noise[10_000:] + 100.0]
    assert white_level(halves) == pytest.approx(0.01, rel=0.03)


def test_band_psd_and_autocorrelation_of_white_noise_are_the_textbook_values():
    rng = np.random.default_rng(1)
    sigma = 0.003
    x = rng.normal(0, sigma, 100_000)
    expected_db = 10 * np.log10(2 * sigma**2 / RATE)  # one-sided, flat to Nyquist
    for db in band_psd_db([x], RATE):
        assert db == pytest.approx(expected_db, abs=0.3)
    # Cross-check Welch's band mean with scipy's plain periodogram of the same data.
    f, p = periodogram(x, fs=RATE, detrend="linear")
    assert band_psd_db([x], RATE)[2] == pytest.approx(
        10 * np.log10(p[(f >= 15) & (f <= 25)].mean()), abs=0.2)
    ac = second_difference_autocorr([x])
    assert ac == pytest.approx((-2 / 3, 1 / 6, 0.0), abs=0.02)
    # Too short for one Welch segment: not a number, never a made-up one.
    assert np.isnan(band_psd_db([x[:100]], RATE)).all()


def test_smallest_step_and_band_stretches():
    q = np.round(np.cumsum(np.full(200, 0.3)) / 0.25) * 0.25
    assert smallest_step([q]) == pytest.approx(0.25)
    assert np.isnan(smallest_step([np.zeros(10)]))
    speed = np.array([5, 12, 20, 40, 30, 36, 38, 11, np.nan, 15], float)
    assert band_stretches(speed, (11, 37)) == [(1, 3), (4, 6), (7, 8), (9, 10)]


def test_correvit_error_is_a_white_floor_plus_a_band_limited_part():
    sensors = SensorParams()
    dt = 0.002
    e = correvit_velocity_error(400_000, sensors, np.random.default_rng(2), dt)
    total = np.hypot(sensors.correvit_velocity_noise, sensors.correvit_band_noise)
    assert np.std(e) == pytest.approx(total, rel=0.03)
    f, p = periodogram(e, fs=1 / dt)
    lo, hi = sensors.correvit_band_hz
    in_band = p[(f > lo * 1.2) & (f < hi * 0.8)].mean()
    above = p[(f > 60) & (f < 200)].mean()
    floor = 2 * sensors.correvit_velocity_noise**2 * dt
    assert above == pytest.approx(floor, rel=0.05)  # the white floor alone up there
    assert in_band > 10 * floor
    # No band-limited part: white at the floor.
    white = correvit_velocity_error(10_000, replace(sensors, correvit_band_noise=0.0),
                                    np.random.default_rng(2), dt)
    assert np.std(white) == pytest.approx(sensors.correvit_velocity_noise, rel=0.05)


@pytest.mark.parametrize("field, value", [
    ("correvit_velocity_noise", -0.001), ("correvit_band_noise", float("nan")),
    ("correvit_band_noise", float("inf")), ("rear_wheel_speed_noise", -1.0),
    ("speedometer_noise", float("inf")), ("adma_latency", -0.001), ("adma_period", 0.0),
])
def test_a_negative_or_non_finite_noise_parameter_is_refused_by_name(field, value):
    with pytest.raises(ConfigError, match=f"SensorParams.{field}") as info:
        SensorParams(**{field: value})
    assert "\n" not in str(info.value)


def test_a_band_beyond_the_correvits_nyquist_or_an_odd_adma_period_is_refused():
    with pytest.raises(ConfigError, match="correvit_band_hz"):
        correvit_velocity_error(100, SensorParams(correvit_band_hz=(3.0, 300.0)),
                                np.random.default_rng(0), 0.002)
    cfg = BenchmarkConfig.preset("small", hours=0.003)
    with pytest.raises(ConfigError, match="adma_period"):
        generate_benchmark(replace(cfg, sensors=replace(cfg.sensors, adma_period=0.0125)))


def _real_sample():
    folder = sample_dir()
    if folder is None:
        pytest.skip("the real ReV-StED sample (shared/data/revsted-sample) is not beside "
                    "the repository")
    from uahl.data.io import read_recording

    return read_recording(folder / "OBD_Sample.csv")


def test_the_real_sample_reads_as_measured():
    """The real Correvit is coloured: a quiet white floor, 7-9 dB more below 15 Hz."""
    profile = measure_noise([_real_sample()])
    ref = profile.reference
    assert profile.rows == 999
    assert ref.white == pytest.approx(0.0035, abs=0.0001)
    assert ref.band_db == pytest.approx((-55.0, -57.6, -64.4), abs=0.1)
    assert ref.autocorr == pytest.approx((-0.35, -0.28, 0.03), abs=0.01)
    assert profile.exact is None and profile.reference_error is None
    assert profile.signals["brake_pressure"].step == pytest.approx(0.182)
    for corner in ("rl", "rr"):
        assert profile.signals[f"wheel_speed_{corner}"].white == pytest.approx(0.0605,
                                                                               abs=0.001)


@pytest.mark.parametrize("seed, hours", [(0, 0.15), (3, 0.25)])
def test_the_simulators_defaults_meet_the_fidelity_bounds(seed, hours):
    """Every bounded row of the fidelity table within its bound, and the reference's own
    error against the exact β (the floor of every Table 1 MAE) near 0.06°."""
    real = measure_noise([_real_sample()])
    recs = generate_benchmark(BenchmarkConfig.preset("default", seed=seed, hours=hours),
                              workers=2)
    sim = measure_noise(recs)
    rows = fidelity_rows(real, sim)
    bounded = [r for r in rows if r.bounds is not None]
    assert len(bounded) == 7
    assert all(r.within for r in bounded), [(r.quantity, r.value) for r in bounded]
    # The truth carries little above 8 Hz: the reference's band power there is error.
    assert sim.exact.band_db[2] < sim.reference.band_db[2] - 3.0
    assert 0.045 < reference_floor(recs) < 0.075


def test_noise_fidelity_command_prints_the_table_and_writes_json(tmp_path):
    _real_sample()
    sim = tmp_path / "sim"
    assert CliRunner().invoke(main, ["simulate", "--preset", "small", "--hours", "0.1",
                                     "--out", str(sim), "--exact-beta"]).exit_code == 0
    out = tmp_path / "fidelity.json"
    result = CliRunner().invoke(main, ["noise-fidelity", str(sample_dir() / "OBD_Sample.csv"),
                                       "--against", str(sim), "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert "reference v_y: PSD 15-25 Hz" in result.output
    assert "the floor of every Table 1 MAE" in result.output
    data = json.loads(out.read_text())
    assert {r["quantity"] for r in data["rows"] if r["bounds"]} >= {
        "brake_pressure: quantisation step", "wheel_speed_rr: white level"}
    assert 0.03 < data["reference_floor_deg"] < 0.1
    # Outside the speed band nothing is measured: the profile says so with no rows.
    rec = _real_sample()
    slow = replace(rec, inputs=rec.inputs * np.r_[0.1, np.ones(rec.inputs.shape[1] - 1)])
    assert measure_noise([slow]).rows == 0
