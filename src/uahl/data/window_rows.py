"""Which windows a set of recordings holds, and the rows of their t = L (no torch).

One enumeration serves training and scoring alike: a window of encoder length L and
forecast F starts at every ``stride``-th row of a scenario (from its first row) and needs
L + F rows inside that scenario; its t = L is the row ``start + L - 1``. In a recording
with a target, a window whose F + 1 targets (rows t … t+F) hold a NaN is left out.
:class:`uahl.data.windows.WindowDataset` builds its batches on these rows;
:func:`window_set` keeps what the tables need at t = L (truth, speedometer, lateral
acceleration, scenario) for the evaluation and the fusion data D_f.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from uahl.data.recording import EXACT_BETA, Recording
from uahl.errors import DataError
from uahl.signals import IDX


class Segment(NamedTuple):
    """One chosen scenario: rows ``[start, stop)`` of recording ``recording``."""

    recording: int
    start: int
    stop: int
    scenario_id: str


def scenario_segments(
    recordings: Sequence[Recording], scenario_ids: Collection[str] | None = None
) -> list[Segment]:
    """The chosen scenarios (None: all) in recording order; scenario ids must be unique
    across the recordings, and every asked-for id must exist."""
    wanted = None if scenario_ids is None else set(scenario_ids)
    seen: set[str] = set()
    segments = []
    for i, rec in enumerate(recordings):
        for sc in rec.scenarios:
            if sc.scenario_id in seen:
                raise DataError(
                    f"scenario id {sc.scenario_id!r} occurs twice; scenario ids must be unique "
                    f"across the dataset",
                    file=rec.source or rec.name,
                )
            seen.add(sc.scenario_id)
            if wanted is None or sc.scenario_id in wanted:
                segments.append(Segment(i, sc.start, sc.stop, sc.scenario_id))
    if wanted is not None:
        unknown = sorted(wanted - seen)
        if unknown:
            raise DataError(f"unknown scenario id(s) {unknown[:5]} ({len(unknown)} in total)")
    return segments


@dataclass(frozen=True)
class WindowRows:
    """One entry per window: its recording, its segment (index into the segments) and the
    row of its t = L in the recording."""

    recording: np.ndarray
    segment: np.ndarray
    row: np.ndarray

    def __len__(self) -> int:
        return int(self.row.size)


def _complete_target(target: np.ndarray, rows: np.ndarray, forecast: int) -> np.ndarray:
    """Which windows (t = L at ``rows``) have no NaN among their targets t … t+F."""
    nan_before = np.concatenate(([0], np.cumsum(np.isnan(target))))  # NaNs before each row
    return nan_before[rows + forecast + 1] == nan_before[rows]


def window_rows(
    recordings: Sequence[Recording],
    segments: Sequence[Segment],
    encoder_length: int,
    forecast_length: int,
    *,
    stride: int = 1,
    skip_nan_target: bool = True,
) -> WindowRows:
    """The windows of ``segments`` (module docstring), segment by segment."""
    L, F = int(encoder_length), int(forecast_length)
    recording, segment, row = [], [], []
    for k, (i, start, stop, _) in enumerate(segments):
        t = start + np.arange(0, max(stop - start - (L + F) + 1, 0), stride, dtype=np.int64)
        t += L - 1
        target = recordings[i].target
        if skip_nan_target and target is not None:
            t = t[_complete_target(target, t, F)]
        recording.append(np.full(t.size, i, dtype=np.int64))
        segment.append(np.full(t.size, k, dtype=np.int64))
        row.append(t)

    def cat(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts) if parts else np.empty(0, dtype=np.int64)

    return WindowRows(cat(recording), cat(segment), cat(row))


@dataclass
class WindowSet:
    """The windows at t = L with what the tables need, one entry per window."""

    recordings: list[Recording]
    recording_index: np.ndarray
    row: np.ndarray
    """Row of t = L in its recording."""
    truth: np.ndarray
    speed: np.ndarray
    """Speedometer v_s, m/s (Table 2)."""
    lat_acc: np.ndarray
    scenario: np.ndarray
    window: tuple[int, int, int]
    """(L, B, F)."""
    stride: int = 1
    exact: np.ndarray | None = None
    """The simulator's exact β at t = L (rad) when every recording holds it
    (``extra[EXACT_BETA]``), else None."""

    def __len__(self) -> int:
        return int(self.row.size)

    def at(self, per_recording: Sequence[np.ndarray]) -> np.ndarray:
        """Per-sample arrays (one per recording) sampled at the windows' rows."""
        out = np.empty(len(self))
        for i in np.unique(self.recording_index):
            sel = self.recording_index == i
            out[sel] = np.asarray(per_recording[int(i)])[self.row[sel]]
        return out

    def maneuvers(self, names: Mapping[str, str]) -> np.ndarray:
        return np.array([names.get(s, "") for s in self.scenario], dtype=object)


def window_set(
    recordings: Sequence[Recording],
    window: tuple[int, int, int],
    *,
    scenario_ids: Sequence[str] | None = None,
    stride: int = 1,
) -> WindowSet:
    """The windows (encoder L, context B, forecast F) of the given scenarios (None: all),
    with their truth β, speedometer and lateral acceleration at t = L."""
    L, B, F = (int(n) for n in window)
    for rec in recordings:
        if not rec.has_target:
            raise DataError("evaluation needs ground-truth β", file=rec.source or rec.name)
    segments = scenario_segments(recordings, scenario_ids)
    rows = window_rows(recordings, segments, L, F, stride=stride)
    if not len(rows):
        raise DataError(f"no window of {L + F} rows with a complete target in the chosen data")
    ws = WindowSet(
        recordings=list(recordings),
        recording_index=rows.recording,
        row=rows.row,
        truth=np.empty(0),
        speed=np.empty(0),
        lat_acc=np.empty(0),
        scenario=np.array([segments[k].scenario_id for k in rows.segment], dtype=object),
        window=(L, B, F),
        stride=stride,
    )
    ws.truth = ws.at([r.target for r in recordings])
    ws.speed = ws.at([r.inputs[:, IDX["speedometer"]] for r in recordings])
    ws.lat_acc = ws.at([r.inputs[:, IDX["lateral_acceleration"]] for r in recordings])
    if all(EXACT_BETA in r.extra for r in recordings):
        ws.exact = ws.at([r.extra[EXACT_BETA] for r in recordings])
    return ws
