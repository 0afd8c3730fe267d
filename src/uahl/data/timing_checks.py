"""Timing checks: the lag between signals that physics ties together, and the sample rate.

A clock offset of a few tenths of a second between two CAN buses (or one signal and the
rest), a reference whose clock is offset from the onboard log, and a stretched time axis
(a wrong time unit: 50 Hz read as 5 Hz) all load silently and raise the error by 15-100 %.
Physics ties the channels in time:

* ``yaw_vs_lateral``: ψ̇ against a_y/v (steady state a_y = v·ψ̇; no lag between them);
* ``yaw_vs_wheels``: ψ̇ against (v_rr − v_rl) (the rear wheels' difference is ψ̇ times the
  track, at once);
* ``steering_vs_yaw``: the yaw rate follows the steering by the car's yaw response time,
  a few hundredths of a second to about 0.2 s; the band is measured on clean drives;
* ``reference_vs_estimate`` (when scoring, :func:`reference_lag`): the reference β against
  the sensor's estimate (``uahl evaluate``; ``--reference-shift`` corrects a stated offset).

:func:`estimate_lag` finds the lag maximising the normalised cross-correlation over
±:data:`MAX_LAG_S` (refined to a fraction of a sample), only where the recording has
enough excitation and the correlation is clear. The bands (:data:`LAG_BANDS_S`) are the
clean drives' lags widened by a margin (docs/data.md: measured on the three preset cars
and the real sample). A positive lag: the second signal comes later.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from uahl import signals
from uahl.data.consistency import Check
from uahl.data.validate import median_period

MAX_LAG_S = 1.0
"""Largest lag searched, s (a clock offset of a few tenths of a second is the fault)."""
MIN_CORRELATION = 0.5
"""Peak normalised cross-correlation below which a lag is not stated (n/a)."""
MIN_EXCITED_S = 5.0
"""Seconds of excitation (|ψ̇| above 0.03 rad/s while moving) a lag needs."""

#: name -> (lowest, highest) lag of the second signal after the first on clean drives, s:
#: the measured range (files and 60 s stream blocks, docs/data.md) widened by about 0.1 s:
#: yaw_vs_lateral -0.45..0.08 s, yaw_vs_wheels -0.15..0.19 s, steering_vs_yaw 0.00..0.13 s.
LAG_BANDS_S = {
    "yaw_vs_lateral": (-0.6, 0.2),
    "yaw_vs_wheels": (-0.25, 0.3),
    "steering_vs_yaw": (-0.08, 0.25),
    "reference_vs_estimate": (-0.2, 0.2),
}

#: Rate (Hz) band of a recording the sensor can run on: its 50 Hz with a 10 % margin.
RATE_BAND_HZ = (0.9 * signals.SAMPLE_RATE_HZ, 1.1 * signals.SAMPLE_RATE_HZ)


def _standardised(x: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``x`` minus its mean over ``keep``, divided by its std there, 0 elsewhere."""
    out = np.zeros_like(x, dtype=np.float64)
    v = x[keep]
    sd = float(np.std(v))
    if sd > 0:
        out[keep] = (v - float(np.mean(v))) / sd
    return out


SMOOTH_SAMPLES = 15
"""Moving average before differencing: the lags are read off the transients (the slow
maneuver content makes the raw signals' correlation peak broad and biased)."""


def transients(x: np.ndarray, n: int = SMOOTH_SAMPLES) -> np.ndarray:
    """The derivative (per sample) of ``x`` smoothed over ``n`` samples; NaN stays NaN."""
    x = np.asarray(x, dtype=np.float64)
    bad = ~np.isfinite(x)
    filled = np.where(bad, 0.0, x)
    out = np.gradient(np.convolve(filled, np.ones(n) / n, mode="same")) if x.size > 1 else x
    out[np.convolve(bad, np.ones(n), mode="same") > 0] = np.nan
    return out


def estimate_lag(
    first: np.ndarray, second: np.ndarray, period_s: float, keep: np.ndarray | None = None
) -> tuple[float | None, float]:
    """Lag (s) of ``second`` after ``first`` by the cross-correlation of their transients,
    and its peak correlation; None where the peak is below :data:`MIN_CORRELATION`."""
    first, second = transients(first), transients(second)
    ok = np.isfinite(first) & np.isfinite(second)
    keep = ok if keep is None else (ok & keep)
    n = first.size
    max_lag = int(round(MAX_LAG_S / period_s)) if period_s > 0 else 0
    if keep.sum() < 3 * max_lag or max_lag < 1 or n < 3 * max_lag:
        return None, 0.0
    a, b = _standardised(first, keep), _standardised(second, keep)
    lags = np.arange(-max_lag, max_lag + 1)
    corr = np.empty(lags.size)
    for i, k in enumerate(lags):  # second[t + k] against first[t]
        x, y = (a[: n - k], b[k:]) if k >= 0 else (a[-k:], b[: n + k])
        corr[i] = float(np.dot(x, y)) / max(int(np.count_nonzero((x != 0) & (y != 0))), 1)
    best = int(np.argmax(corr))
    if corr[best] < MIN_CORRELATION:
        return None, float(corr[best])
    shift = 0.0
    if 0 < best < lags.size - 1:  # a parabola through the peak: sub-sample lag
        c0, c1, c2 = corr[best - 1], corr[best], corr[best + 1]
        denom = c0 - 2 * c1 + c2
        shift = 0.5 * (c0 - c2) / denom if denom < 0 else 0.0
    return float((lags[best] + shift) * period_s), float(corr[best])


def _lag_check(name: str, lag: float | None, column: str, meaning: str, hint: str) -> Check:
    low, high = LAG_BANDS_S[name]
    return Check(name, lag, low, high, "s", column, meaning, hint)


def signal_lags(time: np.ndarray, inputs: np.ndarray) -> list[Check]:
    """The three onboard lag checks of the module docstring on SI inputs ``(N, 9)``."""
    ix = signals.IDX
    period = median_period(np.asarray(time, dtype=np.float64))
    wheels = inputs[:, [ix[k] for k in signals.WHEEL_SPEED_KEYS]]
    v = wheels.mean(axis=1)
    yaw = inputs[:, ix["yaw_rate"]]
    moving = np.abs(v) > 3.0
    excited = moving & (np.abs(yaw) > 0.03)
    enough = bool(np.isfinite(period) and excited.sum() * period >= MIN_EXCITED_S)
    lags: dict[str, float | None] = dict.fromkeys(LAG_BANDS_S)
    if enough:
        # v·ψ̇ against a_y (the tie a_y = v·ψ̇ without dividing by a small speed)
        ay = inputs[:, ix["lateral_acceleration"]]
        lags["yaw_vs_lateral"] = estimate_lag(v * yaw, ay, period, moving)[0]
        lags["yaw_vs_wheels"] = estimate_lag(yaw, wheels[:, 3] - wheels[:, 2], period,
                                             moving)[0]  # fmt: skip
        steering = inputs[:, ix["steering_wheel_angle"]]
        lags["steering_vs_yaw"] = estimate_lag(v * steering, yaw, period, moving)[0]
    hint = "a clock offset between the buses or channels; --shift CHANNEL=SECONDS corrects "
    return [
        _lag_check("yaw_vs_lateral", lags["yaw_vs_lateral"], "lateral_acceleration",
                   "lag of a_y/v after the yaw rate", hint + "a stated offset"),
        _lag_check("yaw_vs_wheels", lags["yaw_vs_wheels"], "wheel_speed_rr",
                   "lag of the rear wheel-speed difference after the yaw rate",
                   hint + "a stated offset"),
        _lag_check("steering_vs_yaw", lags["steering_vs_yaw"], "steering_wheel_angle",
                   "lag of the yaw rate after the steering", hint + "a stated offset"),
    ]  # fmt: skip


def reference_lag(
    pieces: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], period_s: float,
    estimate_name: str = "the estimate",
) -> tuple[Check, float]:
    """The lag of the reference β after an onboard estimate over scored pieces, and its
    peak correlation (``reference_vs_estimate``).

    ``pieces``: per recording (or scenario) ``(reference, estimate, speed)`` on one time
    axis of period ``period_s``; each is standardised with the others (joined with a gap
    of missing samples, so that no piece is correlated with the next), and only samples
    while moving (> 3 m/s) with both values count. Too little β movement: not tested.
    """
    n_gap = int(round(MAX_LAG_S / period_s)) + SMOOTH_SAMPLES if period_s > 0 else 0
    gap = np.full(n_gap, np.nan)
    ref, est, keep = [], [], []
    for reference, estimate, speed in pieces:
        ref += [np.asarray(reference, dtype=np.float64), gap]
        est += [np.asarray(estimate, dtype=np.float64), gap]
        keep += [np.abs(np.asarray(speed, dtype=np.float64)) > 3.0, np.zeros(n_gap, bool)]
    lag, corr = None, 0.0
    if ref:
        r, e, k = np.concatenate(ref), np.concatenate(est), np.concatenate(keep)
        k &= np.isfinite(r) & np.isfinite(e)
        if k.sum() * period_s >= MIN_EXCITED_S:
            lag, corr = estimate_lag(e, r, period_s, k)
    check = _lag_check("reference_vs_estimate", lag, signals.TARGET.key,
                       f"lag of the reference β after {estimate_name}",
                       "the reference's clock is offset from the onboard log; "
                       "--reference-shift SECONDS corrects a stated offset")  # fmt: skip
    return check, corr


def rate_check(time: np.ndarray, band: tuple[float, float] = RATE_BAND_HZ) -> Check:
    """The recording's sample rate (from its median period) against the sensor's."""
    period = median_period(np.asarray(time, dtype=np.float64))
    rate = 1.0 / period if np.isfinite(period) and period > 0 else None
    return Check("sample_rate", rate, *band, "Hz", "time",
                 "sample rate (1 / median period)",
                 "not the rate the sensor was trained on: a wrong time unit (a stretched "
                 "time axis) or a logger at another rate; resample with `uahl data convert "
                 "--resample 50`")  # fmt: skip


def lag_problems(time: np.ndarray, inputs: np.ndarray, names: dict[str, str]) -> list:
    """The failed lag checks as non-fatal :class:`uahl.data.validate.Problem` s (a lag is
    an estimate: it flags a file, it does not refuse one)."""
    out = []
    for check in signal_lags(time, inputs):
        p = check.problem(names)
        if p is not None:
            out.append(replace(p, kind=f"lag_{check.name}", fatal=False))
    return out


def run_findings(time: np.ndarray, inputs: np.ndarray) -> list[tuple[str, str]]:
    """``(flag label, one-line message)`` of each failed timing check of a replay (the
    lags and the sample rate), e.g. ``("yaw_vs_wheels_lag", "...")``."""
    finite = np.isfinite(time)
    checks = [*signal_lags(time[finite], inputs[finite]), rate_check(time[finite])]
    out = []
    for check in checks:
        p = check.problem({})
        if p is not None:
            label = "sample_rate_outside_training" if check.name == "sample_rate" else (
                f"{check.name}_lag")  # fmt: skip
            out.append((label, p.message))
    return out
