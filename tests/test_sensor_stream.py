"""Streaming sensor = batch evaluation on clean data; rolling forecast; asynchronous bus."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from helpers.sensor import (
    assert_estimates_match,
    batch_reference,
    clean_recording,
    make_bundle,
    sample_dir,
)
from uahl.data.io import read_recording
from uahl.data.sync import sync_to_reference
from uahl.errors import ConfigError, DataError
from uahl.sensor.estimate import estimates_to_arrays
from uahl.sensor.faults import FAULT_FLAGS, Flag
from uahl.sensor.stream import VirtualSensor
from uahl.signals import DEG, INPUT_KEYS

KEYS = ("beta", "variance", "beta_ml", "delta_ml", "variance_ml", "beta_vm1", "delta_vm1",
        "beta_vm2", "delta_vm2")  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def bundle():
    return make_bundle()


def _assert_equals_batch(bundle, rec, backend="torch"):
    ref = batch_reference(bundle, rec)
    got = estimates_to_arrays(VirtualSensor(bundle, backend=backend).run(rec.inputs, rec.time))
    rows = np.isfinite(ref["beta"])
    assert rows.sum() > 0.8 * (len(rec) - bundle.window.encoder_length)
    assert_estimates_match(got, ref, KEYS, beta_atol=1e-5, rtol=1e-5)
    assert not np.any(got["flags"][rows] & int(FAULT_FLAGS)), "a clean tick was flagged"
    cold = ~rows[: bundle.window.encoder_length - 1]
    assert np.all(got["flags"][: bundle.window.encoder_length - 1][cold] & Flag.COLD_START)
    assert np.all(np.isfinite(got["beta"])) and np.all(got["variance"] > 0)
    return got, ref


def test_stream_equals_batch_on_a_simulated_recording(bundle):
    got, ref = _assert_equals_batch(bundle, clean_recording())
    # A cold start answers with VMM-2 and a raised variance.
    first = slice(0, bundle.window.encoder_length - 1)
    np.testing.assert_allclose(got["beta"][first], ref["beta_vm2"][first], rtol=1e-12)
    assert np.all(got["variance"][first] >= (1.0 * DEG) ** 2)


def test_stream_equals_batch_on_the_real_sample(bundle):
    folder = sample_dir()
    if folder is None:
        pytest.skip("ReV-StED sample not found beside the repository (shared/data)")
    rec = read_recording(folder / "OBD_Sample.csv")
    _assert_equals_batch(bundle, rec)


def test_deep_fusion_runs_per_tick_in_numpy_and_equals_the_batch_reference(bundle, monkeypatch):
    """The sensor's DF path per tick is DF's numpy form, never ``DeepFusion.predict`` (the
    slow path), and it gives the batch reference's estimates."""
    from uahl.fusion import H_COLUMNS, DeepFusion, fitted

    rec = clean_recording(1200, seed=4)
    ref = batch_reference(bundle, rec)
    rows = np.isfinite(ref["beta_ml"])
    X = np.column_stack([ref[c] for c in H_COLUMNS])[rows]
    df = DeepFusion(epochs=3, batch_size=256).fit(X, rec.target[rows]).recalibrate(
        X, rec.target[rows])  # fmt: skip
    df_bundle = SimpleNamespace(**{**vars(bundle), "fusions": {"DF": fitted("DF", df)}})
    sensor = VirtualSensor(df_bundle)

    def slow_path(*_args, **_kwargs):
        raise AssertionError("the sensor called DeepFusion's batch prediction per tick")

    with monkeypatch.context() as m:
        m.setattr(DeepFusion, "predict", slow_path)
        m.setattr(DeepFusion, "_predict_mean_var", slow_path)
        got = estimates_to_arrays(sensor.run(rec.inputs, rec.time))
    want = batch_reference(df_bundle, rec)
    has = np.isfinite(want["beta"])
    assert np.all(np.isfinite(got["beta_fused"][has]))
    np.testing.assert_allclose(got["beta"][has], want["beta"][has], rtol=0, atol=1e-5)
    np.testing.assert_allclose(got["variance"][has], want["variance"][has], rtol=1e-5)


def test_the_named_fusion_is_the_one_that_runs(bundle):
    """The stand-in bundle's two fusions differ: the chosen one must be what runs."""
    rec = clean_recording(300)
    beta = {}
    for name in ("DF", "LIN"):
        est = VirtualSensor(bundle, fusion=name).run(rec.inputs, rec.time)
        assert {e.fusion for e in est} == {name}
        got, ref = estimates_to_arrays(est), batch_reference(bundle, rec, name)
        rows = np.isfinite(ref["beta"])
        assert_estimates_match(got, ref, ("beta", "variance"), rows=rows, beta_atol=1e-5,
                               rtol=1e-5)  # fmt: skip
        beta[name] = got["beta"][rows]
    assert np.max(np.abs(beta["DF"] - beta["LIN"])) > 0.1 * DEG


def test_unknown_fusion_backend_and_short_samples_are_refused(bundle):
    with pytest.raises(ConfigError, match="unknown fusion"):
        VirtualSensor(bundle, fusion="nope")
    with pytest.raises(ConfigError, match="backend"):
        VirtualSensor(bundle, backend="tensorflow")
    with pytest.raises(DataError, match="9 input values"):
        VirtualSensor(bundle).step([1.0, 2.0])


def test_mapping_samples_equal_array_samples(bundle):
    rec = clean_recording(120)
    a = VirtualSensor(bundle).run(rec.inputs, rec.time)
    s = VirtualSensor(bundle)
    b = [s.step({"time": t, **dict(zip(INPUT_KEYS, x, strict=True))})
         for t, x in zip(rec.time, rec.inputs, strict=True)]  # fmt: skip
    assert [e.beta for e in a] == [e.beta for e in b]


def _forecast_reference(bundle, rec):
    """All F+1 outputs of every window (batch, horizon "all"), by window end row."""
    from uahl.data.windows import WindowDataset

    w = bundle.window
    ds = WindowDataset([rec], encoder_length=w.encoder_length, context_length=w.context_length,
                       forecast_length=w.forecast_length, normalizer=bundle.normalizer)  # fmt: skip
    batch = ds.get_batch(np.arange(len(ds)))
    pred = bundle.ml_model.predict({"x_enc": batch["x_enc"], "x_dec": batch["x_dec"]})
    return ds.row_t, pred.beta.double().numpy(), pred.variance.double().numpy()


@pytest.mark.parametrize(("every", "delay"), [(2, 0), (5, 0), (3, 2)])
def test_rolling_forecast_uses_the_age_of_the_last_window(bundle, every, delay):
    rec = clean_recording(300)
    rows, beta_all, var_all = _forecast_reference(bundle, rec)
    by_row = {int(r): i for i, r in enumerate(rows)}
    got = estimates_to_arrays(
        VirtualSensor(bundle, ml_every=every, ml_delay=delay).run(rec.inputs, rec.time)
    )
    checked = 0
    for tick in range(len(rec)):
        age = int(got["ml_age"][tick])
        if age < 0 or (tick - age) not in by_row:
            continue
        assert delay <= age <= delay + every - 1
        i = by_row[tick - age]
        assert got["beta_ml"][tick] == pytest.approx(beta_all[i, age], abs=1e-6)
        assert got["variance_ml"][tick] == pytest.approx(var_all[i, age], rel=1e-5)
        assert bool(got["flags"][tick] & Flag.ML_FORECAST) == (age > 0)
        checked += 1
    assert checked > 0.8 * (len(rec) - bundle.window.encoder_length - delay)
    assert np.all(np.isfinite(got["beta"]))


def test_a_result_older_than_the_horizon_is_not_used(bundle):
    w = bundle.window
    rec = clean_recording(300)
    s = VirtualSensor(bundle, ml_every=w.forecast_length + 3)
    got = estimates_to_arrays(s.run(rec.inputs, rec.time))
    stale = got["ml_age"] < 0
    after = np.arange(len(rec)) >= w.encoder_length
    assert np.any(stale & after)
    assert np.all(got["flags"][stale & after] & Flag.ML_FALLBACK)
    np.testing.assert_array_equal(got["beta"][stale & after], got["beta_vm2"][stale & after])


def test_error_cost_of_running_the_model_every_kth_tick(bundle):
    """k = 1 is the batch; k = 2, 5 fuse the forecasts of the last window: every fused β is
    the fusion of the batch forecast at its age, so the reported cost is the forecasts'."""
    rec = clean_recording(800, seed=3)
    rows, beta_all, var_all = _forecast_reference(bundle, rec)
    by_row = {int(r): i for i, r in enumerate(rows)}
    fusion = bundle.fusions[bundle.default_fusion]
    mae = {}
    for k in (1, 2, 5):
        got = estimates_to_arrays(VirtualSensor(bundle, ml_every=k).run(rec.inputs, rec.time))
        ticks = np.flatnonzero(got["ml_age"] >= 0)
        assert np.all(got["ml_age"][ticks] < k)
        mae[k] = float(np.mean(np.abs(got["beta"][ticks] - rec.target[ticks]))) / DEG
        age = got["ml_age"][ticks]
        known = np.array([t - a in by_row for t, a in zip(ticks, age, strict=True)])
        assert known.mean() > 0.95
        ticks, age = ticks[known], age[known]
        window = np.array([by_row[t - a] for t, a in zip(ticks, age, strict=True)])
        comps = {key: got[key][ticks] for key in KEYS}
        comps["beta_ml"] = beta_all[window, age]
        comps["delta_ml"] = np.minimum(var_all[window, age], DEG**2)
        h = np.column_stack([comps[c] for c in fusion.columns])
        np.testing.assert_allclose(got["beta"][ticks], fusion.estimator.predict(h), rtol=0,
                                   atol=1e-6)
    print(f"MAE (deg) by model period k: {mae}")
    ref = batch_reference(bundle, rec)
    rows = np.isfinite(ref["beta"])
    assert mae[1] == pytest.approx(float(np.mean(np.abs(ref["beta"][rows] - rec.target[rows])))
                                   / DEG, rel=0.02)  # fmt: skip
    assert mae[2] <= 1.05 * mae[1] and mae[5] <= 1.05 * mae[1]  # 1.001, 0.998 measured


def test_push_samples_on_the_tick_by_the_closest_preceding_rule(bundle):
    """Channels at their own rates and offsets = uahl.data.sync on the 50 Hz tick."""
    rec = clean_recording(400)
    rng = np.random.default_rng(0)
    ticks = rec.time
    streams = {}
    for j, key in enumerate(INPUT_KEYS):
        rate = rng.choice([50.0, 100.0, 200.0])
        t = np.arange(ticks[0] - 0.05, ticks[-1] + 0.001, 1.0 / rate) + rng.uniform(0, 0.004)
        streams[key] = (t, np.interp(t, ticks, rec.inputs[:, j]))
    synced = sync_to_reference(ticks[5:], streams)
    expected = np.column_stack([synced[k] for k in INPUT_KEYS])
    want = VirtualSensor(bundle).run(expected, ticks[5:])
    s = VirtualSensor(bundle)
    events = sorted((float(t), k, float(v)) for k, (ts, vs) in streams.items()
                    for t, v in zip(ts, vs, strict=True))  # fmt: skip
    got, e = [], 0
    for t_tick in ticks[5:]:
        while e < len(events) and events[e][0] <= t_tick + 0.003:  # some arrive early
            s.push(events[e][1], events[e][2], events[e][0])
            e += 1
        got.append(s.tick(t_tick))
    assert [g.beta for g in got] == [w.beta for w in want]
    assert not any(g.flags & (Flag.LATE | Flag.STALE_CHANNEL | Flag.OUT_OF_ORDER) for g in got)


def test_push_flags_late_duplicate_and_out_of_order_updates(bundle):
    rec = clean_recording(200)
    s = VirtualSensor(bundle)
    for i in range(100):
        for j, key in enumerate(INPUT_KEYS):
            s.push(key, rec.inputs[i, j], rec.time[i])
        est = s.tick(rec.time[i])
    s.push("yaw_rate", 0.1, rec.time[99])  # duplicate
    assert s.tick(rec.time[99] + 0.02).flags & Flag.DUPLICATE
    s.push("yaw_rate", 0.1, rec.time[50])  # older than the current value
    assert s.tick(rec.time[99] + 0.04).flags & Flag.OUT_OF_ORDER
    s.push("yaw_rate", 0.1, rec.time[99] + 0.03)  # after its tick ran: late, used from now
    est = s.tick(rec.time[99] + 0.12)
    assert est.flags & Flag.LATE and est.flags & Flag.STALE_CHANNEL  # others are old now
    assert math.isfinite(est.beta)
    with pytest.raises(DataError, match="unknown channel"):
        s.push("speed", 1.0, 0.0)


def _push_run(sensor, rec, rows):
    out = []
    for i in rows:
        for j, key in enumerate(INPUT_KEYS):
            sensor.push(key, rec.inputs[i, j], rec.time[i])
        out.append(sensor.tick(rec.time[i]))
    return estimates_to_arrays(out)


def test_a_long_gap_in_push_mode_keeps_the_pushed_updates(bundle):
    """60 ticks without any update (longer than max_gap_ticks): from the restart on, the
    sensor equals a fresh one fed from the restart row, and uses the pushed updates."""
    rec = clean_recording(300)
    rows = [i for i in range(len(rec)) if not 100 <= i < 160]
    got = _push_run(VirtualSensor(bundle), rec, rows)
    k = rows.index(160)
    assert got["flags"][k] & Flag.RESTART and got["flags"][k] & Flag.COLD_START
    assert not got["flags"][k] & Flag.STALE_CHANNEL  # the updates after the gap are used
    fresh = _push_run(VirtualSensor(bundle), rec, range(160, len(rec)))
    for key in fresh:
        if key != "flags":
            np.testing.assert_array_equal(got[key][k:], fresh[key], err_msg=key)
    np.testing.assert_array_equal(got["flags"][k:] & ~int(Flag.RESTART), fresh["flags"])
    assert fresh["flags"][-1] == 0 and math.isfinite(got["beta"][-1])
