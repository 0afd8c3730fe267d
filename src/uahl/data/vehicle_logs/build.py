"""Build a :class:`~uahl.data.Recording` on the 50 Hz grid from signals with their own clocks.

Every mapped signal keeps its own timestamps; each grid row takes the **closest preceding**
sample of every signal (:func:`uahl.data.sync.sync_to_reference`, the rule of the paper's
Sensor Synchronization section), so the recording is causal: a row never sees a sample
logged after it. The grid is the absolute raster ``k / rate_hz`` (seconds since the Unix
epoch), from the first raster time at which every signal has a sample to the last sample
of the signal that ends first.

A grid row whose preceding sample of some signal is older than
``max(max_age_s, 3 x that signal's period)`` has no current value for it: the signal has a
gap there (a bus-off, a logger dropout). Holding the old value would be a silent wrong
number, so such rows are an error (``gaps="error"``) or are cut out, the recording being
split into scenarios at the gaps (``gaps="split"``). The :class:`SyncReport` lists for each
signal its measured rate, its gaps (> 1.5 median periods) and the latency the
synchronisation adds (age of the sample each row uses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from uahl import signals
from uahl.data import timebase, validate
from uahl.data.consistency import check_physics
from uahl.data.recording import Recording, Scenario
from uahl.data.sync import preceding_indices, sync_to_reference
from uahl.data.vehicle_logs import units
from uahl.data.vehicle_logs.channel_map import ChannelMap, MapEntry
from uahl.data.vehicle_logs.sources import LogContents, RawSignal
from uahl.errors import DataError

GapPolicy = Literal["error", "split"]
STALE_PERIODS = 3.0
"""A signal is stale on a row when its last sample is older than this many periods
(and older than the map's ``max_age_s``)."""


@dataclass
class SignalSync:
    """Timing of one mapped signal, measured on its own timestamps and on the grid."""

    key: str
    signal: str
    origin: str
    unit: str
    n_samples: int
    rate_hz: float
    first_s: float
    last_s: float
    gaps: list[tuple[float, float]]
    """(start relative to the log's first grid row, length s) of each interval longer
    than 1.5 median periods."""
    latency_mean_s: float = math.nan
    latency_max_s: float = math.nan
    """Age of the sample each grid row uses (the delay the closest-preceding rule adds)."""
    n_duplicates: int = 0
    """Samples dropped because an equal timestamp followed (the later one is kept)."""


@dataclass
class SyncReport:
    file: str
    rate_hz: float
    start_s: float = math.nan
    n_rows: int = 0
    signals: list[SignalSync] = field(default_factory=list)
    cut: list[tuple[float, float, list[str]]] = field(default_factory=list)
    """Grid intervals (start, stop relative to the first row, s) cut out as gaps, with
    the stale signals' keys."""
    n_frames: int = 0
    n_error_frames: int = 0
    unknown_ids: dict[int, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_text(self) -> str:
        lines = [f"log       {self.file}"]
        if self.n_frames:
            unknown = sum(self.unknown_ids.values())
            lines.append(
                f"frames    {self.n_frames} CAN frames, {self.n_error_frames} error frame(s), "
                f"{unknown} frame(s) of {len(self.unknown_ids)} ID(s) not in the DBC"
            )
        lines.append(f"grid      {self.n_rows} rows at {self.rate_hz:g} Hz from t = "
                     f"{self.start_s:.3f} s (closest preceding sample)")  # fmt: skip
        lines.append(f"  {'channel':<22} {'signal':<28} {'rate Hz':>8} {'gaps':>5} "
                     f"{'longest s':>9} {'latency ms mean/max':>20}")  # fmt: skip
        for s in self.signals:
            longest = max((g[1] for g in s.gaps), default=0.0)
            lines.append(
                f"  {s.key:<22} {s.signal[:28]:<28} {s.rate_hz:>8.2f} {len(s.gaps):>5} "
                f"{longest:>9.3f} {1e3 * s.latency_mean_s:>9.1f} / {1e3 * s.latency_max_s:<8.1f}"
            )
        for a, b, keys in self.cut:
            lines.append(f"cut       t = {a:.3f} .. {b:.3f} s: no current sample of "
                         f"{', '.join(keys)}")  # fmt: skip
        for note in self.notes:
            lines.append(f"note      {note}")
        return "\n".join(line.rstrip() for line in lines)


def _clean(raw: RawSignal, entry: MapEntry, file: str,
           as_logged: bool = False) -> tuple[np.ndarray, np.ndarray, int]:  # fmt: skip
    """Time-sorted samples with unique timestamps, finite and in package units.

    NaN samples of the reference β are kept (a reference-sensor dropout; windows whose
    targets contain NaN are skipped); in an input they are an error (kept ``as_logged``)."""
    t, v = raw.time, raw.values
    dropout_ok = entry.key == signals.TARGET.key or as_logged
    bad = np.flatnonzero(~np.isfinite(t) | ~(np.isfinite(v) | (dropout_ok & np.isnan(v))))
    if bad.size:
        raise DataError(
            f"{entry.label}: sample {int(bad[0]) + 1} is {float(v[bad[0]])} at t = "
            f"{float(t[bad[0]]):.6f} s "
            f"({bad.size} non-finite sample(s))",
            file=file,
        )
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    keep = np.append(np.diff(t) > 0, True)  # of equal stamps the last one counts
    return t[keep], v[keep] * entry.factor, int((~keep).sum())


def _declared_unit_check(raw: RawSignal, entry: MapEntry, file: str) -> None:
    """A unit declared in the log that contradicts the map's is an error, not a guess."""
    if not raw.unit.strip():
        return
    logged = units.factor(entry.key, raw.unit)
    if logged is None or not math.isclose(logged, units.factor(entry.key, entry.unit)):
        raise DataError(
            f"{entry.label}: the map says unit {entry.unit!r} but the log declares "
            f"{raw.unit!r} for this signal ({raw.origin})",
            file=file,
        )


def _grid(streams: dict[str, tuple[np.ndarray, np.ndarray]], rate_hz: float,
          start: float | None, file: str) -> np.ndarray:  # fmt: skip
    first = max(t[0] for t, _ in streams.values())
    last = min(t[-1] for t, _ in streams.values())
    period = 1.0 / rate_hz
    k0 = math.ceil(first * rate_hz) if start is None else None
    t0 = k0 / rate_hz if k0 is not None else float(start)
    n = int(math.floor((last - t0) * rate_hz + 1e-9)) + 1
    if n < 2:
        raise DataError(
            f"the mapped signals overlap for {max(last - first, 0):.3g} s only: no grid at "
            f"{rate_hz:g} Hz (latest first sample at {first:.3f}, earliest last at {last:.3f})",
            file=file,
        )
    return (k0 + np.arange(n)) / rate_hz if k0 is not None else t0 + np.arange(n) * period


def measured_rate(t: np.ndarray) -> float:
    """Samples per second over the intervals that are not gaps (jitter averages out)."""
    dt = np.diff(t)
    normal = dt[dt <= timebase.LONG_STEP_FACTOR * validate.median_period(t)]
    return float(normal.size / normal.sum()) if normal.size else math.nan


def _signal_gaps(t: np.ndarray, t_ref: float) -> tuple[float, list[tuple[float, float]]]:
    period = validate.median_period(t)
    dt = np.diff(t)
    idx = np.flatnonzero(dt > timebase.LONG_STEP_FACTOR * period)
    return period, [(float(t[i] - t_ref), float(dt[i])) for i in idx]


COVERAGE_NOTE_S = 1.0
"""A signal starting or ending this much later/earlier than the others is noted."""


def _coverage_notes(streams: dict, entries: dict[str, MapEntry]) -> list[str]:
    """Signals that limit the recording to less than the log's span."""
    first = min(t[0] for t, _ in streams.values())
    last = max(t[-1] for t, _ in streams.values())
    notes = []
    for key, (t, _) in streams.items():
        if t[0] - first > COVERAGE_NOTE_S:
            notes.append(f"{entries[key].label} starts {t[0] - first:.3g} s after the first "
                         f"signal: the recording starts there")  # fmt: skip
        if last - t[-1] > COVERAGE_NOTE_S:
            notes.append(f"{entries[key].label} ends {last - t[-1]:.3g} s before the last "
                         f"signal: the recording ends there")  # fmt: skip
    return notes


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _streams(contents: LogContents, entries: dict[str, MapEntry], file: str,
             as_logged: bool = False):  # fmt: skip
    """Per map key: (time, values in package units), and the dropped duplicate stamps."""
    streams: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    dups: dict[str, int] = {}
    for key, entry in entries.items():
        raw = contents.signals[key][0]
        _declared_unit_check(raw, entry, file)
        t, v, dups[key] = _clean(raw, entry, file, as_logged)
        if t.size < 2:
            raise DataError(f"{entry.label}: only {t.size} sample(s) in the log", file=file)
        streams[key] = (t, v)
    return streams, dups


def _measure(key: str, t: np.ndarray, ticks: np.ndarray, cmap: ChannelMap, raw: RawSignal,
             n_dup: int) -> tuple[SignalSync, np.ndarray]:  # fmt: skip
    """The signal's timing report and the grid rows where it has no current sample."""
    period, sig_gaps = _signal_gaps(t, ticks[0])
    idx = preceding_indices(ticks, t)
    age = ticks - t[np.maximum(idx, 0)]
    dead = (idx < 0) | (age > max(cmap.max_age_s, STALE_PERIODS * period))
    live = age[~dead]
    entry = cmap.entries[key]
    sync = SignalSync(
        key, entry.signal, raw.origin, entry.unit, t.size, measured_rate(t), float(t[0]),
        float(t[-1]), sig_gaps, float(live.mean()) if live.size else math.nan,
        float(live.max()) if live.size else math.nan, n_dup)  # fmt: skip
    return sync, dead


def _gap_error(report: SyncReport, entries: dict[str, MapEntry], first_row: int, file: str):
    a, b, keys = report.cut[0]
    labels = (
        "every mapped signal"
        if len(keys) == len(entries)
        else ", ".join(entries[k].label for k in keys)
    )
    return DataError(
        f"{labels}: no current sample from t = {a:.3f} to {b:.3f} s after the log's start "
        f"({len(report.cut)} such gap(s); a bus-off or logger dropout); read with "
        f"gaps='split' (--gaps split) to cut the recording there",
        file=file,
        row=first_row + 1,
    )


def build_recording(
    contents: LogContents,
    channel_map: ChannelMap,
    *,
    file: str,
    name: str,
    gaps: GapPolicy = "error",
    start: float | None = None,
    checks: bool = True,
    as_logged: bool = False,
) -> tuple[Recording, SyncReport]:
    """Synchronise the mapped signals (``contents.signals`` by map key) onto the grid; see
    the module docstring.

    ``checks=False`` skips the value and unit/sign checks (map templates run their own
    plausibility tests on the unchecked recording). ``as_logged=True`` keeps the damage a
    replay through the streaming sensor repairs and flags: NaN samples and impossible
    values stay, a signal without a current sample is NaN on those rows, and only rows
    where no signal has one are cut (gaps in time); the unit/sign physics checks run on
    the rows without damage."""
    if gaps not in ("error", "split"):
        raise DataError(f"gaps must be 'error' or 'split', got {gaps!r}")
    entries = channel_map.entries
    streams, dups = _streams(contents, entries, file, as_logged)
    ticks = _grid(streams, channel_map.rate_hz, start, file)
    synced = sync_to_reference(ticks, streams, before_first="nan")
    report = SyncReport(file, channel_map.rate_hz, float(ticks[0]), n_frames=contents.n_frames,
                        n_error_frames=contents.n_error_frames,
                        unknown_ids=dict(contents.unknown_ids))  # fmt: skip
    report.notes += _coverage_notes(streams, entries)
    dead: dict[str, np.ndarray] = {}
    for key, (t, _) in streams.items():
        sync, dead[key] = _measure(key, t, ticks, channel_map, contents.signals[key][0],
                                   dups[key])  # fmt: skip
        report.signals.append(sync)
    stale = np.logical_or.reduce(list(dead.values()))
    for a, b in _runs(stale):
        keys = [k for k, d in dead.items() if d[a:b].any()]
        report.cut.append((float(ticks[a] - ticks[0]), float(ticks[b - 1] - ticks[0]), keys))
    if as_logged:
        for key, d in dead.items():
            synced[key] = np.where(d, np.nan, synced[key])
        stale = np.logical_and.reduce(list(dead.values()))
    elif report.cut and gaps == "error":
        raise _gap_error(report, entries, int(np.flatnonzero(stale)[0]), file)
    keep = ~stale
    report.n_rows = int(keep.sum())
    if report.n_rows < 2:
        raise DataError("fewer than 2 grid rows are left between the gaps", file=file)
    inputs = np.column_stack([synced[k][keep] for k in signals.INPUT_KEYS])
    target = synced[signals.TARGET.key][keep] if signals.TARGET.key in synced else None
    if checks and as_logged:
        _check_logged_physics(inputs, channel_map, file)
    elif checks:
        _check_values(inputs, target, channel_map, file, report)
    rec = Recording(name=name, time=ticks[keep], inputs=inputs, target=target,
                    scenarios=_scenarios(name, keep), source=file)  # fmt: skip
    return rec, report


def _scenarios(name: str, keep: np.ndarray) -> tuple[Scenario, ...]:
    runs = _runs(keep)
    if len(runs) == 1:
        return ()
    out, row = [], 0
    for k, (a, b) in enumerate(runs):
        out.append(Scenario(scenario_id=f"{name}/part{k:03d}", start=row, stop=row + b - a))
        row += b - a
    return tuple(out)


def _check_logged_physics(inputs: np.ndarray, channel_map: ChannelMap, file: str) -> None:
    """The unit/sign physics on the rows without NaN or impossible values (``as_logged``)."""
    labels = {k: e.label for k, e in channel_map.entries.items()}
    clean = validate.undamaged_rows(inputs)
    validate.raise_first(check_physics(inputs[clean], names=labels), file)


def _check_values(inputs: np.ndarray, target: np.ndarray | None, channel_map: ChannelMap,
                  file: str, report: SyncReport) -> None:  # fmt: skip
    """Plausible ranges and the unit/sign physics of :mod:`uahl.data.validate`, per entry."""
    labels = {k: e.label for k, e in channel_map.entries.items()}
    for j, key in enumerate(signals.INPUT_KEYS):
        validate.raise_first(
            validate.check_values(inputs[:, j], signals.BY_KEY[key], column=labels[key]), file
        )
    if target is not None:
        checked = np.where(np.isnan(target), 0.0, target)  # dropouts stay NaN
        validate.raise_first(
            validate.check_values(checked, signals.TARGET, column=labels[signals.TARGET.key]),
            file,
        )
        if np.isnan(target).any():
            report.notes.append(f"{labels[signals.TARGET.key]}: {int(np.isnan(target).sum())} "
                                f"row(s) without a reference value (NaN in the log)")  # fmt: skip
    problems = check_physics(inputs, names=labels)
    validate.raise_first(problems, file)
    report.notes += [f"{p.column}: {p.message}" for p in problems]
