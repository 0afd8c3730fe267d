"""The time base of a recording: unit and type of the time column, and frame counting.

Time columns come as seconds (the dataset's ``INS_time_sec``), but loggers also write
milliseconds, microseconds or nanoseconds, Parquet timestamps (with or without a time
zone) or ISO date-time text. :func:`time_to_seconds` converts each of them to float64
seconds or refuses:

* datetimes are converted exactly (integer nanoseconds since the Unix epoch, split into
  whole seconds and the fraction before the one float division); a time zone is applied
  (the result is UTC epoch seconds), a naive datetime is read as UTC;
* a numeric column's unit is inferred from its median sample period only where that is
  unambiguous: the period must lie in the plausible range of exactly one unit
  (:data:`PLAUSIBLE_PERIOD_S`, 1 Hz - 1 kHz), otherwise a DataError gives the measured
  period and the readings it would have in each unit;
* a float32 column (or any column whose values repeat in a staircase) cannot resolve the
  sample period at its magnitude and is an error that says so.

:func:`missing_frames` counts frames from the nominal rate, which tells timestamp jitter
(up to nearly half a period either way) from frames that are really missing.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from uahl.errors import DataError

#: Sample periods accepted as plausible for a vehicle recording, in seconds (1 Hz - 1 kHz;
#: the Correvit's raw stream is 500 Hz). Neighbouring units overlap only at the ends, so
#: a step of exactly 1 (1 Hz in s or 1 kHz in ms) stays ambiguous.
PLAUSIBLE_PERIOD_S = (1.0 / 1000.0, 1.0)
#: Units a numeric time column may be in, with their factor to seconds.
UNITS: dict[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
#: A time column whose rows repeat the previous value this often is low-precision.
STAIRCASE_SHARE = 0.05


def _datetime_seconds(series: pd.Series) -> np.ndarray:
    """Epoch seconds of a datetime series (tz-aware: converted to UTC; naive: as UTC)."""
    if getattr(series.dt, "tz", None) is not None:
        series = series.dt.tz_convert("UTC").dt.tz_localize(None)
    ns = series.astype("datetime64[ns]").to_numpy().astype(np.int64)
    whole, frac = np.divmod(ns, 1_000_000_000)
    return whole.astype(np.float64) + frac.astype(np.float64) / 1e9


def _parse_datetime_text(series: pd.Series) -> pd.Series | None:
    """The series as datetimes when every non-empty cell is ISO 8601 date-time text."""
    text = series.dropna().astype(str)
    if text.empty or not text.str.match(r"^\d{4}-\d\d-\d\d[T ]\d\d:\d\d").all():
        return None
    try:
        return pd.to_datetime(series, format="ISO8601", utc=True)
    except (ValueError, TypeError):
        return None


def _unit_candidates(period: float) -> list[str]:
    lo, hi = PLAUSIBLE_PERIOD_S
    return [u for u, f in UNITS.items() if lo <= period * f <= hi]


def _check_precision(values: np.ndarray, dtype: np.dtype, column: str, file: str) -> None:
    """Refuse a float32 column too coarse for its magnitude, and any staircase."""
    finite = values[np.isfinite(values)]
    if finite.size < 2:
        return
    magnitude = float(np.max(np.abs(finite)))
    if dtype == np.float32:
        resolution = float(np.spacing(np.float32(magnitude)))
        steps = np.diff(finite)
        period = float(np.median(steps[steps > 0])) if (steps > 0).any() else float("nan")
        if not resolution < 0.01 * period:
            raise DataError(
                f"the time column is stored as float32: at {magnitude:.6g} its resolution is "
                f"{resolution:.3g}, too coarse for the sample period; store time as float64 "
                f"or as integers",
                file=file,
                column=column,
            )
    steps = np.diff(finite)
    repeats = int(np.count_nonzero(steps == 0))
    if repeats >= 3 and repeats >= STAIRCASE_SHARE * steps.size:
        rising = steps[steps > 0]
        resolution = written_resolution(finite)
        if rising.size:
            how = f"the values rise in steps of {float(np.min(rising)):.6g}"
        else:
            how = f"all {finite.size} hold the same value {float(finite[0]):.10g}"
        digits = "" if resolution is None else f"rounded to {resolution:g}, "
        raise DataError(
            f"low-precision time column: {repeats} of {steps.size} rows repeat the previous "
            f"timestamp and {how}: the time resolution ({digits}too few digits written, "
            f"e.g. in scientific notation, or float32 at {magnitude:.6g}) is coarser than "
            f"the sample period; write time with full precision",
            file=file,
            column=column,
        )


def written_resolution(values: np.ndarray) -> float | None:
    """The largest power of ten (1e-9 ... 1e12) of which every value is a whole multiple:
    the resolution the numbers were written with (None: finer than 1e-9 or no values)."""
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values) & (values != 0)]
    if values.size == 0:
        return None
    for k in range(12, -10, -1):
        scaled = values / 10.0**k
        if np.all(np.abs(scaled - np.rint(scaled)) <= 1e-6 + 1e-12 * np.abs(scaled)):
            return 10.0**k
    return None


def time_to_seconds(
    series: pd.Series, *, column: str, file: str
) -> tuple[np.ndarray | None, str | None]:
    """The time column as float64 seconds and a note of any conversion (None if none).

    See the module docstring for the rules. Non-numeric text that is not a date-time is
    left to the caller's non-numeric check (returned as NaN-free float only if numeric).
    """
    if pd.api.types.is_datetime64_any_dtype(series):
        return _datetime_seconds(series), f"time column {column!r}: datetimes -> epoch seconds"
    if not pd.api.types.is_numeric_dtype(series) or pd.api.types.is_bool_dtype(series):
        parsed = _parse_datetime_text(series)
        if parsed is None:
            return None, None
        return _datetime_seconds(parsed), f"time column {column!r}: ISO date-times -> seconds"
    values = series.to_numpy(np.float64)
    _check_precision(values, series.dtype, column, file)
    finite = values[np.isfinite(values)]
    steps = np.diff(finite)
    steps = steps[steps > 0]
    if steps.size == 0:
        return values, None
    period = float(np.median(steps))
    candidates = _unit_candidates(period)
    if candidates == ["s"]:
        return values, None
    if len(candidates) == 1:
        unit = candidates[0]
        if np.issubdtype(series.dtype, np.integer):
            # Exact for integer counts: whole seconds and the remainder apart.
            per_second = int(round(1.0 / UNITS[unit]))
            whole, frac = np.divmod(series.to_numpy(np.int64), per_second)
            seconds = whole.astype(np.float64) + frac.astype(np.float64) / per_second
        else:
            seconds = values * UNITS[unit]
        return seconds, (
            f"time column {column!r}: median step {period:.6g} is a plausible sample period "
            f"only in {unit} ({1.0 / (period * UNITS[unit]):.4g} Hz); converted {unit} -> s"
        )
    readings = ", ".join(f"{1.0 / (period * f):.4g} Hz if {u}" for u, f in UNITS.items())
    why = "fits several units" if candidates else "fits no unit's plausible 1-1000 Hz"
    raise DataError(
        f"cannot tell the time unit: the median step {period:.6g} {why} ({readings}); "
        f"write time in seconds",
        file=file,
        column=column,
    )


#: Samples on each side of a long step whose median phase tells a gap from jitter.
PHASE_WINDOW = 25


def nominal_period(time: np.ndarray) -> float:
    """The nominal sample period: the median of 16-step differences / 16 (divides the
    jitter by 16; robust to a few gaps)."""
    rel = np.asarray(time, dtype=np.float64) - float(time[0])
    lag = min(16, rel.size - 1)
    lagged = (rel[lag:] - rel[:-lag]) / lag
    lagged = lagged[lagged > 0]
    return float(np.median(lagged)) if lagged.size else float("nan")


LONG_STEP_FACTOR = 1.5
"""A step longer than this many nominal periods is a gap candidate (frames counted)."""


def missing_frames(time: np.ndarray) -> tuple[np.ndarray, float]:
    """Per step ``i -> i+1`` the number of frames missing between them, and the period.

    Frames are counted from the nominal rate: a step longer than 1.5 periods is a gap
    only if the sampling grid's phase after it differs from the phase before it by whole
    periods. Each phase is the median over :data:`PHASE_WINDOW` samples of
    ``t_j - T j`` (j = sample position), so bounded jitter, even close to half a period,
    averages out, while ``m`` missing frames shift the phase by ``m T``.
    """
    time = np.asarray(time, dtype=np.float64)
    n = time.size
    missing = np.zeros(max(n - 1, 0), dtype=np.int64)
    if n < 2:
        return missing, float("nan")
    period = nominal_period(time)
    steps = np.diff(time)
    long = np.flatnonzero(steps > LONG_STEP_FACTOR * period)
    if long.size == 0:
        return missing, period
    phase = (time - time[0]) - period * np.arange(n)
    # Clear gaps (a jump of over half a period between 3-sample medians) bound the
    # windows of the others, so that no window reaches across another gap.
    clear = long[_phase_jump(phase, long, 3, long, n) > 0.5 * period]
    jump = _phase_jump(phase, long, PHASE_WINDOW, clear, n)
    missing[long] = np.maximum(np.rint(jump / period).astype(np.int64), 0)
    return missing, period


def _phase_jump(
    phase: np.ndarray, steps: np.ndarray, width: int, bounds: np.ndarray, n: int
) -> np.ndarray:
    """Median phase over up to ``width`` samples after each step minus that before it,
    each window stopping at the nearest step of ``bounds`` (other than the step itself)."""
    if bounds.size == 0:
        bounds = np.array([-1])  # a bound before the first sample limits nothing
    pos = np.searchsorted(bounds, steps)
    prev = np.where(pos > 0, bounds[np.maximum(pos - 1, 0)], -1)
    nxt_pos = pos + np.isin(steps, bounds)
    nxt = np.where(nxt_pos < bounds.size, bounds[np.minimum(nxt_pos, bounds.size - 1)], n - 1)
    offsets = np.arange(width)[None, :]
    before = steps[:, None] - offsets
    after = steps[:, None] + 1 + offsets
    b = np.where(before > prev[:, None], phase[np.clip(before, 0, n - 1)], np.nan)
    a = np.where(after <= nxt[:, None], phase[np.clip(after, 0, n - 1)], np.nan)
    return np.nanmedian(a, axis=1) - np.nanmedian(b, axis=1)
