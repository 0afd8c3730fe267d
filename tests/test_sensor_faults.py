"""Each fault kind against a clean run of the same recording.

For every fault: β and its variance are never NaN; the ticks of the fault carry the
fault's flag and a variance at least the clean run's; while the ML window is invalid the
answer is VMM-2's (ML_FALLBACK); one window length after the fault ends the estimate is
the clean run's again (flags clear, β within 0.01°). The error against the truth during
the fault is measured and bounded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from helpers.sensor import clean_recording, make_bundle
from uahl.physics.params import VehicleParams
from uahl.sensor.estimate import estimates_to_arrays
from uahl.sensor.faults import FAULT_FLAGS, FaultConfig, Flag, InputGuard
from uahl.sensor.stream import VirtualSensor
from uahl.signals import (
    DEG,
    I_LAT_ACC,
    I_SPEEDOMETER,
    I_STEERING,
    I_WHEEL_FL,
    I_WHEELS,
    I_YAW_RATE,
    INPUT_KEYS,
    N_INPUTS,
)  # fmt: skip

N = 360
A = 120  # first faulty row


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def bundle():
    return make_bundle()


@pytest.fixture(scope="module")
def clean(bundle):
    rec = clean_recording(N, seed=1)
    return rec, estimates_to_arrays(VirtualSensor(bundle).run(rec.inputs, rec.time))


@dataclass
class Outcome:
    during_mae_deg: float
    clean_mae_deg: float
    vmm2_mae_deg: float
    max_var_ratio: float


def _check(bundle, rec, clean, got, start, stop, flag, *, fallback=True, row_of=None,
           fault=None):  # fmt: skip
    """The shared assertions; ``row_of[i]``: row of the clean run for the faulty tick i;
    ``fault``: the ticks on which the fault is present and detectable (default: the rows
    ``start`` … ``stop − 1``): each carries ``flag`` and a raised variance."""
    L = bundle.window.encoder_length
    row_of = np.arange(len(got["beta"])) if row_of is None else np.asarray(row_of)
    assert np.all(np.isfinite(got["beta"])) and np.all(np.isfinite(got["variance"]))
    assert np.all(got["variance"] > 0)
    rows = row_of
    during = (rows >= start) & (rows < stop)
    fault = during if fault is None else np.asarray(fault)
    assert np.any(fault)
    flags = got["flags"][fault]
    assert np.all(flags & flag), f"{flag!r} missing on fault ticks {np.flatnonzero(fault)}"
    assert np.all(flags & Flag.RAISED_UNCERTAINTY)
    c_var, c_beta = clean["variance"][rows], clean["beta"][rows]
    assert np.all(got["variance"][fault] >= c_var[fault] * (1 - 1e-12))
    if fallback:
        fb = got["flags"] & int(Flag.ML_FALLBACK) > 0
        assert np.any(fb & (rows >= start))
        np.testing.assert_allclose(got["beta"][fb & (rows >= L)], got["beta_vm2"][fb & (rows >= L)])
    after = rows >= stop + L
    assert np.any(after)
    assert not np.any(got["flags"][after] & int(FAULT_FLAGS)), "not recovered within L ticks"
    np.testing.assert_allclose(got["beta"][after], c_beta[after], atol=0.01 * DEG)
    np.testing.assert_allclose(got["variance"][after], c_var[after], rtol=0.02)
    truth = rec.target[rows]
    window = (during | ((rows >= stop) & (rows < stop + L))) & (rows >= L)

    def mae(beta):
        return float(np.mean(np.abs(beta[window] - truth[window]))) / DEG

    out = Outcome(mae(got["beta"]), mae(c_beta), mae(got["beta_vm2"]),
                  float(np.max(got["variance"][window] / c_var[window])))  # fmt: skip
    print(f"{flag.names()}: {out}")
    # During a fault the sensor answers with VMM-2 or with the fusion of repaired inputs:
    # no worse than the worse of VMM-2 and the clean run on the same ticks (+ 0.01°).
    assert out.during_mae_deg <= max(out.clean_mae_deg, out.vmm2_mae_deg) + 0.01
    return out


def _run(bundle, inputs, time, **kw):
    return estimates_to_arrays(VirtualSensor(bundle, **kw).run(inputs, time))


@pytest.mark.parametrize("n", [1, pytest.param(10, marks=pytest.mark.slow), 50])
def test_missing_ticks_hold_the_inputs(bundle, clean, n):
    rec, ref = clean
    s = VirtualSensor(bundle)
    est = [s.step(None, t) if A <= i < A + n else s.step(x, t)
           for i, (x, t) in enumerate(zip(rec.inputs, rec.time, strict=True))]  # fmt: skip
    got = estimates_to_arrays(est)
    assert np.all(got["flags"][A : A + n] & Flag.MISSING_TICK)
    _check(bundle, rec, ref, got, A, A + n, Flag.MISSING_TICK,
           fallback=n > FaultConfig().max_bad_rows)  # fmt: skip


@pytest.mark.parametrize("n", [1, pytest.param(10, marks=pytest.mark.slow), 50])
def test_skipped_ticks_are_bridged(bundle, clean, n):
    rec, ref = clean
    keep = np.r_[0:A, A + n : N]
    got = _run(bundle, rec.inputs[keep], rec.time[keep])
    assert got["flags"][A] & Flag.GAP_FILLED
    _check(bundle, rec, ref, got, A, A + n + 1, Flag.GAP_FILLED,
           fallback=n > FaultConfig().max_bad_rows, row_of=keep)  # fmt: skip


def test_a_gap_longer_than_the_limit_restarts(bundle, clean):
    """After the gap the sensor is a fresh one started at the restart row."""
    rec, ref = clean
    keep = np.r_[0:A, A + 60 : N]
    got = _run(bundle, rec.inputs[keep], rec.time[keep])
    assert got["flags"][A] & Flag.RESTART and got["flags"][A] & Flag.COLD_START
    fresh = _run(bundle, rec.inputs[A + 60 :], rec.time[A + 60 :])
    for key in fresh:
        if key != "flags":
            np.testing.assert_array_equal(got[key][A:], fresh[key], err_msg=key)
    np.testing.assert_array_equal(got["flags"][A:] & ~int(Flag.RESTART), fresh["flags"])
    assert not np.any(got["flags"][A + 1 :] & Flag.RESTART)


_SWEEP = (I_YAW_RATE, I_STEERING, I_LAT_ACC)  # NaN in the other channels: slow


@pytest.mark.parametrize(
    ("channel", "value"),
    [(j, np.nan) if j in _SWEEP else pytest.param(j, np.nan, marks=pytest.mark.slow)
     for j in range(N_INPUTS)]
    + [(I_YAW_RATE, np.inf), (I_WHEEL_FL, -np.inf), (I_STEERING, 1e6)],
)  # fmt: skip
def test_non_finite_values_in_any_channel(bundle, clean, channel, value):
    rec, ref = clean
    x = rec.inputs.copy()
    x[A : A + 10, channel] = value
    got = _run(bundle, x, rec.time)
    assert np.all(got["flags"][A : A + 10] & Flag.INVALID_VALUE)
    _check(bundle, rec, ref, got, A, A + 10, Flag.INVALID_VALUE)


@pytest.mark.parametrize("channel", [I_YAW_RATE, I_LAT_ACC, I_STEERING])
def test_a_stuck_channel(bundle, clean, channel):
    rec, ref = clean
    x = rec.inputs.copy()
    x[A : A + 100, channel] = x[A, channel]
    got = _run(bundle, x, rec.time)
    # Row A + k repeats row A for the k-th time: stuck once k reaches stuck_ticks − 1.
    ticks = np.arange(N)
    detected = (ticks >= A + FaultConfig().stuck_ticks - 1) & (ticks < A + 100)
    assert not np.any(got["flags"][: A + FaultConfig().stuck_ticks - 1] & Flag.STUCK)
    _check(bundle, rec, ref, got, A, A + 100, Flag.STUCK, fault=detected)


@pytest.mark.parametrize(
    ("channel", "size"),
    [(I_YAW_RATE, 1.0), (I_STEERING, 3.0), (I_LAT_ACC, -15.0), (I_WHEEL_FL, 20.0)],
)
def test_a_spike(bundle, clean, channel, size):
    rec, ref = clean
    x = rec.inputs.copy()
    x[A, channel] += size
    got = _run(bundle, x, rec.time)
    assert got["flags"][A] & Flag.SPIKE
    _check(bundle, rec, ref, got, A, A + 1, Flag.SPIKE, fallback=False)


def _fallback_variance(got, config: FaultConfig, dt: float = 0.02):
    """The fallback rule, replayed from a run's outputs: max(inflation · δ_vm2, floor²,
    inflation · v̄), v̄ the 1 s running mean of the variance of the clean ticks before;
    also which of the three terms is the largest at each tick (0, 1, 2; −1: no fallback)."""
    floor = np.radians(config.fallback_floor_deg) ** 2
    n = len(got["beta"])
    want, binding = np.full(n, np.nan), np.full(n, -1)
    clean_mean = None
    for i, flags in enumerate(got["flags"]):
        if flags & Flag.ML_FALLBACK:
            recent = 0.0 if clean_mean is None else config.fallback_inflation * clean_mean
            terms = (config.fallback_inflation * got["delta_vm2"][i], floor, recent)
            want[i], binding[i] = max(terms), int(np.argmax(terms))
        elif not flags & FAULT_FLAGS:
            v = got["variance"][i]
            clean_mean = v if clean_mean is None else (1 - dt) * clean_mean + dt * v
    return want, binding


@pytest.mark.parametrize(
    ("inflation", "floor_deg", "fusion", "term"),
    [(4.0, 1.0, "DF", "floor"), (9.0, 0.02, "DF", "delta_vm2"),
     (1.0, 0.02, "LIN", "recent clean")],  # LIN: a clean variance above δ_vm2
)  # fmt: skip
def test_the_fallback_variance_rule(bundle, clean, inflation, floor_deg, fusion, term):
    """A cold start, then 10 NaN yaw rates: every fallback tick's variance is the rule's,
    and each of its three terms decides it somewhere."""
    rec, _ = clean
    config = FaultConfig(fallback_inflation=inflation, fallback_floor_deg=floor_deg)
    x = rec.inputs.copy()
    x[A : A + 10, I_YAW_RATE] = np.nan
    got = _run(bundle, x, rec.time, faults=config, fusion=fusion)
    fb = got["flags"] & int(Flag.ML_FALLBACK) > 0
    assert fb[0] and np.any(fb[A:])
    want, binding = _fallback_variance(got, config)
    np.testing.assert_allclose(got["variance"][fb], want[fb], rtol=1e-12)
    assert np.any(binding[A:] == ("delta_vm2", "floor", "recent clean").index(term))


def test_a_real_step_is_accepted_after_the_confirmation_ticks():
    guard = InputGuard(VehicleParams())
    row = [10.0, 0.0, 0.0, 0.0, 0.0, 10.0, 10.0, 10.0, 10.0]
    guard.check(row)
    stepped = list(row)
    stepped[I_STEERING] = 1.0  # 57° of steering wheel in 20 ms, and it stays there
    flags = [guard.check(stepped)[1] for _ in range(4)]
    assert [bool(f & Flag.SPIKE) for f in flags] == [True, True, False, False]


def test_duplicated_and_out_of_order_timestamps_repeat_the_last_estimate(bundle, clean):
    rec, ref = clean
    s = VirtualSensor(bundle)
    got = []
    for i in range(N):
        got.append(s.step(rec.inputs[i], rec.time[i]))
        if i == A:
            dup = s.step(rec.inputs[i] + 1.0, rec.time[i])
            old = s.step(rec.inputs[i - 5], rec.time[i - 5])
            assert dup.flags & Flag.DUPLICATE and old.flags & Flag.OUT_OF_ORDER
            assert dup.beta == got[-1].beta == old.beta
    arrays = estimates_to_arrays(got)
    np.testing.assert_array_equal(arrays["beta"], ref["beta"])  # the run is undisturbed


def test_late_jittered_timestamps_change_nothing(bundle, clean):
    rec, ref = clean
    jitter = np.random.default_rng(0).uniform(-0.4, 0.4, N) * 0.02
    got = _run(bundle, rec.inputs, rec.time + jitter)
    np.testing.assert_array_equal(got["beta"], ref["beta"])
    np.testing.assert_array_equal(got["flags"], ref["flags"])


@pytest.mark.parametrize("reading", [0.0, np.nan])
def test_a_wheel_speed_sensor_drops_out(bundle, clean, reading):
    rec, ref = clean
    x = rec.inputs.copy()
    x[A : A + 100, I_WHEEL_FL] = reading
    got = _run(bundle, x, rec.time)
    if reading == 0:  # a jump first: a spike until it persists, then a dead wheel
        confirm = FaultConfig().spike_confirm_ticks
        assert np.all(got["flags"][A : A + confirm - 1] & Flag.SPIKE)
        ticks = np.arange(N)
        detected = (ticks >= A + confirm - 1) & (ticks < A + 100)
        _check(bundle, rec, ref, got, A, A + 100, Flag.WHEEL_FAULT, fault=detected)
    else:
        _check(bundle, rec, ref, got, A, A + 100, Flag.INVALID_VALUE)
    # The VMMs keep working on the axle partner: VMM-1 barely moves.
    seg = slice(A, A + 100)
    assert np.max(np.abs(got["beta_vm1"][seg] - ref["beta_vm1"][seg])) < 0.05 * DEG


def _speed_profile(rec, low: float):
    """The recording with the speed scaled smoothly to ``low`` × and back (rows A..A+150),
    kept steady-state consistent: ψ̇ ∝ v, a_y ∝ v², the wheel spread ∝ ψ̇."""
    x = rec.inputs.copy()
    s = np.ones(N)
    ramp = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, 40))
    s[A : A + 40] = 1 + (low - 1) * ramp
    s[A + 40 : A + 110] = low
    s[A + 110 : A + 150] = low + (1 - low) * ramp
    for j in (*I_WHEELS, I_SPEEDOMETER, I_YAW_RATE):
        x[:, j] *= s
    x[:, I_LAT_ACC] *= s * np.abs(s)
    return x


def test_standstill(bundle, clean):
    rec, ref = clean
    got = _run(bundle, _speed_profile(rec, 0.0), rec.time)
    still = got["flags"] & int(Flag.STANDSTILL) > 0
    assert np.all(still[A + 40 : A + 110])
    _check(bundle, rec, ref, got, A, A + 150, Flag.STANDSTILL, fault=still)


def test_reversing(bundle, clean):
    rec, ref = clean
    got = _run(bundle, _speed_profile(rec, -0.3), rec.time)
    rev = got["flags"] & int(Flag.REVERSING) > 0
    assert np.all(rev[A + 40 : A + 110])
    assert np.all(np.isfinite(got["beta"])) and np.all(got["variance"] > 0)
    L = bundle.window.encoder_length
    after = np.arange(N) >= A + 150 + L
    assert not np.any(got["flags"][after] & int(FAULT_FLAGS))
    np.testing.assert_allclose(got["beta"][after], ref["beta"][after], atol=0.01 * DEG)


def test_cold_start_with_an_empty_window(bundle, clean):
    rec, ref = clean
    got = _run(bundle, rec.inputs[A:], rec.time[A:])
    L = bundle.window.encoder_length
    assert np.all(got["flags"][: L - 1] & Flag.COLD_START)
    assert np.all(got["flags"][: L - 1] & Flag.ML_FALLBACK)
    _check(bundle, rec, ref, got, A, A + L - 1, Flag.COLD_START, row_of=np.arange(A, N))


def test_a_channel_missing_from_mapping_samples_is_substituted(bundle, clean):
    rec, ref = clean
    s = VirtualSensor(bundle)
    for i in range(N):
        sample = dict(zip(INPUT_KEYS, rec.inputs[i], strict=True))
        if A <= i < A + 10:
            del sample["lateral_acceleration"]
        est = s.step(sample, rec.time[i])
        if A <= i < A + 10:
            assert est.flags & Flag.INVALID_VALUE
    assert est.beta == pytest.approx(ref["beta"][-1], abs=0.01 * DEG)
