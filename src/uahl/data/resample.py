"""Resampling a recording onto a regular grid with the synchronisation rule.

The onboard models assume one sample rate (50 Hz, :data:`uahl.signals.SAMPLE_RATE_HZ`).
A recording at another rate is put onto the regular grid ``t_0 + k / rate`` by the rule of
:mod:`uahl.data.sync`: every grid time takes the **closest preceding** sample (the last
one with ``time <= t``), so that the result stays causal, as a real-time sensor sees it.
Downsampling (100 Hz -> 50 Hz) keeps every other sample; upsampling (10 Hz -> 50 Hz)
holds each sample until the next one arrives (no interpolated values are invented).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from uahl import signals
from uahl.data.recording import Recording, Scenario, same_rate
from uahl.data.sync import preceding_indices
from uahl.errors import DataError


def _grid(time: np.ndarray, rate_hz: float) -> np.ndarray:
    n = int(np.floor((time[-1] - time[0]) * rate_hz + 1e-9)) + 1
    return time[0] + np.arange(n) / rate_hz


def _move_scenarios(
    scenarios: tuple[Scenario, ...], time: np.ndarray, grid: np.ndarray
) -> tuple[Scenario, ...]:
    """Each scenario keeps the grid times from its first to its last sample's time."""
    moved = []
    last_stop = 0
    for sc in scenarios:
        start = max(int(np.searchsorted(grid, time[sc.start], side="left")), last_stop)
        stop = int(np.searchsorted(grid, time[sc.stop - 1], side="right"))
        if stop > start:
            moved.append(replace(sc, start=start, stop=stop))
            last_stop = stop
    return tuple(moved)


def resample(
    rec: Recording, rate_hz: float = signals.SAMPLE_RATE_HZ
) -> tuple[Recording, str]:
    """``rec`` on the regular ``rate_hz`` grid, and a one-line note of what was done.

    At ``rate_hz`` already (:func:`uahl.data.recording.same_rate`) the recording is
    returned unchanged (the note says so). Inputs, target and every extra channel take the closest
    preceding sample; scenario boundaries move to the grid times of their samples.
    The note is also appended to ``Recording.notes``.
    """
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise DataError(f"resample: the rate must be a positive number of Hz, got {rate_hz!r}")
    measured = rec.sample_rate
    where = rec.source or rec.name
    if same_rate(measured, rate_hz):
        return rec, f"{where}: at {measured:.4g} Hz, already the wanted {rate_hz:g} Hz: unchanged"
    grid = _grid(rec.time, rate_hz)
    idx = preceding_indices(grid, rec.time)  # grid[0] == time[0]: never -1
    how = "every grid time takes the closest preceding sample"
    if rate_hz > measured:
        how += ", each sample held until the next"
    note = f"{where}: resampled {measured:.4g} Hz -> {rate_hz:g} Hz ({how})"
    out = Recording(
        name=rec.name,
        time=grid,
        inputs=rec.inputs[idx],
        target=None if rec.target is None else rec.target[idx],
        scenarios=_move_scenarios(rec.scenarios, rec.time, grid),
        source=rec.source,
        extra={k: np.asarray(v)[idx] for k, v in rec.extra.items()},
        notes=(*rec.notes, note),
    )
    return out, note
