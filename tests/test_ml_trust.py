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
from uahl.sensor.estimate import estimates_to_arrays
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
from uahl.sensor.stream import VirtualSensor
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
    assert sum(stats["rows"]) == 40000 - 7
    for ms in stats["mean_square_rad2"]:
        assert ms == pytest.approx((0.5 * DEG) ** 2, rel=0.05)
    both = pooled([stats, stats])
    assert both["rows"] == [2 * r for r in stats["rows"]]
    np.testing.assert_allclose(both["mean_square_rad2"], stats["mean_square_rad2"])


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
    {"mean_square_rad2": [1e-6, 4e-6, 2e-6, None], "rows": [5000, 3000, 4000, 10]}, 2.0)


def _drive(n, gap, speed=4.0, lat_acc=1.0):
    beta_vm2 = np.linspace(-0.05, 0.05, n)
    return beta_vm2 + gap, beta_vm2, np.full(n, speed), np.full(n, lat_acc)


def test_the_reference_leaves_out_thin_conditions_and_weights_the_rest_by_rows():
    assert np.isnan(REF.mean_square[3])  # 10 rows < MIN_ROWS
    assert REF.overall == pytest.approx((5000 * 1e-6 + 3000 * 4e-6 + 4000 * 2e-6) / 12000)
    assert REF.prior == pytest.approx(2.0 * REF.overall)
    with pytest.raises(DataError, match="no condition has"):
        OnlineReference.from_stats({"mean_square_rad2": [1e-6] * 4, "rows": [MIN_ROWS - 1] * 4})
    with pytest.raises(DataError, match="prior_s"):
        OnlineReference.from_stats({"mean_square_rad2": [1e-6] * 4, "rows": [500] * 4}, 0.0)


def test_the_online_scale_follows_the_prior_then_the_drives_own_ratio():
    """A constant gap whose square is r times the condition's reference: after t seconds
    s = (r·D·t + T₀·D̄) / (D·t + T₀·D̄) exactly; s = 1 while the gap is at the reference."""
    D, dt, r = REF.mean_square[0], 0.02, 9.0
    # condition 1 (v ≤ 20 km/h, |a_y| ≤ 3): the reference 1e-6 rad²
    s = causal_scale(REF, *_drive(1000, 3.0 * np.sqrt(D)), dt)
    t = dt * np.arange(1, 1001)
    np.testing.assert_allclose(s, (r * D * t + REF.prior) / (D * t + REF.prior), rtol=1e-12)
    assert s[99] == pytest.approx((r * 2.0 * D + REF.prior) / (2.0 * D + REF.prior))
    np.testing.assert_allclose(causal_scale(REF, *_drive(1000, np.sqrt(D)), dt), 1.0, rtol=1e-12)
    # less disagreement than the source's never raises the trust above it
    assert np.all(causal_scale(REF, *_drive(1000, 0.1 * np.sqrt(D)), dt) == 1.0)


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
    assert batch[-1] > 2.0
    trust.reset()
    assert trust.scale == 1.0 and trust.disagreement == trust.expected == 0.0


def test_the_fitted_sensor_carries_its_online_trust_through_save_and_load(scaled_dir, tmp_path):
    import json

    online = load(scaled_dir / "sensor")
    ref = online.ml_trust
    assert ref is not None and ref.prior_s == 2.0
    stats = online.manifest["fusion_data"]["ml_vmm2_disagreement"]
    assert ref == OnlineReference.from_stats(stats, 2.0)
    manifest = json.loads((scaled_dir / "sensor" / "manifest.json").read_text())
    manifest["ml_trust"]["prior_s"] = -1
    broken = tmp_path / "broken"
    import shutil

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
