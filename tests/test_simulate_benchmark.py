"""The benchmark generator on the small preset: coverage, physical consistency of the
outputs, sensor models, determinism, files, raw streams through uahl.data.sync."""

from dataclasses import replace

import numpy as np
import pytest

from uahl import signals
from uahl.signals import G
from uahl.simulate import BenchmarkConfig, generate_benchmark
from uahl.simulate.benchmark import generate_benchmark_full, plan_scenarios, raw_streams_of
from uahl.simulate.config import DEG, KMH, SimVehicle
from uahl.simulate.drivers import DRIVERS
from uahl.simulate.maneuvers import MANEUVERS

VEH = SimVehicle().params


@pytest.fixture(scope="module")
def small():
    return generate_benchmark_full(BenchmarkConfig.preset("small", seed=7))


def _tiny(**kw):
    base = dict(hours=0.008, maneuver_mix={"slalom": 1.0, "track": 1.0},
                max_scenario_duration=15.0, scenarios_per_recording=2)
    base.update(kw)
    return BenchmarkConfig(**base)


def _cat(recs, key):
    return np.concatenate([r.channel(key) for r in recs])


def test_small_preset_covers_every_maneuver_and_driver_and_some_wet(small):
    specs = small.specs
    assert {s.maneuver for s in specs} == set(MANEUVERS)
    assert {s.driver for s in specs} == set(DRIVERS)
    wet = [s for s in specs if s.wet]
    assert wet and all(0.6 <= s.friction <= 0.7 for s in wet)
    assert all(0.95 <= s.friction <= 1.05 for s in specs if not s.wet)
    total = sum(len(r) for r in small.recordings) / 50.0
    assert total == pytest.approx(small.config.hours * 3600, rel=0.02)
    # Scenarios tile each recording exactly, with their metadata.
    for rec in small.recordings:
        assert rec.scenarios[0].start == 0 and rec.scenarios[-1].stop == len(rec)
        pairs = zip(rec.scenarios[:-1], rec.scenarios[1:], strict=True)
        assert all(a.stop == b.start for a, b in pairs)
        assert len({sc.driver for sc in rec.scenarios}) == 1


def test_no_nan_no_divergence_and_plausible_ranges(small):
    for rec in small.recordings:
        assert np.isfinite(rec.inputs).all() and np.isfinite(rec.target).all()
        for j, ch in enumerate(signals.INPUT_CHANNELS):
            lo, hi = ch.plausible_si
            assert lo <= rec.inputs[:, j].min() and rec.inputs[:, j].max() <= hi, ch.key
        beta = rec.extra["sim_beta"]
        assert np.abs(beta).max() < 16 * DEG  # full lock: asin(l_r/R) = 14°
        speed = rec.extra["sim_speed"]
        assert 1.0 < speed.min() and speed.max() < 45.0  # stop and go crawls at ≥ 1.5 m/s
        assert np.abs(rec.extra["sim_lat_acc_cog"]).max() < 1.05 * G


def test_lateral_acceleration_never_exceeds_the_scenario_friction(small):
    for rec in small.recordings:
        for sc in rec.scenarios:
            ay = np.abs(rec.extra["sim_lat_acc_cog"][sc.start:sc.stop])
            # Quasi-steady limit μ g; the load-sensitive μ lets a lightly loaded tyre
            # exceed μ by a few per cent for a moment.
            assert ay.max() <= 1.08 * sc.friction * G, sc.scenario_id


def test_lateral_acceleration_is_v_times_beta_dot_plus_yaw_rate(small):
    """a_y ≈ v (β̇ + ψ̇) for the truth, and the sensor adds only its own terms."""
    for rec in small.recordings:
        for sc in rec.scenarios:
            s = slice(sc.start, sc.stop)
            v = rec.extra["sim_speed"][s]
            beta = rec.extra["sim_beta"][s]
            r = rec.extra["sim_yaw_rate"][s]
            ay = rec.extra["sim_lat_acc_cog"][s]
            kin = v * (np.gradient(beta, 0.02) + r)
            inner = slice(5, -5)
            err = (ay - kin)[inner]
            assert np.sqrt(np.mean(err**2)) < 0.05 * max(np.abs(ay).max(), 1.0) + 0.05
            # Sensor = CoG a_y + roll/gravity term g sin(φ + bank) (+ small lever-arm terms,
            # bias, noise, quantisation, 25 Hz bandwidth and CAN age).
            meas = rec.channel("lateral_acceleration")[s]
            roll = rec.extra["sim_roll"][s]
            bank = rec.extra["sim_bank"][s]
            if np.abs(ay).max() > 2:
                assert np.corrcoef(roll, ay)[0, 1] > 0.9  # rolls outward (positive, left turn)
            resid = meas - (ay + G * np.sin(roll + bank))
            resid -= np.mean(resid)  # the per-scenario bias
            assert np.sqrt(np.mean(resid**2)) < 0.08 + 0.03 * np.abs(ay).max()
            if np.abs(ay).max() > 3.0:
                slope = np.polyfit(ay, meas, 1)[0]
                assert 1.0 < slope < 1.15, sc.scenario_id  # roll gradient 5°/g: +8.7 %


def test_wheel_speed_differences_are_yaw_rate_times_track(small):
    rec_all = small.recordings
    r = np.concatenate([rec.extra["sim_yaw_rate"] for rec in rec_all])
    v = np.concatenate([rec.extra["sim_vx"] for rec in rec_all])
    ax = np.concatenate([rec.extra["sim_long_acc"] for rec in rec_all])
    coasting = (np.abs(_cat(rec_all, "steering_wheel_angle")) < 90 * DEG) & (np.abs(ax) < 0.5)

    def slope(a, b, mask):
        diff = _cat(rec_all, b) - _cat(rec_all, a)
        x = np.column_stack([r, v, np.ones_like(r)])[mask]  # v: the radius errors
        return np.linalg.lstsq(x, diff[mask], rcond=None)[0]

    # Free-rolling front axle (coasting, small steer): kinematics alone; a left turn
    # (r > 0) speeds the right wheel up. Under braking the unloaded inner wheel slips more.
    front = slope("wheel_speed_fl", "wheel_speed_fr", coasting)
    assert front[0] == pytest.approx(VEH.track_front, rel=0.03)
    assert abs(front[1]) < 0.03
    # Driven rear axle with an open differential: equal torque, so the unloaded inner wheel
    # slips more and the difference falls a few per cent short of r·T_r — the real sample
    # shows the same (1.32 m for a 1.43 m track, its README).
    rear = slope("wheel_speed_rl", "wheel_speed_rr", np.ones_like(r, bool))
    assert 0.85 * VEH.track_rear < rear[0] < 1.0 * VEH.track_rear


def test_speedometer_reads_high_within_eu_75_443(small):
    v_shown = _cat(small.recordings, "speedometer")
    v_true = np.concatenate([rec.extra["sim_speed"] for rec in small.recordings])
    assert np.all(v_shown >= v_true - 1e-9)
    assert np.all(v_shown - v_true <= 0.1 * v_true + 4 * KMH + 1e-9)
    assert np.mean(v_shown - v_true) > 0.3 * KMH


def test_signals_are_quantised_like_the_real_sample(small):
    rec = small.recordings[0]
    for key, step in (("yaw_rate", 1.28 * DEG), ("lateral_acceleration", 0.075),
                      ("wheel_speed_fl", 0.05 * KMH), ("speedometer", 0.0625 * KMH)):
        q = rec.channel(key) / step
        assert np.abs(q - np.round(q)).max() < 1e-6, key
    # The 40 ms speedometer message repeats over 50 Hz rows; steering (10 ms) rarely.
    changes = np.mean(np.diff(rec.channel("speedometer")) != 0)
    assert changes < 0.6


def test_reference_sideslip_is_correvit_like(small):
    target = np.concatenate([rec.target for rec in small.recordings])
    beta = np.concatenate([rec.extra["sim_beta"] for rec in small.recordings])
    speed = np.concatenate([rec.extra["sim_speed"] for rec in small.recordings])
    err = np.rad2deg(target - beta)
    # ±0.1° accuracy class at speed; the chain's latency adds a little in fast transients.
    fast = speed > 5.0
    assert 0.01 < np.sqrt(np.mean(err[fast] ** 2)) < 0.1
    # Slower, the velocity error per component (white floor and band-limited part) is a
    # larger angle: σ_β ≈ σ_v / v.
    sensors = small.config.sensors
    sigma_v = np.hypot(sensors.correvit_velocity_noise, sensors.correvit_band_noise)
    slow = ~fast
    ratio = err[slow] / np.rad2deg(sigma_v / speed[slow])
    assert 0.5 < np.sqrt(np.mean(ratio**2)) < 1.5
    assert np.abs(err[fast]).max() < 1.0


def test_sign_conventions_are_iso(small):
    rec_all = small.recordings
    r = np.concatenate([rec.extra["sim_yaw_rate"] for rec in rec_all])
    turning = np.abs(r) > 0.2
    assert np.mean(np.sign(_cat(rec_all, "yaw_rate")[turning]) == np.sign(r[turning])) > 0.99
    assert np.mean(np.sign(_cat(rec_all, "lateral_acceleration")[turning])
                   == np.sign(r[turning])) > 0.97
    assert np.mean(np.sign(_cat(rec_all, "steering_wheel_angle")[turning])
                   == np.sign(r[turning])) > 0.95


def test_deterministic_for_a_seed_and_different_for_another():
    # One open-loop and one closed-loop scenario of 10.8 s each: cheap, both paths.
    cfg = _tiny(seed=3, hours=0.006, maneuver_mix={"step_steer": 1.0, "track": 1.0})
    a = generate_benchmark(cfg)
    b = generate_benchmark(cfg)
    c = generate_benchmark(replace(cfg, seed=4))
    assert {sc.maneuver for r in a for sc in r.scenarios} == {"step_steer", "track"}
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.inputs, y.inputs)
        np.testing.assert_array_equal(x.target, y.target)
        assert x.scenarios == y.scenarios
    assert not np.array_equal(a[0].inputs[:100], c[0].inputs[:100])
    # The plan alone is reproducible and covers the mix.
    assert plan_scenarios(_tiny(seed=3)) == plan_scenarios(_tiny(seed=3))


def test_files_and_manifest_round_trip_with_the_dataset_sign(tmp_path, small):
    from uahl.data.io import load_dataset
    from uahl.data.manifest import read_manifest
    from uahl.simulate.benchmark import write_benchmark

    subset = replace(small, recordings=small.recordings[:2])
    write_benchmark(subset, tmp_path)
    manifest = read_manifest(tmp_path)
    assert manifest.seed == 7 and manifest.vehicle["params"]["lr"] == VEH.lr
    loaded = load_dataset(tmp_path)
    for rec, back in zip(subset.recordings, loaded, strict=True):
        assert back.scenarios == rec.scenarios
        np.testing.assert_allclose(back.inputs, rec.inputs, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(back.target, rec.target, rtol=1e-10, atol=1e-12)
    import pandas as pd

    frame = pd.read_csv(tmp_path / manifest.recordings[0].file)
    left = subset.recordings[0].extra["sim_lat_acc_cog"] > 2.0
    if left.any():
        assert np.all(frame["LatAcc_obd"].to_numpy()[left] < 0)  # dataset sign


def test_a_rewrite_that_fails_midway_leaves_no_stale_manifest(tmp_path, small, monkeypatch):
    import uahl.data.io
    from uahl.data.manifest import MANIFEST_NAME
    from uahl.simulate.benchmark import write_benchmark

    subset = replace(small, recordings=small.recordings[:2])
    write_benchmark(subset, tmp_path)
    assert (tmp_path / MANIFEST_NAME).is_file()
    calls = []
    original = uahl.data.io.write_revsted

    def fail_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return original(*args, **kwargs)

    monkeypatch.setattr(uahl.data.io, "write_revsted", fail_second)
    with pytest.raises(OSError):
        write_benchmark(subset, tmp_path)
    # The first file is new, the second old: without a manifest nobody pairs them.
    assert not (tmp_path / MANIFEST_NAME).exists()


def test_raw_streams_sync_back_to_the_50hz_rows():
    """Closest-preceding sync + Eq. 16 lever arm (uahl.data.sync) on the raw streams
    reproduces the 50 Hz CAN rows and the CoG reference exactly, through the signal chain:
    the ADMA's 100 Hz rows hold the Correvit's latest 500 Hz sample, the 50 Hz rows the
    ADMA's latest row."""
    from uahl.data.sync import correvit_to_cog, sideslip_from_velocity, sync_to_reference

    cfg = _tiny(seed=5, raw_streams=True)
    bench = generate_benchmark_full(cfg)
    cx, cy, cz = cfg.sensors.correvit_position
    for rec in bench.recordings:
        raw = raw_streams_of(rec, bench.simulated)
        assert np.median(np.diff(raw["correvit"]["time"])) == pytest.approx(0.002, rel=1e-3)
        assert np.median(np.diff(raw["imu"]["time"])) == pytest.approx(0.01, rel=1e-3)
        correvit = np.column_stack([raw["correvit"]["vx_poi"], raw["correvit"]["vy_poi"]])
        adma_held = np.column_stack([raw["imu"]["ext_vel_x"], raw["imu"]["ext_vel_y"]])
        # The ADMA's copy is the Correvit's sample that had arrived at its acquisition time.
        acquired = raw["imu"]["time"] - cfg.sensors.adma_latency
        at_adma = sync_to_reference(acquired, {"c": (raw["correvit"]["time"], correvit)},
                                    before_first="nan")["c"]
        seen = np.isfinite(at_adma).all(axis=1)
        assert seen[5:].all()
        np.testing.assert_array_equal(at_adma[seen], adma_held[seen])
        streams = {
            "correvit": (raw["imu"]["time"], adma_held),
            "imu_yaw": (raw["imu"]["time"], raw["imu"]["yaw_rate"]),
        }
        for key in signals.INPUT_KEYS:
            group = "wheel_speeds" if key.startswith("wheel_speed") else key
            streams[key] = (raw[f"can_{group}"]["time"], raw[f"can_{group}"][key])
        synced = sync_to_reference(rec.time, streams, before_first="nan")
        # Only the first row of each recording precedes a stream's first sample.
        ok = np.ones(len(rec), bool)
        for values in synced.values():
            ok &= np.isfinite(values).reshape(len(rec), -1).all(axis=1)
        assert ok[1:].all() and ok.sum() >= len(rec) - 1
        for key in signals.INPUT_KEYS:
            np.testing.assert_array_equal(synced[key][ok], rec.channel(key)[ok])
        v_cog = correvit_to_cog(synced["correvit"], synced["imu_yaw"],
                                np.array([-cx, -cy, -cz]))
        np.testing.assert_allclose(sideslip_from_velocity(v_cog)[ok], rec.target[ok],
                                   atol=1e-12)
        # The lever arm matters: without it β would be off by ψ̇ x / v.
        beta_poi = np.arctan2(synced["correvit"][:, 1], synced["correvit"][:, 0])
        assert np.abs(beta_poi - rec.target)[ok].max() > 0.1 * DEG


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_default_benchmark_meets_the_issue_targets(seed):
    """≈ 5 h in ReV-StED's shape and inside its car's envelope: Table 2's condition shares
    and the |β| > 7.5° tail inside the issue's ranges; steering within ±630°, |β| ≤ 16°,
    |a_y| ≤ 8.6 m/s², |ψ̇| ≤ 70 °/s, mean speedometer 17–23 km/h, at most 100 km/h; no
    spin; the mix as configured (≈ 1 min CPU per seed)."""
    from uahl.data.conditions import TARGET_RANGES, condition_shares
    from uahl.data.inspect import envelope

    cfg = BenchmarkConfig.preset("default", seed=seed)
    bench = generate_benchmark_full(cfg, workers=2)
    recs = bench.recordings
    hours = sum(len(r) for r in recs) / 50 / 3600
    assert hours == pytest.approx(5.0, rel=0.01)
    shares = condition_shares(recs).as_dict()
    for key, (lo, hi) in TARGET_RANGES.items():
        assert lo <= shares[key] <= hi, (key, shares[key])
    assert all(np.isfinite(r.inputs).all() for r in recs)
    env = {k: max(abs(lo), abs(hi)) for k, (lo, hi) in envelope(recs).items()}
    assert env["steering_wheel_angle"] <= 630.0 and env["beta"] <= 16.0
    assert env["lateral_acceleration"] <= 8.6 and env["yaw_rate"] <= 70.0
    assert 17.0 <= env["mean_speed"] <= 23.0 and env["max_speed"] <= 100.0
    # Full-lock circles reach the kinematic asin(l_r/R) = 14°; a spin would go beyond.
    assert max(np.abs(r.extra["sim_beta"]).max() for r in recs) < 16 * DEG
    assert min(r.extra["sim_vx"].min() for r in recs) > 0.5
    assert len(bench.guard) <= 3  # re-drawn or dropped: rare, and each one noted
    share = {}
    for r in recs:
        for sc in r.scenarios:
            share[sc.maneuver] = share.get(sc.maneuver, 0) + sc.n_samples
    total = sum(share.values())
    norm = sum(cfg.maneuver_mix.values())
    for m, w in cfg.maneuver_mix.items():
        assert share[m] / total == pytest.approx(w / norm, abs=0.01)


def test_can_messages_older_than_the_ring_buffer_are_refused_not_clipped():
    from uahl.simulate.config import SensorParams

    slow = SensorParams(can_periods={**SensorParams().can_periods, "speedometer": 0.1})
    with pytest.raises(ValueError, match="ring buffer"):
        generate_benchmark(_tiny(hours=0.003, maneuver_mix={"step_steer": 1.0}, sensors=slow))


@pytest.mark.slow
def test_results_do_not_depend_on_the_number_of_worker_processes():
    """32 scenarios make two batches, so two processes really share the work (≈ 15 s)."""
    cfg = _tiny(seed=9, hours=0.08, maneuver_mix={"slalom": 1.0, "step_steer": 1.0},
                max_scenario_duration=10.0)
    specs = plan_scenarios(cfg)
    assert len(specs) >= 32
    one = generate_benchmark_full(cfg, workers=1).recordings
    two = generate_benchmark_full(cfg, workers=2).recordings
    assert [r.name for r in one] == [r.name for r in two]
    for x, y in zip(one, two, strict=True):
        np.testing.assert_array_equal(x.inputs, y.inputs)
        np.testing.assert_array_equal(x.target, y.target)
        assert x.scenarios == y.scenarios
