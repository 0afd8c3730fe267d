"""``uahl data inspect``: a human summary of one recording file and whether it loads.

Lenient where :func:`uahl.data.io.read_recording` is strict: it reports duration, rate,
channel ranges (file units) and every gap it can find, then gives the loader's verdict.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from uahl import signals
from uahl.data import distribution_checks, io, timebase, validate
from uahl.data.recording import same_rate
from uahl.errors import DataError


@dataclass
class ChannelSummary:
    key: str
    column: str
    unit: str
    minimum: float
    maximum: float
    mean: float
    n_bad: int
    """Cells that are missing, non-numeric, NaN or inf."""


@dataclass
class FileInspection:
    path: str
    schema: str | None = None
    n_rows: int = 0
    duration_s: float | None = None
    rate_hz: float | None = None
    channels: list[ChannelSummary] = field(default_factory=list)
    gaps: list[tuple[int, float]] = field(default_factory=list)
    """(1-based data row after the gap, gap length s)."""
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """What the loader did or noticed (time unit converted, reversing)."""
    consistency: validate.PhysicsRatios | None = None
    """The physics-check statistics (for a file that loads, or that only a unit/sign test
    refuses)."""
    error: DataError | None = None
    """Why :func:`uahl.data.io.read_recording` refuses the file as it is (None: it loads)."""

    @property
    def loads(self) -> bool:
        return self.error is None

    def to_text(self) -> str:
        lines = [f"file      {self.path}"]
        if self.schema:
            lines.append(f"schema    {self.schema}")
        lines.append(f"rows      {self.n_rows}")
        if self.duration_s is not None:
            lines.append(f"duration  {self.duration_s:.3f} s")
        if self.rate_hz is not None:
            lines.append(f"rate      {self.rate_hz:.3f} Hz (median period)")
        if self.channels:
            lines.append("channels  (file units)")
            width = max(len(c.column) for c in self.channels)
            for c in self.channels:
                bad = f"  {c.n_bad} bad cell(s)" if c.n_bad else ""
                lines.append(
                    f"  {c.column:<{width}}  {c.unit:<14} min {c.minimum:>11.4g}  "
                    f"max {c.maximum:>11.4g}  mean {c.mean:>11.4g}{bad}"
                )
        if self.gaps:
            shown = ", ".join(f"row {r} ({d:.3g} s)" for r, d in self.gaps[:10])
            more = f" and {len(self.gaps) - 10} more" if len(self.gaps) > 10 else ""
            lines.append(f"gaps      {len(self.gaps)}: {shown}{more}")
        else:
            lines.append("gaps      none")
        if self.consistency is not None:
            lines.append(f"physics   {self.consistency.to_text()}")
        for note in self.notes:
            lines.append(f"note      {note}")
        for p in self.problems:
            lines.append(f"problem   {p}")
        lines.append("verdict   loads" if self.loads else "verdict   does NOT load as it is")
        return "\n".join(lines)


def inspect_file(path: str | os.PathLike, *, normalizer=None) -> FileInspection:
    """Summarise ``path``; never raises for bad data (the verdict is in ``.error``).

    Channels that cannot be the trained signal (:func:`uahl.data.validate.check_distribution`;
    the training range from ``normalizer``, a :class:`uahl.data.windows.Normalizer`) are
    listed as problems whether the file loads or not."""
    path = Path(path)
    report = FileInspection(path=str(path))
    try:
        try:
            frame, _ = io.read_table(path)
        except DataError as exc:
            # A ragged / truncated CSV row: summarise the rows before it, keep the verdict.
            if exc.row is None or exc.row < 2 or path.suffix.lower() not in io.CSV_SUFFIXES:
                raise
            report.error = exc
            frame = pd.read_csv(path, nrows=exc.row - 1, encoding_errors="replace")
            report.problems.append(f"summary covers data rows 1-{exc.row - 1} only: {exc}")
        report.n_rows = len(frame)
        report.schema, mapping = io.resolve_columns(frame.columns, str(path))
    except DataError as exc:
        report.error = exc
        return report
    _summarise(report, frame, mapping)
    _distribution(report, path, mapping, normalizer)
    if report.error is not None:
        return report
    if mapping.get(signals.TARGET.key) is None:
        report.problems.append("no target (sideslip) column: usable for inference only")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # listed below instead
            rec = io.read_recording(path)
    except DataError as exc:
        report.error = exc
        try:  # refused by a unit/sign test: still show the ratios behind the verdict
            report.consistency = validate.physics_ratios(
                io.read_recording(path, physics_checks=False).inputs
            )
        except DataError:
            pass
        return report
    report.consistency = validate.physics_ratios(rec.inputs)
    report.notes.extend(rec.notes)
    if len(rec) > 1 and not same_rate(rec.sample_rate, signals.SAMPLE_RATE_HZ):
        report.notes.append(
            f"sampled at {rec.sample_rate:.4g} Hz, the models assume "
            f"{signals.SAMPLE_RATE_HZ:g} Hz: resample with "
            f"`uahl data convert --resample {signals.SAMPLE_RATE_HZ:g}`"
        )
    names = {k: v for k, v in mapping.items() if v is not None}
    for p in validate.check_physics(rec.inputs, names=names):
        report.problems.append(f"warning, {p.column}: {p.message}")
    return report


def _distribution(report: FileInspection, path: Path, mapping: dict, normalizer) -> None:
    """Channels whose values cannot come from the distribution the sensor was trained on."""
    try:
        rec = io.read_as_logged(path, physics_checks=False)
    except DataError:
        return  # the loader's verdict says why
    names = {k: v for k, v in mapping.items() if v is not None}
    for finding in distribution_checks.check_distribution(rec.inputs, normalizer, names=names):
        report.problems.append(finding.message)


def _summarise(report: FileInspection, frame: pd.DataFrame, mapping: dict) -> None:
    """Duration, rate, gaps and channel ranges (file units) of a raw table."""
    for key, column in mapping.items():
        if column is None:
            continue
        ch = signals.BY_KEY[key]
        if key == signals.TIME.key:
            _summarise_time(report, frame[column], column)
            continue
        values = pd.to_numeric(frame[column], errors="coerce").to_numpy(np.float64)
        finite = np.isfinite(values)
        unit = ch.file_unit if report.schema == "revsted" else ch.si_unit
        unit = unit.split(" (")[0]
        report.channels.append(
            ChannelSummary(
                key=key,
                column=column,
                unit=unit,
                minimum=float(values[finite].min()) if finite.any() else float("nan"),
                maximum=float(values[finite].max()) if finite.any() else float("nan"),
                mean=float(values[finite].mean()) if finite.any() else float("nan"),
                n_bad=int((~finite).sum()),
            )
        )


def _summarise_time(report: FileInspection, series: pd.Series, column: str) -> None:
    """Duration, rate and gaps from the time column in seconds (any accepted time base)."""
    try:
        seconds, _ = timebase.time_to_seconds(series, column=column, file=report.path)
    except DataError:
        return  # the loader's verdict says why
    if seconds is None:
        seconds = pd.to_numeric(series, errors="coerce").to_numpy(np.float64)
    finite = np.isfinite(seconds)
    if finite.sum() < 2:
        return
    t = seconds[finite]
    report.duration_s = float(t[-1] - t[0])
    period = validate.median_period(t)
    report.rate_hz = 1.0 / period if period > 0 else None
    if not finite.all():
        return
    for p in validate.check_time(seconds, column=column, allow_gaps=True):
        if p.kind == "gap":
            report.gaps.append((int(p.row), float(seconds[p.row - 1] - seconds[p.row - 2])))
        else:
            report.problems.append(f"{column}, row {p.row}: {p.message}")



#: ReV-StED over all nine split pieces of its seven recordings (938 324 samples), from the
#: open benchmark's per-piece statistics (../shared/docs/revsted-facts.md; docs/simulate.md,
#: "The real car's envelope"): (min, max) in degrees, m/s² (ISO sign), km/h.
REVSTED_ENVELOPE: dict[str, tuple[float, float]] = {
    "steering_wheel_angle": (-621.0, 623.0), "beta": (-14.8, 15.1),
    "lateral_acceleration": (-7.4, 8.1), "yaw_rate": (-66.6, 64.0),
    "mean_speed": (19.6, 19.6), "max_speed": (91.1, 91.1),
}
_ENVELOPE_ROWS = {  # label, unit, input column (None: the target β), factor from SI
    "steering_wheel_angle": ("steering-wheel angle", "°", signals.I_STEERING, 1 / signals.DEG),
    "beta": ("β (reference)", "°", None, 1 / signals.DEG),
    "lateral_acceleration": ("lateral acceleration", "m/s²", signals.I_LAT_ACC, 1.0),
    "yaw_rate": ("yaw rate", "°/s", signals.I_YAW_RATE, 1 / signals.DEG),
    "mean_speed": ("speedometer, mean", "km/h", signals.I_SPEEDOMETER, 1 / signals.KMH),
    "max_speed": ("speedometer, max", "km/h", signals.I_SPEEDOMETER, 1 / signals.KMH),
}


def envelope(recordings) -> dict[str, tuple[float, float]]:
    """(min, max) of each :data:`REVSTED_ENVELOPE` row over ``recordings`` (SI
    :class:`~uahl.data.Recording`) in its units; β only when every recording has it."""
    recs = list(recordings)
    x = np.concatenate([r.inputs for r in recs])
    out = {}
    for key, (_, _, col, factor) in _ENVELOPE_ROWS.items():
        if col is None and not all(r.has_target for r in recs):
            continue
        v = factor * (np.concatenate([r.target for r in recs]) if col is None else x[:, col])
        pair = {"mean_speed": (v.mean(),) * 2, "max_speed": (v.max(),) * 2}.get(
            key, (v.min(), v.max()))
        out[key] = (float(pair[0]), float(pair[1]))
    return out


def envelope_table(env: dict[str, tuple[float, float]], title: str = "these recordings") -> str:
    """The envelope next to ReV-StED's (all pieces), one row per signal."""
    def show(pair, unit):
        return f"{pair[1]:.1f} {unit}" if pair[0] == pair[1] else \
            f"{pair[0]:+.1f} … {pair[1]:+.1f} {unit}"

    head = f"{'envelope':<22} {title:>22} {'ReV-StED':>20}"
    lines = [head, "-" * len(head)]
    for key, (label, unit, _, _) in _ENVELOPE_ROWS.items():
        ours = show(env[key], unit) if key in env else "n/a (no β)"
        lines.append(f"{label:<22} {ours:>22} {show(REVSTED_ENVELOPE[key], unit):>20}")
    return "\n".join(lines)
