"""Fault detection and handling of the streaming sensor's inputs (one 50 Hz row at a time).

A CAN bus delivers NaNs, frozen values, single-sample spikes, dead wheel-speed sensors,
gaps and reordered frames. :class:`InputGuard` checks every row before the models see it
and hands on a row that is always finite, together with the status :class:`Flag` bits
and a per-row "bad" mark. A channel whose value cannot be trusted is replaced by its
analytic substitute from the other channels (the same relations the validation's physics
checks use: ψ̇ = v·tan(θ_sw/r_s)/l, a_y = v·ψ̇, a wheel from its axle partner) or, where
there is none, by its last good value. The sensor counts bad rows in the ML window and
falls back to the vehicle motion models while the window holds too many
(:mod:`uahl.sensor.stream`).

Detectors, all per channel and causal:

* non-finite or physically impossible value (``signals.Channel.plausible_si``);
* spike: a jump larger than the channel's slew limit per tick; a new level that persists
  ``spike_confirm_ticks`` ticks is accepted as real (a genuine step);
* stuck: the value exactly unchanged for ``stuck_ticks`` ticks while an independent
  reference from the other channels moved by more than the channel's threshold;
* wheel dropout: one wheel speed far from the median of the others;
* standstill and reversing, from the wheel speeds and the speedometer.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import ClassVar

from uahl import signals
from uahl.config import Config, Constraints, Interval, positive
from uahl.physics.params import VehicleParams
from uahl.signals import (
    I_LAT_ACC,
    I_SPEEDOMETER,
    I_STEERING,
    I_WHEEL_FL,
    I_WHEEL_FR,
    I_WHEEL_RL,
    I_WHEEL_RR,
    I_WHEELS,
    I_YAW_RATE,
    INPUT_KEYS,
    N_INPUTS,
)


class Flag(enum.IntFlag):
    """Status bits of an :class:`~uahl.sensor.estimate.Estimate` (0 = a clean tick)."""

    OK = 0
    COLD_START = enum.auto()
    """The ML window is not full yet (first L−1 ticks, or after a restart)."""
    ML_FALLBACK = enum.auto()
    """β comes from the vehicle motion models: the ML window is invalid or stale."""
    ML_FORECAST = enum.auto()
    """The ML value is an F-step forecast of an earlier window (latency compensation)."""
    RAISED_UNCERTAINTY = enum.auto()
    """The variance was raised because of a fault in the inputs or the window."""
    INVALID_VALUE = enum.auto()
    """A channel was NaN, inf or physically impossible this tick; substituted."""
    SPIKE = enum.auto()
    STUCK = enum.auto()
    WHEEL_FAULT = enum.auto()
    MISSING_TICK = enum.auto()
    """No sample for this tick: the last inputs were held."""
    GAP_FILLED = enum.auto()
    """Ticks were missing before this sample; they were interpolated."""
    RESTART = enum.auto()
    """A gap longer than ``max_gap_ticks``: window and filter state were reset."""
    OUT_OF_ORDER = enum.auto()
    """A sample older than the last one was dropped; the last estimate is repeated."""
    DUPLICATE = enum.auto()
    """A sample with the last one's time was dropped; the last estimate is repeated."""
    LATE = enum.auto()
    """A per-channel update arrived after its tick had been computed (``push``)."""
    STALE_CHANNEL = enum.auto()
    """A pushed channel has not been updated for longer than ``max_age_s``; held."""
    STANDSTILL = enum.auto()
    REVERSING = enum.auto()
    FUSION_FALLBACK = enum.auto()
    """The fusion gave a non-finite value; the fallback estimate was used."""
    BETA_OUT_OF_RANGE = enum.auto()
    """A component's β (ML, VMM-1, VMM-2) or the fused β left the physically possible range
    (:mod:`uahl.sensor.beta_range`); it was dropped for this tick."""

    def names(self) -> str:
        """``"ML_FALLBACK|SPIKE"``; ``"OK"`` for no flag."""
        return "|".join(f.name for f in Flag if f and f in self) or "OK"


#: Flags that are about the data, i.e. make a tick not clean.
FAULT_FLAGS = Flag(~0) & ~(Flag.ML_FORECAST)

#: A flag's name in :func:`flag_names` where it is not its own name in lower case.
FLAG_LABELS = {Flag.MISSING_TICK: "gap"}
#: Flags that a channel's own label (``"yaw_rate_nan"``) replaces when it is known.
CHANNEL_FLAGS = Flag.INVALID_VALUE | Flag.SPIKE | Flag.STUCK | Flag.WHEEL_FAULT
_EVENTS = (Flag.MISSING_TICK, Flag.GAP_FILLED, Flag.RESTART, Flag.OUT_OF_ORDER, Flag.DUPLICATE,
           Flag.LATE, Flag.STALE_CHANNEL)  # fmt: skip
_CHANNEL_FAULTS = (Flag.INVALID_VALUE, Flag.SPIKE, Flag.STUCK, Flag.WHEEL_FAULT)
_STATES = (Flag.STANDSTILL, Flag.REVERSING, Flag.COLD_START, Flag.ML_FORECAST, Flag.ML_FALLBACK,
           Flag.FUSION_FALLBACK, Flag.RAISED_UNCERTAINTY)  # fmt: skip
# BETA_OUT_OF_RANGE is named by its component (``beta_ml_out_of_range``) in the faults.
_NAME_CACHE: dict[tuple[int, tuple[str, ...], tuple[str, ...]], str] = {}


def flag_label(flag: Flag) -> str:
    return FLAG_LABELS.get(flag) or str(flag.name).lower()


def flag_names(flags: int, faults: tuple[str, ...] = (), extra: tuple[str, ...] = ()) -> str:
    """The flags of a tick as names joined by ``|``, in the order: what happened to the
    tick (``gap``, ``restart`` ...), the faulty channels (``yaw_rate_nan``,
    ``wheel_speed_rl_stuck``; the bare flag where no channel is named), ``extra`` labels
    (findings about the whole file), the motion and model states, the consequences
    (``ml_fallback``, ``raised_uncertainty``); ``"ok"`` for a clean tick.
    ``faults``: the channel labels (:attr:`InputGuard.faults`)."""
    key = (int(flags), tuple(faults), tuple(extra))
    name = _NAME_CACHE.get(key)
    if name is None:
        f = Flag(key[0])
        parts = [flag_label(e) for e in _EVENTS if e in f]
        parts += key[1] or [flag_label(e) for e in _CHANNEL_FAULTS if e in f]
        parts += key[2]
        parts += [flag_label(e) for e in _STATES if e in f]
        name = "|".join(parts) or "ok"
        if len(_NAME_CACHE) < 4096:
            _NAME_CACHE[key] = name
    return name


_DEG = signals.DEG
# Largest physical change per 20 ms tick, SI, in channel order: speedometer (50 m/s²),
# steering wheel (1500 deg/s, a fast human), yaw rate (10 rad/s²), lateral acceleration
# (250 m/s³), brake (not limited: units as recorded), four wheel speeds (50 m/s², locking).
DEFAULT_SLEW_PER_TICK = (1.0, 30 * _DEG, 0.2, 5.0, math.inf, 1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class FaultConfig(Config):
    """Thresholds of :class:`InputGuard` and of the sensor's fallback (SI units)."""

    max_gap_ticks: int = 50
    """Longest run of missing ticks that is bridged; a longer one restarts the sensor."""
    max_bad_rows: int = 5
    """Bad (substituted, held or interpolated) rows tolerated in the ML window."""
    spike_confirm_ticks: int = 3
    stuck_ticks: int = 50
    slew_per_tick: tuple[float, ...] = DEFAULT_SLEW_PER_TICK
    stuck_reference_range: tuple[float, ...] = (2.0, 0.3, 0.05, 1.0, math.inf, 2.0, 2.0, 2.0, 2.0)
    """Range the channel's reference must span during ``stuck_ticks`` to call it stuck:
    speedometer and wheels vs the other wheels (m/s), steering vs the steering implied by
    ψ̇ (rad), yaw rate vs the kinematic ψ̇ (rad/s), a_y vs v·ψ̇ (m/s²); brake: never."""
    wheel_dropout_abs: float = 2.0
    wheel_dropout_rel: float = 0.3
    """A wheel is dropped out when it differs from the others' median by more than
    ``abs + rel·|median|`` (m/s)."""
    standstill_speed: float = 0.5
    reverse_speed: float = -0.3
    fallback_inflation: float = 4.0
    """Fallback variance: at least this times VMM-2's P_ββ and the recent clean variance."""
    fallback_floor_deg: float = 1.0
    """Fallback standard deviation floor (deg)."""
    fault_inflation: float = 2.0
    """Variance factor while the ML window holds a few bad rows or an input is substituted."""
    max_age_s: float = 0.1
    """A pushed channel older than this at a tick is stale."""

    _constraints: ClassVar[Constraints] = {
        "max_gap_ticks": [Interval(int, 1, None)],
        "max_bad_rows": [Interval(int, 0, None)],
        "spike_confirm_ticks": [Interval(int, 1, None)],
        "stuck_ticks": [Interval(int, 2, None)],
        "wheel_dropout_abs": [positive()],
        "wheel_dropout_rel": [Interval(float, 0, None)],
        "standstill_speed": [Interval(float, 0, None)],
        "reverse_speed": [Interval(float, None, 0)],
        "fallback_inflation": [Interval(float, 1, None)],
        "fallback_floor_deg": [positive()],
        "fault_inflation": [Interval(float, 1, None)],
        "max_age_s": [positive()],
    }

    def _check(self) -> None:
        from uahl.errors import ConfigError

        for name in ("slew_per_tick", "stuck_reference_range"):
            values = getattr(self, name)
            if len(values) != N_INPUTS or not all(v > 0 for v in values):
                raise ConfigError(f"FaultConfig.{name}: need {N_INPUTS} positive values")


_PARTNER = {I_WHEEL_FL: I_WHEEL_FR, I_WHEEL_FR: I_WHEEL_FL, I_WHEEL_RL: I_WHEEL_RR,
            I_WHEEL_RR: I_WHEEL_RL}  # fmt: skip
_LOW = tuple(c.plausible_si[0] for c in signals.INPUT_CHANNELS)
_HIGH = tuple(c.plausible_si[1] for c in signals.INPUT_CHANNELS)
_CHANNELS = range(N_INPUTS)
_NO_BAD = [False] * N_INPUTS
_INVALID, _SPIKE, _STUCK, _WHEEL = (int(f) for f in (Flag.INVALID_VALUE, Flag.SPIKE, Flag.STUCK,
                                                    Flag.WHEEL_FAULT))  # fmt: skip


class InputGuard:
    """Checks and repairs one input row per tick; keeps the per-channel detector state.

    Plain Python floats (9 values a tick: cheaper than numpy, and maps to embedded code).
    """

    def __init__(self, params: VehicleParams, config: FaultConfig | None = None) -> None:
        self.config = config or FaultConfig()
        self._inv_rs = 1.0 / params.steering_ratio
        self._offset = getattr(params, "steering_offset", 0.0)
        self._l = params.wheelbase
        self._slew = tuple(float(v) for v in self.config.slew_per_tick)
        self._stuck_range = tuple(float(v) for v in self.config.stuck_reference_range)
        self._dropout_abs = float(self.config.wheel_dropout_abs)
        self._dropout_rel = float(self.config.wheel_dropout_rel)
        # Channels that can be stuck: a finite reference range (brake: never).
        self._stuck_channels = tuple(i for i in _CHANNELS if math.isfinite(self._stuck_range[i]))
        self._stuck_mask = [i in self._stuck_channels for i in _CHANNELS]
        self.reset()

    def reset(self) -> None:
        n = N_INPUTS
        self.last_good: list[float] | None = None
        self._last_raw: tuple[float, ...] | list[float] = (math.nan,) * n
        self._prev_seen: tuple[float, ...] = (math.nan,) * n
        self._spike_count = [0] * n
        self._spike_level = [math.nan] * n
        self._same_count = [0] * n
        self._ref_min = [math.inf] * n
        self._ref_max = [-math.inf] * n
        self.stuck = [False] * n
        self._since = [1] * n  # ticks since the channel's last trusted value
        self.faults: tuple[str, ...] = ()
        """What the last :meth:`check` found, ``"<channel>_<fault>"`` (nan, implausible,
        spike, dropout, stuck); empty for a clean row."""

    # ------------------------------------------------------------------ references
    def _references(self, x: list[float]) -> list[float]:
        """Per channel, a value from the other channels that moves when it should."""
        fl, fr, rl, rr = (x[i] for i in I_WHEELS)
        total = fl + fr + rl + rr
        v = 0.25 * total
        ref = [math.nan] * N_INPUTS
        for i in I_WHEELS:
            ref[i] = (total - x[i]) / 3.0
        ref[I_SPEEDOMETER] = v
        if v > 5.0:  # the kinematic relations are meaningless near standstill
            ref[I_YAW_RATE] = v * math.tan((x[I_STEERING] - self._offset) * self._inv_rs) / self._l
            ref[I_LAT_ACC] = v * x[I_YAW_RATE]
            ref[I_STEERING] = math.atan(x[I_YAW_RATE] * self._l / v) / self._inv_rs + self._offset
        return ref

    def substitute(self, x: list[float], i: int, bad: list[bool]) -> float:
        """Value for channel ``i`` from the channels not marked ``bad`` (else the last good)."""
        ok = [x[j] for j in I_WHEELS if not bad[j]]
        v = sum(ok) / len(ok) if ok else math.nan
        if i in _PARTNER:
            return x[_PARTNER[i]] if not bad[_PARTNER[i]] else (v if ok else self._held(i))
        if i == I_SPEEDOMETER and ok and self.last_good is not None:
            g = self.last_good
            return v + g[I_SPEEDOMETER] - 0.25 * sum(g[j] for j in I_WHEELS)
        if i == I_YAW_RATE and ok and not bad[I_STEERING]:
            return v * math.tan((x[I_STEERING] - self._offset) * self._inv_rs) / self._l
        if i == I_LAT_ACC and ok and not bad[I_YAW_RATE]:
            return v * x[I_YAW_RATE]
        return self._held(i)

    def _held(self, i: int) -> float:
        return 0.0 if self.last_good is None else self.last_good[i]

    # ------------------------------------------------------------------ one row
    def check(self, raw, ticks: int = 1) -> tuple[list[float], int, bool]:
        """(finite repaired row, :class:`Flag` bits as an int, row_is_bad) for one raw SI
        row of 9 values; :attr:`faults` names what was found (``"yaw_rate_nan"`` ...).

        ``ticks``: ticks since the previous row (> 1 after a gap: the slew limits scale).
        Written for the per-tick cost (plain floats and ints, one pass per detector, no
        enum arithmetic); :meth:`_check_slow` keeps the general path for rows with faults.
        """
        if ticks > 1:
            self._since = [k + ticks - 1 for k in self._since]
        x = [float(v) for v in raw]
        # NaN fails the comparison too
        invalid = [not (lo <= v <= hi) for v, lo, hi in zip(x, _LOW, _HIGH, strict=True)]
        if True in self.stuck:
            return self._check_slow(x, invalid)
        spikes = self._spikes(x, invalid)
        if True in invalid or True in spikes or not self._wheels_agree(x):
            return self._check_slow(x, invalid, spikes)
        self._update_stuck(x, _NO_BAD)
        if True in self.stuck:
            return self._check_slow(x, invalid, spikes, stuck_done=True)
        self._since = [1] * N_INPUTS
        self.faults = ()
        self.last_good = x
        return x, 0, False

    def _check_slow(self, x: list[float], invalid: list[bool], spikes: list[bool] | None = None,
                    stuck_done: bool = False) -> tuple[list[float], int, bool]:  # fmt: skip
        """The row with a fault (or a wheel to look at closely): detect, name, substitute.

        A channel found stuck stays stuck while its raw value does not change: it is not
        compared with its substitute (the jump would look like a spike, and a level that
        is then confirmed would pass as good until the stuck test has seen another run).
        """
        held = _NO_BAD
        if spikes is None:
            held = [s and a == r for s, a, r in zip(self.stuck, x, self._last_raw, strict=True)]
            skip = [a or h for a, h in zip(invalid, held, strict=True)]
            spikes = self._spikes(x, skip)
        flags = 0
        if True in invalid:
            flags |= _INVALID
        if True in spikes:
            flags |= _SPIKE
        bad = [a or b or h for a, b, h in zip(invalid, spikes, held, strict=True)]
        wheel_bad = self._wheel_dropouts(x, bad)
        if wheel_bad:
            flags |= _WHEEL
            for i in wheel_bad:
                bad[i] = True
        if not stuck_done:
            self._update_stuck(x, bad, held)
        if True in self.stuck:
            flags |= _STUCK
            bad = [a or b for a, b in zip(bad, self.stuck, strict=True)]
        # A spike keeps its limit (it is being rejected); a missing value widens it.
        self._since = [k + 1 if b else 1 for k, b in zip(self._since, invalid, strict=True)]
        any_bad = True in bad
        self.faults = self._names(x, invalid, spikes, wheel_bad) if any_bad else ()
        if any_bad:
            for i in _CHANNELS:
                if bad[i]:
                    x[i] = self.substitute(x, i, bad)
            x = [v if math.isfinite(v) else 0.0 for v in x]  # nothing good seen yet
        self.last_good = x
        return x, flags, any_bad

    def _names(self, x: list[float], invalid: list[bool], spikes: list[bool],
               wheel_bad: list[int]) -> tuple[str, ...]:  # fmt: skip
        """``"<channel>_<fault>"`` for each channel found bad on this row (raw values)."""
        out = []
        for i in _CHANNELS:
            key = INPUT_KEYS[i]
            if invalid[i]:
                out.append(f"{key}_nan" if math.isnan(x[i]) else f"{key}_implausible")
            elif spikes[i]:
                out.append(f"{key}_spike")
            elif i in wheel_bad:
                out.append(f"{key}_dropout")
            elif self.stuck[i]:
                out.append(f"{key}_stuck")
        return tuple(out)

    def _wheels_agree(self, x: list[float]) -> bool:
        """No wheel far from the median of the other three (all four valid): the fast
        form of :meth:`_wheel_dropouts` (the median of three others is the second or the
        third of the four sorted values)."""
        w = [x[i] for i in I_WHEELS]
        s = sorted(w)
        lo, hi = s[1], s[2]
        a, r = self._dropout_abs, self._dropout_rel
        for v in w:
            med = hi if v <= lo else lo
            if abs(v - med) > a + r * abs(med):
                return False
        return True

    def hold(self) -> list[float]:
        """A tick without a sample: the last good row again (every channel untrusted)."""
        self._since = [k + 1 for k in self._since]
        return list(self.last_good) if self.last_good is not None else [0.0] * N_INPUTS

    def _spikes(self, x: list[float], invalid: list[bool]) -> list[bool]:
        """Jumps beyond the slew limit from the last good value, until confirmed."""
        g = self.last_good
        if g is None:
            return _NO_BAD
        jumps = [abs(a - b) > s * k for a, b, s, k in zip(x, g, self._slew, self._since,
                                                           strict=True)]  # fmt: skip
        if True not in jumps:  # the usual row: no channel jumped (NaN does not compare)
            self._spike_count = [0] * N_INPUTS
            return _NO_BAD
        out = [False] * N_INPUTS
        confirm = self.config.spike_confirm_ticks
        for i in _CHANNELS:
            limit = self._slew[i] * self._since[i]  # a longer gap allows a larger change
            if invalid[i] or not abs(x[i] - g[i]) > limit:
                self._spike_count[i] = 0
                continue
            if abs(x[i] - self._spike_level[i]) <= limit:  # the same new level again
                self._spike_count[i] += 1
            else:
                self._spike_count[i], self._spike_level[i] = 1, x[i]
            # A real step: accepted, and stays accepted while the level holds. (The count
            # is not reset here: a level that another check rejects, such as a dead wheel
            # at 0, keeps jumping from its substitute, and must not turn into a spike again.)
            if self._spike_count[i] < confirm:
                out[i] = True
        return out

    def _wheel_dropouts(self, x: list[float], bad: list[bool]) -> list[int]:
        cfg = self.config
        out = []
        for i in I_WHEELS:
            others = sorted(x[j] for j in I_WHEELS if j != i and not bad[j])
            if bad[i] or len(others) < 2:
                continue
            k = len(others)
            med = others[k // 2] if k % 2 else 0.5 * (others[k // 2 - 1] + others[k // 2])
            if abs(x[i] - med) > cfg.wheel_dropout_abs + cfg.wheel_dropout_rel * abs(med):
                out.append(i)
        return out

    def _update_stuck(self, x: list[float], bad: list[bool], held: list[bool] = _NO_BAD) -> None:
        """Exactly repeated values while the channel's reference moves → stuck.

        The reference range of a run of repeats starts at the reference of the row before
        the first repeat; it is computed only when a run starts (exact floats rarely
        repeat, so most rows compute no reference at all)."""
        last = self._last_raw
        if bad is _NO_BAD:
            seen = tuple(x)
            same = [a == b and m for a, b, m in zip(x, last, self._stuck_mask, strict=True)]
            self._last_raw = seen
        else:
            g = self.last_good
            seen = tuple(g[i] if (bad[i] and g is not None) else (0.0 if bad[i] else x[i])
                         for i in _CHANNELS)  # fmt: skip
            # a stuck channel's unchanged value (``held``) goes on counting as a repeat
            same = [(not b or h) and a == r and m
                    for a, r, b, h, m in zip(x, last, bad, held, self._stuck_mask,
                                             strict=True)]  # fmt: skip
            self._last_raw = tuple(r if b else a for a, r, b in zip(x, last, bad, strict=True))
        prev, self._prev_seen = self._prev_seen, seen
        if True not in same:
            self._same_count = [0] * N_INPUTS
            self.stuck = [False] * N_INPUTS
            return
        ref = self._references(seen)
        start = None
        need = self.config.stuck_ticks - 1
        count, lo, hi = self._same_count, self._ref_min, self._ref_max
        for i in self._stuck_channels:  # brake (infinite range): never stuck
            if not same[i]:
                count[i] = 0
                self.stuck[i] = False
                continue
            if count[i] == 0:  # a run starts: its range starts at the previous reference
                start = self._references(prev) if start is None else start
                lo[i] = hi[i] = start[i]
            r = ref[i]
            count[i] += 1
            if r == r:  # r == r: not NaN
                lo[i] = min(lo[i], r)
                hi[i] = max(hi[i], r)
            else:
                lo[i] = hi[i] = r
            self.stuck[i] = count[i] >= need and hi[i] - lo[i] > self._stuck_range[i]


def motion_state(x, config: FaultConfig) -> Flag:
    """STANDSTILL / REVERSING from a repaired row (wheel speeds and speedometer)."""
    return Flag(motion_bits(x, config))


_REVERSING, _STANDSTILL = int(Flag.REVERSING), int(Flag.STANDSTILL)


def motion_bits(x, config: FaultConfig) -> int:
    """:func:`motion_state` as an int (the sensor's per-tick path)."""
    v = 0.25 * (x[I_WHEEL_FL] + x[I_WHEEL_FR] + x[I_WHEEL_RL] + x[I_WHEEL_RR])
    if v < config.reverse_speed or x[I_SPEEDOMETER] < config.reverse_speed:
        return _REVERSING
    if abs(v) < config.standstill_speed:
        return _STANDSTILL
    return 0
