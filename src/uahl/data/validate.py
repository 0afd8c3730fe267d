"""Validation of recordings read from files: never let a wrong number through silently.

Every check returns :class:`Problem` objects; :func:`raise_first` turns the first fatal one
into a :class:`uahl.errors.DataError` naming file, column and row. ``uahl data inspect``
prints them all instead.

Row convention: ``Problem.row`` and ``DataError.row`` are **1-based data rows** (the first
row after the header is row 1). For CSV files the message also gives the file line
(``row + 1``, the header being line 1).

Checks (in this order, each on the SI arrays after unit conversion):

* time: finite, strictly increasing (duplicates and steps back are errors), missing
  frames counted from the nominal rate (errors unless the caller repairs them with
  :func:`fill_gaps`; jitter below half a period is not a gap);
* values: NaN/inf, outside :attr:`uahl.signals.Channel.plausible_si`;
* units and signs by physics (:func:`check_physics`), each only when the recording has
  enough excitation for the test to be conclusive; the thresholds sit far from the normal
  values and near the factors of the typical mistakes (3.6 for m/s vs km/h, 57.3 for rad vs
  deg, -1 for a flipped sign).

The check of a recording against the training data's distribution (switches, dead
channels, another scale) is :mod:`uahl.data.distribution_checks`, re-exported here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uahl import signals
from uahl.data import timebase
from uahl.data.distribution_checks import (  # re-exported, the name its callers use
    DistributionFinding as DistributionFinding,
)
from uahl.data.distribution_checks import check_distribution as check_distribution
from uahl.errors import DataError

MAX_FILL_GAP_S = 1.0
"""Default longest gap that :func:`fill_gaps` will interpolate over, seconds."""


@dataclass(frozen=True)
class Problem:
    """One finding of a check. ``row`` is a 1-based data row (None: whole column/file)."""

    kind: str
    message: str
    column: str | None = None
    row: int | None = None
    fatal: bool = True

    def to_error(self, file: str | None, *, line_offset: int | None = None) -> DataError:
        message = self.message
        if self.row is not None and line_offset is not None:
            message = f"{message} (file line {self.row + line_offset})"
        return DataError(message, file=file, column=self.column, row=self.row)


def raise_first(
    problems: Sequence[Problem], file: str | None, *, line_offset: int | None = None
) -> None:
    """Raise the first fatal problem as a :class:`DataError`."""
    for p in problems:
        if p.fatal:
            raise p.to_error(file, line_offset=line_offset)


def median_period(time: np.ndarray) -> float:
    """Median sample period in s (robust to CAN jitter and to a few gaps)."""
    dt = np.diff(time)
    dt = dt[dt > 0]
    return float(np.median(dt)) if dt.size else float("nan")


def check_time(time: np.ndarray, *, column: str, allow_gaps: bool = False) -> list[Problem]:
    """Finite, strictly increasing, no missing frames (counted from the nominal rate)."""
    problems: list[Problem] = []
    bad = np.flatnonzero(~np.isfinite(time))
    if bad.size:
        problems.append(
            Problem("nan", f"time is {time[bad[0]]} (NaN/inf)", column, int(bad[0]) + 1)
        )
        return problems
    if time.size < 2:
        return problems
    dt = np.diff(time)
    dup = np.flatnonzero(dt == 0)
    if dup.size:
        r = int(dup[0]) + 2
        problems.append(
            Problem(
                "duplicate_time",
                f"duplicate timestamp {float(time[r - 1])!r} (same as the previous row; "
                f"{dup.size} duplicate(s) in total)",
                column,
                r,
            )
        )
    back = np.flatnonzero(dt < 0)
    if back.size:
        r = int(back[0]) + 2
        problems.append(
            Problem(
                "non_monotonic_time",
                f"timestamp {float(time[r - 1])!r} is earlier than the previous row's "
                f"{float(time[r - 2])!r} ({back.size} step(s) back in total)",
                column,
                r,
            )
        )
    if dup.size or back.size:
        return problems
    missing, period = timebase.missing_frames(time)
    gaps = np.flatnonzero(missing)
    if placeholder_start(time, period):
        problems.append(
            Problem(
                "placeholder_time",
                f"the first timestamp is {float(time[0])!r}, a placeholder: the next row is "
                f"{dt[0]:.4g} s later; drop the first row or give it its real time",
                column,
                1,
            )
        )
        gaps = gaps[gaps > 0]
    for g in gaps:
        problems.append(
            Problem(
                "gap",
                f"gap of {dt[g]:.4g} s before this row: {int(missing[g])} frame(s) missing at "
                f"the nominal period {period:.4g} s; repair with fill_gaps=True / --fill-gaps",
                column,
                int(g) + 2,
                fatal=not allow_gaps,
            )
        )
    return problems


PLACEHOLDER_PERIODS = 1e6
"""A first step longer than this many sample periods after a first timestamp of 0 (or
less) is a placeholder, not a gap (a logger that wrote 0 before its clock was set)."""


def placeholder_start(time: np.ndarray, period: float | None = None) -> bool:
    """Whether the first timestamp is a 0 placeholder before real (epoch) times."""
    time = np.asarray(time, dtype=np.float64)
    if time.size < 3 or not (time[0] <= 0.0 < time[1]):
        return False
    period = timebase.nominal_period(time[1:]) if period is None else period
    return bool(np.isfinite(period) and time[1] - time[0] > PLACEHOLDER_PERIODS * period)


def find_gaps(time: np.ndarray) -> tuple[np.ndarray, float]:
    """Indices ``i`` with frames missing between rows ``i`` and ``i+1``, and the period.

    Frames are counted from the nominal rate (:func:`uahl.data.timebase.frame_numbers`),
    so timestamp jitter below half a period is never a gap.
    """
    missing, period = timebase.missing_frames(time)
    return np.flatnonzero(missing), period


def fill_gaps(
    time: np.ndarray,
    columns: Sequence[np.ndarray],
    *,
    max_gap_s: float = MAX_FILL_GAP_S,
    file: str | None = None,
    time_column: str = "time",
) -> tuple[np.ndarray, list[np.ndarray], np.ndarray, np.ndarray]:
    """Opt-in gap repair by linear interpolation onto the regular grid inside each gap.

    A gap is a step over which frames are missing, counted from the nominal rate
    (:func:`uahl.data.timebase.missing_frames`; jitter is not a gap); the ``k`` missing
    frames are inserted, evenly spaced between the two rows that bound the gap, and every
    column is linearly interpolated between those two rows. The original samples are
    kept unchanged. Gaps longer than ``max_gap_s`` are refused (a DataError), because a
    straight line over a long gap is an invented measurement.

    Returns ``(time, columns, filled_mask, original_row_index)``: ``filled_mask[i]`` is
    True for inserted rows and ``original_row_index[j]`` is the new index of original
    row ``j`` (to move scenario boundaries).
    """
    missing, period = timebase.missing_frames(time)
    gaps = np.flatnonzero(missing)
    n = time.size
    if gaps.size == 0:
        return time, list(columns), np.zeros(n, dtype=bool), np.arange(n)
    dt = np.diff(time)
    too_long = gaps[dt[gaps] > max_gap_s]
    if too_long.size:
        g = int(too_long[0])
        raise DataError(
            f"gap of {dt[g]:.4g} s before this row is longer than the {max_gap_s} s that "
            f"fill_gaps may interpolate over; cut the recording there instead",
            file=file,
            column=time_column,
            row=g + 2,
        )
    inserted = np.zeros(n, dtype=np.int64)
    inserted[gaps] = missing[gaps]
    # New index of original row j: j + all samples inserted before it.
    new_index = np.arange(n) + np.concatenate(([0], np.cumsum(inserted)[:-1]))
    m = n + int(inserted.sum())
    new_time = np.empty(m)
    new_time[new_index] = time
    filled = np.ones(m, dtype=bool)
    filled[new_index] = False
    for g in gaps:
        k = int(inserted[g])
        frac = np.arange(1, k + 1) / (k + 1)
        new_time[new_index[g] + 1 : new_index[g] + 1 + k] = time[g] + frac * dt[g]
    new_columns = [np.interp(new_time, time, c) for c in columns]
    return new_time, new_columns, filled, new_index


def check_values(values: np.ndarray, channel: signals.Channel, *, column: str) -> list[Problem]:
    """NaN/inf and physically impossible values of one SI column."""
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        r = int(bad[0])
        return [
            Problem(
                "nan",
                f"value is {values[r]} (missing, NaN or inf; {bad.size} such row(s))",
                column,
                r + 1,
            )
        ]
    lo, hi = channel.plausible_si
    out = np.flatnonzero((values < lo) | (values > hi))
    if out.size:
        r = int(out[0])
        return [
            Problem(
                "out_of_range",
                f"value {channel.si_to_file(values[r]):.6g} {channel.file_unit} "
                f"({values[r]:.6g} {channel.si_unit}) is outside the plausible range "
                f"[{channel.si_to_file(lo):.6g}, {channel.si_to_file(hi):.6g}] "
                f"{channel.file_unit}; wrong unit or sensor fault ({out.size} such row(s))",
                column,
                r + 1,
            )
        ]
    return []


def undamaged_rows(inputs: np.ndarray) -> np.ndarray:
    """Rows of the SI inputs ``(N, 9)`` whose every value is finite and plausible."""
    inputs = np.asarray(inputs, dtype=np.float64)
    lo = np.array([c.plausible_si[0] for c in signals.INPUT_CHANNELS])
    hi = np.array([c.plausible_si[1] for c in signals.INPUT_CHANNELS])
    return np.all((inputs >= lo) & (inputs <= hi), axis=1)  # NaN compares False


def _slope(y: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """Least-squares slope of y = k x through the origin, and the correlation of x, y."""
    sxx = float(np.dot(x, x))
    if sxx <= 0 or x.size < 3:
        return float("nan"), 0.0
    k = float(np.dot(x, y)) / sxx
    sx, sy = np.std(x), np.std(y)
    r = float(np.corrcoef(x, y)[0, 1]) if sx > 0 and sy > 0 else 0.0
    return k, r


MIN_SAMPLES = 25
"""Samples a physics test needs before its verdict counts (0.5 s at 50 Hz)."""


@dataclass(frozen=True)
class PhysicsRatios:
    """The statistics behind :func:`check_physics`; None where the data cannot decide."""

    speedometer_over_wheels: float | None
    """Median speedometer / mean wheel speed (normal: about 1.0-1.1)."""
    wheel_over_median: tuple[float | None, ...]
    """Per wheel (FL, FR, RL, RR): median of wheel / median of the four (normal: ~1)."""
    lat_acc_over_v_yaw: float | None
    """Least-squares slope of a_y on v * yaw rate (normal: ~+1)."""
    rear_track_m: float | None
    """Slope of (v_rr - v_rl) on the yaw rate (normal: the rear track, ~1.3-1.5 m)."""
    steering_ratio_x_wheelbase_m: float | None
    """Median |v * steering / yaw rate| at low a_y (normal: ~15-150 m)."""
    steering_same_sign: float | None
    """Share of turning samples where steering and yaw rate have the same sign (~1)."""

    def to_text(self) -> str:
        def f(v: float | None, fmt: str = ".3g") -> str:
            return "n/a" if v is None else format(v, fmt)

        wheels = "/".join(f(w) for w in self.wheel_over_median)
        return (
            f"speedo/wheels {f(self.speedometer_over_wheels)}, wheel/median {wheels}, "
            f"a_y/(v*yaw) {f(self.lat_acc_over_v_yaw)}, rear track {f(self.rear_track_m)} m, "
            f"v*steer/yaw {f(self.steering_ratio_x_wheelbase_m)} m, "
            f"steer~yaw sign {f(self.steering_same_sign, '.0%')}"
        )


def physics_ratios(inputs: np.ndarray) -> PhysicsRatios:
    """Consistency statistics of the SI inputs ``(N, 9)``; each only with enough excitation.

    The lateral-acceleration test is selected on |a_y| (not on v * yaw rate) so that a yaw
    rate 57x too small is still tested.
    """
    ix = signals.IDX
    vs = inputs[:, ix["speedometer"]]
    wheels = inputs[:, [ix[k] for k in signals.WHEEL_SPEED_KEYS]]
    v = wheels.mean(axis=1)
    yaw = inputs[:, ix["yaw_rate"]]
    ay = inputs[:, ix["lateral_acceleration"]]
    sw = inputs[:, ix["steering_wheel_angle"]]

    speedo = None
    moving = np.maximum(np.abs(vs), np.abs(v)) > 3.0
    if moving.sum() >= MIN_SAMPLES and np.all(np.abs(v[moving]) > 0.05):
        speedo = float(np.median(vs[moving] / v[moving]))
    per_wheel: tuple[float | None, ...] = (None,) * 4
    med = np.median(wheels, axis=1)
    mov = med > 3.0
    if mov.sum() >= MIN_SAMPLES:
        per_wheel = tuple(float(np.median(wheels[mov, j] / med[mov])) for j in range(4))

    def slope_if_clear(y: np.ndarray, x: np.ndarray, sel: np.ndarray) -> float | None:
        if sel.sum() < MIN_SAMPLES:
            return None
        k, r = _slope(y[sel], x[sel])
        return k if abs(r) > 0.7 and np.isfinite(k) else None

    # 1 m/s (not more): a slow recording whose speeds are all in m/s declared as km/h
    # (the real sample at 12-36 km/h would read 0.9-2.8 "m/s") must still be tested.
    lat = slope_if_clear(ay, v * yaw, (np.abs(v) > 1.0) & (np.abs(ay) > 1.0))
    dv = wheels[:, 3] - wheels[:, 2]
    track = slope_if_clear(dv, yaw, np.abs(dv) > 0.05)  # 3.6 quantisation steps of 0.05 km/h
    product = same_sign = None
    sel = (np.abs(yaw) > 0.1) & (np.abs(v) > 2.0) & (np.abs(ay) < 4.0)
    if sel.sum() >= MIN_SAMPLES:
        same_sign = float(np.mean(np.sign(sw[sel]) == np.sign(yaw[sel])))
        product = float(np.median(np.abs(v[sel] * sw[sel] / yaw[sel])))
    return PhysicsRatios(speedo, per_wheel, lat, track, product, same_sign)


class _Findings:
    """The problems found so far, with the file's column names for the messages."""

    def __init__(self, names: dict[str, str]) -> None:
        self.names = names
        self.problems: list[Problem] = []

    def name(self, key: str) -> str:
        return self.names.get(key, key)

    def add(self, kind: str, message: str, key: str, fatal: bool = True) -> None:
        self.problems.append(Problem(kind, message, self.name(key), fatal=fatal))

    @property
    def fatal(self) -> bool:
        return any(p.fatal for p in self.problems)

    def flagged(self, key: str) -> bool:
        return any(p.column == self.name(key) for p in self.problems)


def _check_speedometer(ratio: float | None, out: _Findings) -> None:
    """Test 1: speedometer / mean wheel speed ~ 1."""
    if ratio is None:
        return
    if 2.4 < ratio < 5.5:
        out.add("wrong_unit", f"the wheel speeds are {ratio:.2f} x slower than the speedometer: "
                f"they look like m/s where km/h is declared",
                signals.WHEEL_SPEED_KEYS[0])  # fmt: skip
    elif 1 / 5.5 < ratio < 1 / 2.4:
        out.add("wrong_unit", f"the speedometer reads {1 / ratio:.2f} x less than the wheel "
                f"speeds: it looks like m/s where km/h is declared", "speedometer")  # fmt: skip
    elif not 0.7 < ratio < 1.5:
        out.add("inconsistent", f"speedometer / mean wheel speed = {ratio:.3g} (expected about "
                f"1.0-1.1)", "speedometer", fatal=False)  # fmt: skip


def _check_wheels(ratios: tuple[float | None, ...], out: _Findings) -> None:
    """Test 2: each wheel / median of the four ~ 1."""
    for key, r in zip(signals.WHEEL_SPEED_KEYS, ratios, strict=True):
        if r is not None and not 0.5 < r < 2.0:
            hint = " (m/s where km/h is declared?)" if 2.4 < 1 / max(r, 1e-9) < 5.5 else ""
            out.add("wrong_unit", f"this wheel reads {r:.3g} x the median of the four{hint}", key)


def _check_yaw_sign(stats: PhysicsRatios, out: _Findings) -> bool:
    """A flipped yaw rate disagrees with a_y, the wheel speeds AND the steering; each of
    those alone disagreeing points to that one channel instead. True if flagged."""
    k, track, same_sign = stats.lat_acc_over_v_yaw, stats.rear_track_m, stats.steering_same_sign
    votes = {
        "the lateral acceleration": k is not None and k < -0.4,
        "the rear wheel-speed difference": track is not None and track < 0,
        "the steering wheel angle": same_sign is not None and same_sign < 0.2,
    }
    if sum(votes.values()) < 2:
        return False
    out.add("wrong_sign", "the yaw rate has the wrong sign: it disagrees with "
            + " and ".join(what for what, vote in votes.items() if vote)
            + " (all must be positive in a left turn, ISO 8855)", "yaw_rate")  # fmt: skip
    return True


def _check_lateral(k: float | None, out: _Findings) -> None:
    """Test 3: a_y against v * yaw rate, slope ~ +1."""
    if k is None:
        return
    fit = f"a_y = {k:.3g} * v * yaw rate (expected ~1)"
    if k < -0.4:
        out.add("wrong_sign", f"lateral acceleration has the wrong sign: a_y = {k:.3g} * v * "
                f"yaw rate (expected +1 in ISO 8855; ReV-StED's LatAcc_obd is negative in a "
                f"left turn and is flipped on reading)", "lateral_acceleration")  # fmt: skip
    elif 20 < k < 150:
        out.add("wrong_unit", f"{fit}: the yaw rate looks like rad/s where deg/s is declared",
                "yaw_rate")  # fmt: skip
    elif 2.4 < k < 5.5:
        out.add("wrong_unit", f"{fit}: speedometer and wheel speeds look like m/s where km/h "
                f"is declared", "speedometer")  # fmt: skip
    elif 1 / 5.5 < k < 1 / 2.4:
        out.add("wrong_unit", f"{fit}: speedometer and wheel speeds look like km/h where m/s "
                f"is declared (the canonical schema is SI)", "speedometer")  # fmt: skip
    elif 1 / 150 < k < 1 / 20:
        out.add("wrong_unit", f"{fit}: the yaw rate looks like deg/s where rad/s is declared",
                "yaw_rate")  # fmt: skip
    elif not 0.4 < k < 2.5:
        out.add("inconsistent", f"{fit}: check the units of lateral acceleration, yaw rate and "
                f"speeds", "lateral_acceleration", fatal=False)  # fmt: skip


def _check_track(track: float | None, lateral_tested: bool, out: _Findings) -> None:
    """Test 4: rear wheel-speed difference against yaw rate = rear track."""
    if track is None or out.flagged("yaw_rate"):
        return
    slope = f"(v_rr - v_rl) = {track:.3g} m * yaw rate"
    fit = f"{slope} (expected the rear track, about 1.4 m)"
    wheel = signals.WHEEL_SPEED_KEYS[2]
    if 20 < track < 200:
        out.add("wrong_unit", f"{fit}: the yaw rate looks like rad/s where deg/s is declared",
                "yaw_rate")  # fmt: skip
    elif track < 0:
        out.add("wrong_sign", f"{slope}: yaw rate sign flipped or left/right wheels "
                f"swapped (expected about +1.4 m)", "yaw_rate")  # fmt: skip
    elif not lateral_tested and 0.2 < track < 0.55:
        # Only without lateral excitation: then wheel slip is small and the apparent track
        # is the real 1.2-1.7 m, or 1/3.6 of it with speeds in m/s. In hard cornering an
        # open differential lets the inner wheel slip and the apparent track falls
        # legitimately (0.8 m in a simulated 0.7 g step steer).
        out.add("wrong_unit", f"{fit}: the wheel speeds look like m/s where km/h is declared",
                wheel)  # fmt: skip
    elif not lateral_tested and 3.6 * 0.9 < track < 3.6 * 2.0:
        out.add("wrong_unit", f"{fit}: the wheel speeds look like km/h where m/s is declared",
                wheel)  # fmt: skip
    elif not 0.5 < track < 2.5 and not out.flagged("speedometer"):
        out.add("inconsistent", f"{fit}: check the units of the wheel speeds and the yaw rate",
                "yaw_rate", fatal=False)  # fmt: skip


def _check_steering(product: float | None, same_sign: float | None, out: _Findings) -> None:
    """Test 5: v * steering wheel angle / yaw rate = steering ratio x wheelbase."""
    if product is None or same_sign is None or out.flagged("yaw_rate"):
        return
    if same_sign < 0.2:
        out.add("wrong_sign", f"steering wheel angle has the opposite sign to the yaw rate in "
                f"{1 - same_sign:.0%} of the turning samples (both must be positive left)",
                "steering_wheel_angle")  # fmt: skip
    elif product < 5.0:
        out.add("wrong_unit", f"v * steering / yaw rate = {product:.3g} m (expected steering "
                f"ratio x wheelbase, ~15-150 m): the steering looks like rad where deg is "
                f"declared", "steering_wheel_angle")  # fmt: skip
    elif product > 1000.0:
        out.add("wrong_unit", f"v * steering / yaw rate = {product:.3g} m (expected ~15-150 "
                f"m): the steering looks like deg where rad is declared",
                "steering_wheel_angle")  # fmt: skip


def check_physics(inputs: np.ndarray, *, names: dict[str, str]) -> list[Problem]:
    """Unit and sign checks from vehicle physics on the SI inputs ``(N, 9)``.

    ``names`` maps canonical keys to the file's column names (for the messages).
    Findings that match a known mistake (a factor 3.6 or 57, a flipped sign) are fatal;
    a merely unusual ratio is reported as a non-fatal warning (``Problem.fatal=False``).
    Tests on :func:`physics_ratios` (each skipped when its excitation is too small):

    1. speedometer / mean wheel speed ~ 1 (the speedometer over-reads a few %):
       ~3.6 or ~1/3.6 means one side is in m/s where km/h is declared;
    2. each wheel / median of the four wheels ~ 1 over the recording;
    3. a_y against v * yaw rate (steady cornering), slope ~ +1 after the dataset's sign
       flip: ~-1 is a flipped lateral acceleration, ~57 a yaw rate in rad/s declared as
       deg/s, ~3.6 all speeds in m/s declared as km/h, ~1/3.6 all speeds in km/h
       declared as m/s (a canonical file written in km/h);
    4. rear wheel-speed difference against yaw rate, slope = rear track (~0.5..2.5 m; in
       hard cornering the inner wheel's slip shortens it): ~57 x the track is again a yaw
       rate in rad/s; without lateral excitation, ~1/3.6 of it wheel speeds in m/s and
       ~3.6 x it wheel speeds in km/h where the other is declared;
    5. v * steering wheel angle / yaw rate = steering ratio x wheelbase (kinematic, low
       a_y), ~15..150 m: below 5 m the steering is in rad where deg is declared.

    Before 3-5: when two of them disagree in sign with the yaw rate, the yaw rate is the
    flipped channel (it is the one they share).

    Readers call it through :func:`uahl.data.consistency.check_physics`, which adds the
    scale checks (any factor outside the band clean drives stay in).
    """
    stats = physics_ratios(inputs)
    out = _Findings(names)
    _check_speedometer(stats.speedometer_over_wheels, out)
    _check_wheels(stats.wheel_over_median, out)
    if out.fatal:
        return out.problems  # tests 3-5 need consistent speeds
    if _check_yaw_sign(stats, out):
        return out.problems
    _check_lateral(stats.lat_acc_over_v_yaw, out)
    _check_track(stats.rear_track_m, stats.lat_acc_over_v_yaw is not None, out)
    _check_steering(stats.steering_ratio_x_wheelbase_m, stats.steering_same_sign, out)
    return out.problems


REVERSING_BELOW_MS = -1.0 / 3.6
"""A speedometer below -1 km/h counts as reversing (flagged, not refused)."""


def reversing_note(inputs: np.ndarray, time: np.ndarray) -> str | None:
    """A one-line note when the recording reverses, None otherwise."""
    speed = inputs[:, signals.I_SPEEDOMETER]
    back = speed < REVERSING_BELOW_MS
    if not back.any():
        return None
    period = median_period(time) if time.size > 1 else float("nan")
    return (
        f"reversing in {int(back.sum())} row(s) (about {back.sum() * period:.3g} s), down to "
        f"{float(speed.min()) * 3.6:.3g} km/h: accepted (VMM-1/VMM-2 keep the kinematic "
        f"relation when reversing)"
    )


_LO = np.array([c.plausible_si[0] for c in signals.INPUT_CHANNELS])
_HI = np.array([c.plausible_si[1] for c in signals.INPUT_CHANNELS])


def check_sample(x: np.ndarray) -> list[Problem]:
    """One SI input row ``(9,)`` for the streaming sensor: NaN/inf and plausible ranges.

    The per-sample counterpart of :func:`check_values` (the whole-recording physics tests
    need many samples and are not applied here).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.shape != (signals.N_INPUTS,):
        raise ValueError(f"expected one input row of shape ({signals.N_INPUTS},), got {x.shape}")
    problems = []
    for j in np.flatnonzero(~np.isfinite(x) | (x < _LO) | (x > _HI)):
        ch = signals.INPUT_CHANNELS[j]
        kind = "nan" if not np.isfinite(x[j]) else "out_of_range"
        problems.append(
            Problem(
                kind, f"{ch.key} = {float(x[j])!r} {ch.si_unit} is not a plausible value", ch.key
            )
        )
    return problems
