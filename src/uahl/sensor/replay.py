"""A logged drive replayed through the streaming sensor as a stream (``uahl run``).

:func:`replay` feeds a recording's rows to :class:`~uahl.sensor.stream.VirtualSensor`
in file order on the nominal 50 Hz clock, the way the car would have seen them, and
yields one estimate per nominal tick:

* a tick without a sample (a gap of up to ``FaultConfig.max_gap_ticks``) is stepped
  without a sample (the sensor holds the last inputs, flag ``gap``);
* a longer gap restarts the sensor (flag ``restart`` on the first row after it); its
  ticks are not written (holding inputs for longer than the limit would be invented);
* a sample with the previous sample's time or an earlier one is dropped by the sensor
  (``duplicate``, ``out_of_order``): no tick of its own, its flag goes onto the tick it
  repeats;
* damaged values (NaN, impossible, spikes, stuck channels, a dead wheel) are repaired and
  flagged by the sensor's input checks (:mod:`uahl.sensor.faults`).

:class:`ReplaySummary` counts what was flagged, for the one-line report at the end.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from uahl.sensor.estimate import Estimate
from uahl.sensor.faults import Flag, flag_names
from uahl.sensor.stream import VirtualSensor

_DROPPED = Flag.DUPLICATE | Flag.OUT_OF_ORDER


@dataclass
class ReplaySummary:
    """What a replay flagged: ticks per label, dropped samples, restarts."""

    ticks: int = 0
    flagged: int = 0
    labels: Counter = field(default_factory=Counter)
    dropped: Counter = field(default_factory=Counter)
    restarts: list[tuple[float, float]] = field(default_factory=list)
    """(time of the first sample after the gap, gap length in s) per restart."""
    no_time: int = 0
    """Rows without a usable timestamp before the first one (not replayed)."""

    def count(self, est: Estimate, names: str) -> None:
        self.ticks += 1
        if names != "ok":
            self.flagged += 1
        for label in names.split("|"):
            if label != "ok":
                self.labels[label] += 1

    def line(self) -> str:
        """``flagged 95 of 1000 ticks: gap 40, yaw_rate_nan 20, ...; 1 restart ...``."""
        share = 100.0 * self.flagged / self.ticks if self.ticks else 0.0
        text = f"flagged {self.flagged} of {self.ticks} ticks ({share:.1f} %)"
        if self.labels:
            text += ": " + ", ".join(f"{k} {n}" for k, n in self.labels.items())
        extra = [f"{n} {k} sample(s) dropped" for k, n in self.dropped.items()]
        extra += [f"restart after {gap:.3g} s without samples at t = {t:.3f} (gap not written)"
                  for t, gap in self.restarts]  # fmt: skip
        if self.no_time:
            extra.append(f"{self.no_time} leading row(s) without a usable time skipped")
        return text + ("; " + "; ".join(extra) if extra else "")


def replay(
    sensor: VirtualSensor,
    time: np.ndarray,
    inputs: np.ndarray,
    *,
    extra_faults: Sequence[str] = (),
    summary: ReplaySummary | None = None,
) -> Iterator[tuple[Estimate, int | None, str]]:
    """(estimate, file row or None for a tick without a sample, flag names) per nominal
    tick; see the module docstring. ``extra_faults``: labels that hold for the whole file
    (e.g. ``"brake_pressure_two_valued"``, :func:`uahl.data.validate.check_distribution`),
    added to every tick's flags."""
    summary = summary if summary is not None else ReplaySummary()
    extra = tuple(extra_faults)
    dt, max_gap = sensor.dt, sensor.faults.max_gap_ticks
    pending: tuple[Estimate, int | None] | None = None
    t_last: float | None = None
    rows = np.asarray(inputs, dtype=np.float64).tolist()
    for i, (t, x) in enumerate(zip(np.asarray(time, dtype=np.float64).tolist(), rows,
                                   strict=True)):  # fmt: skip
        if t_last is None and not math.isfinite(t):
            summary.no_time += 1
            continue
        ticks: list[tuple[Estimate, int | None]] = []
        if t_last is not None and math.isfinite(t) and t > t_last:
            missing = round((t - t_last) / dt) - 1
            if 1 <= missing <= max_gap:
                ticks += [(sensor.step(None, t_last + k * dt), None) for k in range(1, missing + 1)]
            elif missing > max_gap:
                summary.restarts.append((t, t - t_last))
        est = sensor.step(x, t)
        if est.flags & _DROPPED and pending is not None and not ticks:
            new = est.flags & _DROPPED
            summary.dropped[flag_names(new)] += 1
            pending = (replace(pending[0], flags=pending[0].flags | new), pending[1])
            continue
        t_last = t
        ticks.append((est, i))
        for e, row in ticks:
            if pending is not None:
                yield _named(pending, extra, summary)
            pending = (e, row)
    if pending is not None:
        yield _named(pending, extra, summary)


def _named(item: tuple[Estimate, int | None], extra: tuple[str, ...],
           summary: ReplaySummary) -> tuple[Estimate, int | None, str]:  # fmt: skip
    est, row = item
    names = flag_names(est.flags, est.faults, extra)
    summary.count(est, names)
    return est, row, names
