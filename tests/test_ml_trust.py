"""The ML variance scale of a sensor moved to another car (uahl.sensor.ml_trust): the
ratio of the ML/VMM-2 mean square gap on the target to the source's, per condition,
never below 1; applied before every fusion, in the batch path and the stream alike. The
online ML trust: the same ratio, causal over each drive, from a prior of T₀ seconds of the
reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uahl.data.synthetic import synthetic_recording
from uahl.errors import DataError
from uahl.sensor import batch_estimate
from uahl.sensor.bundle import load, save
from uahl.sensor.ml_trust import (
    MIN_ROWS,
    MIN_SPEED,
    OnlineReference,
    OnlineTrust,
    causal_scale,
    disagreement_by_condition,
    pooled,
    variance_scale,
)
from uahl.sensor.stream import VirtualSensor, estimates_to_arrays
from uahl.signals import DEG, IDX

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _columns(n, gap_sd, seed, speed=(1.0, 30.0), lat=(0.0, 6.0)):
    rng = np.random.default_rng(seed)
    beta = rng.normal(0, 2 * DEG, n)
    return {"beta_ml": beta + rng.normal(0, gap_sd, n), "beta_vm2": beta,
            "speed": rng.uniform(*speed, n), "lat_acc": rng.uniform(*lat, n)}


def test_the_statistic_is_the_mean_square_gap_per_condition():
    cols = _columns(40000, 0.5 * DEG, 0)
    cols["beta_ml"][:7] = np.nan  # rows without an ML estimate are left out
    stats = disagreement_by_condition(cols)
    assert sum(stats["rows"]) == 40000 - 7 and "ml_mean_square_rad2" not in stats
    for ms in stats["mean_square_rad2"]:
        assert ms == pytest.approx((0.5 * DEG) ** 2, rel=0.05)
    both = pooled([stats, stats])
    assert both["rows"] == [2 * r for r in stats["rows"]]
    np.testing.assert_allclose(both["mean_square_rad2"], stats["mean_square_rad2"])
    # With the truth: the ML model's own mean square error, over the same rows.
    truth = cols["beta_vm2"] + 0.5 * (cols["beta_ml"] - cols["beta_vm2"])  # half-way
    with_truth = disagreement_by_condition(cols, truth)
    np.testing.assert_allclose(with_truth["ml_mean_square_rad2"],
                               np.array(stats["mean_square_rad2"]) / 4, rtol=1e-12)  # fmt: skip
    assert "ml_mean_square_rad2" not in pooled([with_truth, stats])  # not in every set
    mixed = pooled([with_truth, disagreement_by_condition(_columns(10000, DEG, 9), truth[:10000])])
    assert len(mixed["ml_mean_square_rad2"]) == 4


def test_the_scale_is_the_targets_excess_gap_and_never_raises_trust():
    source = disagreement_by_condition(_columns(40000, 0.3 * DEG, 1))
    same = disagreement_by_condition(_columns(40000, 0.3 * DEG, 2))
    worse = disagreement_by_condition(_columns(40000, 0.9 * DEG, 3))
    better = disagreement_by_condition(_columns(40000, 0.1 * DEG, 4))
    assert variance_scale(source, same)["scale"] == pytest.approx(1.0, abs=0.06)
    assert variance_scale(source, worse)["scale"] == pytest.approx(9.0, rel=0.06)
    out = variance_scale(source, better)
    assert out["ratio"] == pytest.approx(1 / 9, rel=0.06) and out["scale"] == 1.0


def test_the_scale_weights_by_the_targets_conditions_and_skips_thin_ones():
    """A target driven only slowly and calmly is compared with the source's slow, calm
    rows, not with its mix; a condition the source barely saw does not count."""
    slow_calm = dict(speed=(1.0, 5.0), lat=(0.0, 2.0))
    source = pooled([disagreement_by_condition(_columns(20000, 0.2 * DEG, 5, **slow_calm)),
                     disagreement_by_condition(_columns(20000, 1.0 * DEG, 6, speed=(6, 30)))])
    target = disagreement_by_condition(_columns(5000, 0.4 * DEG, 7, **slow_calm))
    out = variance_scale(source, target)
    assert out["conditions"] == [1] and out["scale"] == pytest.approx(4.0, rel=0.08)
    thin = {"mean_square_rad2": source["mean_square_rad2"],
            "rows": [MIN_ROWS - 1, *source["rows"][1:]]}
    assert variance_scale(thin, target) == {"scale": 1.0, "ratio": None, "conditions": []}


@pytest.fixture(scope="module")
def scaled_dir(tmp_path_factory):
    from helpers.sensor import tiny_bundle

    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("trust")
    bundle = tiny_bundle(tmp)  # tmp/sensor: with the online trust (the fit's default)
    bundle.ml_variance_scale = 7.0
    save(bundle, tmp / "online-scaled")
    bundle.ml_trust = None
    save(bundle, tmp / "scaled")
    bundle.ml_variance_scale = 1.0
    save(bundle, tmp / "plain")
    return tmp


@pytest.mark.parametrize("fusion", ["PF", "EF"])
def test_a_scaled_sensor_scales_delta_ml_in_batch_and_stream_alike(scaled_dir, fusion):
    plain, scaled = load(scaled_dir / "plain"), load(scaled_dir / "scaled")
    assert plain.ml_trust is None and scaled.ml_trust is None
    assert plain.ml_variance_scale == 1.0 and scaled.ml_variance_scale == 7.0
    rec = synthetic_recording(400, seed=5, noise=0.002)
    ref, got = batch_estimate(plain, rec, fusion=fusion), batch_estimate(scaled, rec,
                                                                         fusion=fusion)
    ok = np.isfinite(ref["variance_ml"])
    np.testing.assert_allclose(got["variance_ml"][ok], 7.0 * ref["variance_ml"][ok], rtol=1e-12)
    np.testing.assert_allclose(got["delta_ml"][ok],
                               np.minimum(7.0 * ref["variance_ml"][ok], np.float32(DEG**2)),
                               rtol=1e-12)  # fmt: skip
    np.testing.assert_array_equal(got["beta_ml"], ref["beta_ml"])
    if fusion == "PF":  # a less trusted ML model: PF's estimate moves
        assert not np.allclose(got["beta"][ok], ref["beta"][ok])
    sensor = VirtualSensor(scaled, fusion=fusion)
    stream = estimates_to_arrays(sensor.run(rec.inputs, rec.time))
    rows = np.isfinite(got["beta"]) & np.isfinite(stream["delta_ml"])
    np.testing.assert_allclose(stream["delta_ml"][rows], got["delta_ml"][rows], rtol=1e-5)
    np.testing.assert_allclose(stream["beta"][rows], got["beta"][rows], atol=1e-5)


# ------------------------------------------------------------------ online, per drive
REF = OnlineReference.from_stats(
    {"mean_square_rad2": [1e-6, 4e-6, 2e-6, None], "rows": [5000, 3000, 4000, 10],
     "ml_mean_square_rad2": [5e-7, 1e-6, 4e-7, None]}, 2.0)  # fmt: skip


def _drive(n, gap, speed=4.0, lat_acc=1.0):
    beta_vm2 = np.linspace(-0.05, 0.05, n)
    return beta_vm2 + gap, beta_vm2, np.full(n, speed), np.full(n, lat_acc)


def test_the_reference_leaves_out_thin_conditions():
    assert np.isnan(REF.mean_square[3]) and np.isnan(REF.ml_mean_square[3])  # 10 < MIN_ROWS
    assert REF.used == (0, 1, 2) and REF.ml_mean_square[:3] == (5e-7, 1e-6, 4e-7)
    # Without the ML model's own error (an older sensor): M_g = D_g, a ratio per condition.
    legacy = OnlineReference.from_stats({"mean_square_rad2": [1e-6, 4e-6, 2e-6, None],
                                         "rows": [5000, 3000, 4000, 10]}, 2.0)  # fmt: skip
    assert legacy.ml_mean_square == legacy.mean_square == REF.mean_square
    with pytest.raises(DataError, match="no condition has"):
        OnlineReference.from_stats({"mean_square_rad2": [1e-6] * 4, "rows": [MIN_ROWS - 1] * 4})
    with pytest.raises(DataError, match="no condition has"):  # M_g must be positive too
        OnlineReference.from_stats({"mean_square_rad2": [1e-6] * 4, "rows": [500] * 4,
                                    "ml_mean_square_rad2": [0.0] * 4})  # fmt: skip
    with pytest.raises(DataError, match="prior_s"):
        OnlineReference.from_stats({"mean_square_rad2": [1e-6] * 4, "rows": [500] * 4}, 0.0)


def test_the_online_scale_is_the_excess_gap_over_the_models_own_error():
    """A constant gap whose square is r times the condition's D: after t seconds
    s = 1 + (r − 1)·D·t / (M·(t + T₀)) exactly; s = 1 while the gap is at the reference."""
    D, M, dt, r = REF.mean_square[0], REF.ml_mean_square[0], 0.02, 9.0
    # condition 1 (v ≤ 20 km/h, |a_y| ≤ 3): D = 1e-6 rad², M = 5e-7 rad²
    beta_ml, beta_vm2, speed, lat = _drive(1000, 3.0 * np.sqrt(D))
    s = causal_scale(REF, beta_ml, beta_vm2, speed, lat, dt)
    t = dt * np.arange(1, 1001)
    gap2 = (beta_ml - beta_vm2) ** 2  # 9·D up to round-off of the subtraction
    np.testing.assert_allclose(s, 1 + np.cumsum((gap2 - D) * dt) / (M * (t + 2.0)), rtol=1e-12)
    np.testing.assert_allclose(s, 1 + (r - 1) * D * t / (M * (t + 2.0)), rtol=1e-6)
    assert s[-1] == pytest.approx(1 + 8 * 2 * 20 / 22, rel=1e-6)  # M = D/2: twice the ratio's
    np.testing.assert_allclose(causal_scale(REF, *_drive(1000, np.sqrt(D)), dt), 1.0, rtol=1e-9)
    # less disagreement than the source's never raises the trust above it
    assert np.all(causal_scale(REF, *_drive(1000, 0.1 * np.sqrt(D)), dt) == 1.0)


def test_the_online_scale_is_kept_per_condition():
    """An excess gap while fast (condition 3) raises the scale there, not the slow rows'
    (condition 1); a sample in a condition the reference lacks takes the largest."""
    n = 600
    beta_vm2 = np.zeros(n)
    speed = np.where(np.arange(n) % 2 == 0, 4.0, 25.0)  # alternate slow / fast, |a_y| 1
    lat = np.full(n, 1.0)
    gap = np.where(speed > 10, 3.0 * np.sqrt(REF.mean_square[2]), np.sqrt(REF.mean_square[0]))
    s = causal_scale(REF, beta_vm2 + gap, beta_vm2, speed, lat, 0.02)
    slow, fast = speed < 10, speed > 10
    np.testing.assert_allclose(s[slow], 1.0, rtol=1e-9)
    assert s[fast][-1] > 10.0  # 1 + 8·D₃/M₃ · 6/8 = 31 after 6 s there
    lat4 = lat.copy()
    lat4[-1], speed4 = 5.0, speed.copy()  # the last sample: fast, |a_y| 5 (condition 4)
    s4 = causal_scale(REF, beta_vm2 + gap, beta_vm2, speed4, lat4, 0.02)
    assert s4[-1] == pytest.approx(s[fast][-2]) and s4[-1] == s4[:-1].max()


def test_the_online_scale_is_causal_and_skips_what_does_not_count():
    beta_ml, beta_vm2, speed, lat = _drive(2000, 0.002)
    s = causal_scale(REF, beta_ml, beta_vm2, speed, lat, 0.02)
    later = beta_ml.copy()
    later[1000:] += 0.05  # the future changes; the past does not
    s2 = causal_scale(REF, later, beta_vm2, speed, lat, 0.02)
    np.testing.assert_array_equal(s2[:1000], s[:1000])
    assert s2[-1] > s[-1]
    # no ML estimate, standstill, or a condition the source barely saw: not counted
    skip = slice(500, 800)
    for change in ("nan", "standstill", "thin"):
        b, sp, la = beta_ml.copy(), speed.copy(), lat.copy()
        b[skip] = {"nan": np.nan}.get(change, b[skip] + 0.1)
        if change == "standstill":
            sp[skip] = 0.9 * MIN_SPEED
        if change == "thin":  # condition 4: fast and |a_y| > 3, 10 source rows
            sp[skip], la[skip] = 30.0, 5.0
        got = causal_scale(REF, b, beta_vm2, sp, la, 0.02)
        np.testing.assert_array_equal(got[skip], s[499])
        counted = np.r_[0:500, 800:2000]
        ref = causal_scale(REF, beta_ml[counted], beta_vm2[counted], speed[counted],
                           lat[counted], 0.02)  # fmt: skip
        np.testing.assert_array_equal(got[800:], ref[500:], err_msg=change)


def test_the_online_scale_weights_samples_by_the_time_they_stand_for():
    """Every 5th sample at Δt = 5/50 s gives the every-sample scale at the same times
    (a constant gap: exactly)."""
    args = _drive(1000, 0.003, lat_acc=4.0)
    every = causal_scale(REF, *args, 0.02)
    strided = causal_scale(REF, *(a[4::5] for a in args), 0.1)
    np.testing.assert_allclose(strided, every[4::5], rtol=1e-9)


def test_the_stream_counter_equals_the_batch_scale_to_the_bit():
    rng = np.random.default_rng(3)
    n = 3000
    beta_vm2 = rng.normal(0, 0.03, n)
    beta_ml = beta_vm2 + rng.normal(0, 0.003, n)
    beta_ml[rng.random(n) < 0.05] = np.nan
    speed, lat = rng.uniform(0, 30, n), rng.uniform(-6, 6, n)
    batch = causal_scale(REF, beta_ml, beta_vm2, speed, lat, 0.02)
    trust = OnlineTrust(REF)
    stream = [trust.update(*map(float, row), 0.02)
              for row in zip(beta_ml, beta_vm2, speed, lat, strict=True)]  # fmt: skip
    np.testing.assert_array_equal(stream, batch)
    assert batch.max() > 2.0 and (batch == 1.0).any()
    trust.reset()
    assert trust.scale == 1.0 and trust.scales == [1.0] * 4
    assert trust.excess == trust.seconds == [0.0] * 4


def test_the_fitted_sensor_carries_its_online_trust_through_save_and_load(scaled_dir, tmp_path):
    import json

    online = load(scaled_dir / "sensor")
    ref = online.ml_trust
    assert ref is not None and ref.prior_s == 2.0
    stats = online.manifest["fusion_data"]["ml_vmm2_disagreement"]
    assert ref == OnlineReference.from_stats(stats, 2.0)
    assert "ml_mean_square_rad2" in stats  # the fit measured the ML model's own error
    assert ref.ml_mean_square != ref.mean_square
    import shutil

    manifest = json.loads((scaled_dir / "sensor" / "manifest.json").read_text())
    # A manifest from before M_g was kept loads with M_g = D_g (the ratio per condition).
    legacy = json.loads(json.dumps(manifest))
    del legacy["ml_trust"]["ml_mean_square_rad2"]
    legacy["ml_trust"]["overall_rad2"] = 1e-6
    old = tmp_path / "legacy"
    shutil.copytree(scaled_dir / "sensor", old)
    (old / "manifest.json").write_text(json.dumps(legacy))
    assert load(old).ml_trust.ml_mean_square == ref.mean_square
    manifest["ml_trust"]["prior_s"] = -1
    broken = tmp_path / "broken"
    shutil.copytree(scaled_dir / "sensor", broken)
    (broken / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=r"manifest.json.*ml_trust|ml_trust.*manifest.json"):
        load(broken)


@pytest.mark.parametrize("fusion", ["PF", "EF"])
def test_the_online_trust_scales_delta_ml_in_batch_and_stream_alike(scaled_dir, fusion):
    """Batch: variance_ml = max(static scale, s_t) × the model's variance, s_t of the
    recording's own ML/VMM-2 gap; the stream equals it tick by tick."""
    plain = load(scaled_dir / "plain")
    for name, static in (("sensor", 1.0), ("online-scaled", 7.0)):
        online = load(scaled_dir / name)
        rec = synthetic_recording(600, seed=6, noise=0.002)
        ref = batch_estimate(plain, rec, fusion=fusion)
        got = batch_estimate(online, rec, fusion=fusion)
        ok = np.isfinite(ref["variance_ml"])
        speed, lat = rec.inputs[:, IDX["speedometer"]], rec.inputs[:, IDX["lateral_acceleration"]]
        s_t = causal_scale(online.ml_trust, got["beta_ml"], got["beta_vm2"], speed, lat,
                           1 / rec.sample_rate)  # fmt: skip
        np.testing.assert_array_equal(got["ml_trust"], s_t)
        assert s_t[ok].max() > 1.0, "the tiny model disagrees with VMM-2: s_t must rise"
        np.testing.assert_allclose(got["variance_ml"][ok],
                                   np.maximum(static, s_t[ok]) * ref["variance_ml"][ok],
                                   rtol=1e-12)  # fmt: skip
        np.testing.assert_allclose(got["variance_ml_model"][ok], static * ref["variance_ml"][ok],
                                   rtol=1e-12)  # fmt: skip
        sensor = VirtualSensor(online, fusion=fusion)
        stream = estimates_to_arrays(sensor.run(rec.inputs, rec.time))
        rows = np.isfinite(got["beta"]) & np.isfinite(stream["delta_ml"])
        np.testing.assert_allclose(stream["ml_trust"][rows], got["ml_trust"][rows], rtol=1e-5)
        np.testing.assert_allclose(stream["delta_ml"][rows], got["delta_ml"][rows], rtol=1e-5)
        np.testing.assert_allclose(stream["beta"][rows], got["beta"][rows], atol=1e-5)
        sensor.reset()  # a new drive: the same first ticks give the same s_t
        again = estimates_to_arrays(sensor.run(rec.inputs[:200], rec.time[:200]))["ml_trust"]
        np.testing.assert_array_equal(again, stream["ml_trust"][:200])


def test_faulty_ticks_do_not_count_in_the_stream(scaled_dir):
    """A stuck yaw rate (an input fault) for a second: those ticks leave s_t unchanged."""
    online = load(scaled_dir / "sensor")
    rec = synthetic_recording(600, seed=6, noise=0.002)
    x = rec.inputs.copy()
    x[300:350, IDX["yaw_rate"]] = np.nan  # yaw rate missing: INVALID_VALUE
    sensor = VirtualSensor(online, fusion="PF")
    out = estimates_to_arrays(sensor.run(x, rec.time))
    faulty = (out["flags"][300:350] != 0)
    assert faulty.all()
    np.testing.assert_array_equal(out["ml_trust"][300:350], out["ml_trust"][299])


def test_the_prior_is_a_declared_positive_number_of_seconds_or_none(tmp_path):
    from click.testing import CliRunner

    from uahl.cli import main
    from uahl.errors import ConfigError
    from uahl.sensor.fit import FitConfig

    assert FitConfig().ml_trust_prior_s == 2.0 and FitConfig(ml_trust_prior_s=None)
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ConfigError, match="ml_trust_prior_s"):
            FitConfig(ml_trust_prior_s=bad)
    out = CliRunner().invoke(main, ["fit", str(tmp_path), "--out", str(tmp_path / "s"),
                                    "--ml-trust-prior", "0"])  # fmt: skip
    assert out.exit_code == 2 and "--ml-trust-prior" in out.output


def test_the_fit_help_states_the_prior_it_uses():
    from click.testing import CliRunner

    from uahl.cli import main
    from uahl.sensor.ml_trust import PRIOR_S

    out = CliRunner().invoke(main, ["fit", "--help"])
    assert out.exit_code == 0 and f"{PRIOR_S:g} s" in out.output
