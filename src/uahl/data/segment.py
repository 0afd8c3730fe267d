"""Scenarios for recordings without a manifest: cut deterministically, label from signals.

A real ReV-StED file comes without scenario boundaries; as one scenario of maneuver
"unknown" the scenario-level split degenerates to whole files. :func:`cut_scenarios`
cuts a recording by rules on the onboard signals only, in this order:

1. **hard cuts** where a signal jumps faster than a car can change it (the speedometer by
   more than ``jump_accel`` m/s² over one step, the steering wheel faster than
   ``jump_steer_rate`` rad/s, the yaw rate faster than ``jump_yaw_accel`` rad/s²): two
   recordings or maneuvers joined end to end;
2. **standstills** (speed below ``standstill_speed`` for at least ``standstill_s``) are
   left out of every scenario (β is undefined at standstill);
3. **long straights** (smoothed |a_y| below ``straight_ay`` and |yaw rate| below
   ``straight_yaw`` for at least ``straight_s``) become scenarios of their own;
4. pieces shorter than ``min_length_s`` join the neighbour in the same stretch
   (pieces of a stretch that is itself too short stay as they are; below 1 s dropped);
5. pieces longer than ``max_length_s`` are split into equal parts, each cut moved to the
   calmest sample (lowest smoothed |a_y|) nearby.

:func:`label_maneuver` names each piece by a class of :data:`MANEUVER_CLASSES` from the
steering, yaw rate and lateral acceleration (see its docstring), so that
:func:`uahl.data.splits.split_scenarios` stratifies real folders as it does simulated ones.
Every rule is a fixed function of the signals: the same file always gives the same cuts.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
from scipy.ndimage import uniform_filter1d

from uahl import signals
from uahl.config import Config, Constraints, positive
from uahl.data.recording import Recording, Scenario

MANEUVER_CLASSES = ("constant_radius", "slalom_lane_change", "step_steer", "straight", "mixed")


@dataclass(frozen=True)
class CutConfig(Config):
    """Thresholds of :func:`cut_scenarios` (SI units)."""

    jump_accel: float = 30.0
    jump_steer_rate: float = 40.0
    jump_yaw_accel: float = 15.0
    standstill_speed: float = 0.5
    standstill_s: float = 1.0
    straight_ay: float = 0.5
    straight_yaw: float = 0.03
    straight_s: float = 20.0
    min_length_s: float = 10.0
    max_length_s: float = 120.0
    smooth_s: float = 1.0

    _constraints: ClassVar[Constraints] = {
        name: [positive()]
        for name in (
            "jump_accel", "jump_steer_rate", "jump_yaw_accel", "standstill_speed",
            "standstill_s", "straight_ay", "straight_yaw", "straight_s", "min_length_s",
            "max_length_s", "smooth_s",
        )
    }  # fmt: skip

    def _check(self) -> None:
        from uahl.errors import ConfigError

        if self.max_length_s < 2 * self.min_length_s:
            raise ConfigError(
                f"CutConfig.max_length_s ({self.max_length_s}) must be at least twice "
                f"min_length_s ({self.min_length_s}), so that a split part is long enough"
            )


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of every run of True."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def hard_cuts(rec: Recording, config: CutConfig = CutConfig()) -> np.ndarray:
    """Rows ``i`` where a signal jumps between rows ``i - 1`` and ``i`` (rule 1)."""
    dt = np.diff(rec.time)
    x = rec.inputs
    rate = np.abs(np.diff(x[:, [signals.I_SPEEDOMETER, signals.I_STEERING,
                                signals.I_YAW_RATE]], axis=0)) / dt[:, None]  # fmt: skip
    limit = np.array([config.jump_accel, config.jump_steer_rate, config.jump_yaw_accel])
    return np.flatnonzero((rate > limit).any(axis=1)) + 1


def _stretches(rec: Recording, config: CutConfig, rate: float) -> list[tuple[int, int]]:
    """Rules 1-2: the moving stretches between hard cuts and standstills."""
    n = len(rec)
    moving = np.abs(rec.inputs[:, signals.I_SPEEDOMETER]) >= config.standstill_speed
    for a, b in _runs(~moving):
        if b - a < config.standstill_s * rate:
            moving[a:b] = True  # a short slow moment is not a standstill
    bounds = np.zeros(n, dtype=bool)
    bounds[hard_cuts(rec, config)] = True
    out = []
    for a, b in _runs(moving):
        starts = [a, *(int(i) for i in np.flatnonzero(bounds[a + 1 : b]) + a + 1)]
        out += list(zip(starts, [*starts[1:], b], strict=True))
    return out


def _smoothed_ay(rec: Recording, config: CutConfig, rate: float) -> np.ndarray:
    width = max(1, int(round(config.smooth_s * rate)))
    return np.abs(uniform_filter1d(rec.inputs[:, signals.I_LAT_ACC], width, mode="nearest"))


def _split_straights(
    a: int, b: int, calm: np.ndarray, config: CutConfig, rate: float
) -> list[tuple[int, int]]:
    """Rule 3: a long straight inside ``[a, b)`` becomes a piece of its own."""
    cuts = {a, b}
    for s, e in _runs(calm[a:b]):
        if e - s >= config.straight_s * rate:
            cuts |= {a + int(s), a + int(e)}
    edges = sorted(cuts)
    return list(zip(edges[:-1], edges[1:], strict=True))


def _merge_short(pieces: list[tuple[int, int]], min_rows: int) -> list[tuple[int, int]]:
    """Rule 4: a short piece joins its shorter neighbour (within one stretch)."""
    pieces = list(pieces)
    while len(pieces) > 1:
        lengths = [b - a for a, b in pieces]
        k = int(np.argmin(lengths))
        if lengths[k] >= min_rows:
            break
        if k == 0:
            j = 1
        elif k == len(pieces) - 1:
            j = k - 1
        else:
            j = k - 1 if lengths[k - 1] <= lengths[k + 1] else k + 1
        lo, hi = min(j, k), max(j, k)
        pieces[lo : hi + 1] = [(pieces[lo][0], pieces[hi][1])]
    return pieces


def _split_long(
    a: int, b: int, ay: np.ndarray, max_rows: int, min_rows: int
) -> list[tuple[int, int]]:
    """Rule 5: equal parts, each cut moved to the calmest sample within a tenth of a part."""
    parts = int(np.ceil((b - a) / max_rows))
    if parts <= 1:
        return [(a, b)]
    size = (b - a) / parts
    reach = max(1, int(size / 10))
    edges = [a]
    for k in range(1, parts):
        centre = a + int(round(k * size))
        lo = max(edges[-1] + min_rows, centre - reach)
        hi = min(b - min_rows, centre + reach)
        edges.append(lo + int(np.argmin(ay[lo:hi])) if hi > lo else centre)
    edges.append(b)
    return list(zip(edges[:-1], edges[1:], strict=True))


def cut_scenarios(rec: Recording, config: CutConfig = CutConfig()) -> tuple[Scenario, ...]:
    """Scenarios of a recording without a manifest, labelled (see the module docstring).

    Ids are ``f"{rec.name}/a{k:03d}"`` in row order; ``maneuver`` is
    :func:`label_maneuver` of the piece.
    """
    if len(rec) < 2:
        return ()
    rate = rec.sample_rate
    ay = _smoothed_ay(rec, config, rate)
    yaw = np.abs(rec.inputs[:, signals.I_YAW_RATE])
    calm = (ay < config.straight_ay) & (yaw < config.straight_yaw)
    min_rows = int(round(config.min_length_s * rate))
    max_rows = int(round(config.max_length_s * rate))
    pieces: list[tuple[int, int]] = []
    for a, b in _stretches(rec, config, rate):
        merged = _merge_short(_split_straights(a, b, calm, config, rate), min_rows)
        for s, e in merged:
            pieces += _split_long(s, e, ay, max_rows, min_rows)
    pieces = [(a, b) for a, b in pieces if b - a >= rate]  # under 1 s: no scenario
    return tuple(
        Scenario(
            scenario_id=f"{rec.name}/a{k:03d}",
            start=int(a),
            stop=int(b),
            maneuver=label_maneuver(rec.inputs[a:b], rate),
        )
        for k, (a, b) in enumerate(pieces)
    )


def _sign_changes(x: np.ndarray, threshold: float) -> int:
    """Sign changes of ``x`` with hysteresis: only excursions beyond ±threshold count."""
    state = np.sign(x) * (np.abs(x) > threshold)
    state = state[state != 0]
    return int(np.count_nonzero(np.diff(state)))


def label_maneuver(inputs: np.ndarray, rate_hz: float) -> str:
    """The maneuver class of one piece of SI inputs ``(N, 9)``, by the first rule that fits:

    * ``straight``: smoothed |a_y| above 1 m/s² in under 10 % of the samples;
    * ``step_steer``: at constant speed (standard deviation below 1 m/s), at least 4 fast
      steering ramps (above 3 rad/s at the wheel), at least half the turning time spent
      holding the wheel (below 0.2 rad/s) and at least 30 % of the time near straight
      ahead (the returns between the steps);
    * ``slalom_lane_change``: the steering (or the lateral acceleration) changes sign at
      least 6 times a minute, with hysteresis at 30 % of its 95th percentile;
    * ``constant_radius``: turning (|a_y| > 1 m/s²) at least 60 % of the time, 90 % of
      it to one side;
    * ``mixed``: everything else (test-track driving, figure-eights).
    """
    n = inputs.shape[0]
    if n < 2:
        return "mixed"
    width = max(1, int(round(0.5 * rate_hz)))
    ay = uniform_filter1d(inputs[:, signals.I_LAT_ACC], width, mode="nearest")
    sw = uniform_filter1d(inputs[:, signals.I_STEERING], max(1, width // 5), mode="nearest")
    minutes = n / rate_hz / 60.0
    turning = np.abs(ay) > 1.0
    if turning.mean() < 0.1:
        return "straight"
    sw_rate = np.abs(np.gradient(sw) * rate_hz)
    p95 = float(np.percentile(np.abs(sw), 95))
    held = (sw_rate < 0.2) & (np.abs(sw) > 0.5 * p95)
    near_zero = np.abs(sw) < 0.1 * p95
    ramps = len(_runs(sw_rate > 3.0))
    steady_speed = float(np.std(inputs[:, signals.I_SPEEDOMETER])) < 1.0
    if (
        steady_speed
        and ramps >= 4
        and held.sum() >= 0.5 * turning.sum()
        and near_zero.mean() >= 0.3
    ):
        return "step_steer"
    changes = max(
        _sign_changes(sw, 0.3 * p95),
        _sign_changes(ay, 0.3 * float(np.percentile(np.abs(ay), 95))),
    )
    if changes >= 6 * minutes:
        return "slalom_lane_change"
    side = np.sign(ay[turning])
    if turning.mean() >= 0.6 and max(np.mean(side > 0), np.mean(side < 0)) >= 0.9:
        return "constant_radius"
    return "mixed"


def with_cut_scenarios(rec: Recording, config: CutConfig = CutConfig()) -> Recording:
    """``rec`` with :func:`cut_scenarios` as its scenarios (a note says so)."""
    scenarios = cut_scenarios(rec, config)
    kinds = ", ".join(
        f"{m} {sum(s.maneuver == m for s in scenarios)}"
        for m in MANEUVER_CLASSES
        if any(s.maneuver == m for s in scenarios)
    )
    note = f"no manifest: cut into {len(scenarios)} scenario(s) from the signals ({kinds})"
    return replace(rec, scenarios=scenarios, notes=(*rec.notes, note))
