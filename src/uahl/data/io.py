"""Reading and writing recordings: ReV-StED files and the canonical SI form.

Two on-disk schemas, both CSV or Parquet (chosen by the suffix ``.csv`` / ``.parquet``):

* **ReV-StED** (the dataset's): ``INS_time_sec`` plus the channels under their ReV-StED
  names in file units (km/h, deg, deg/s, m/s², ``LatAcc_obd`` negative in a left turn).
  Both namings are read: the full dataset's (``Yawrate_obd``,
  ``Correvit_vehiclesideslip_angle_COG``) and the published sample's (``yaw_rate``,
  ``Correvit_slip_angle_COG_corrvittiltcorrected``). Extra columns are ignored, column
  order is free. The writer uses the full dataset's names.
* **canonical**: columns named by the :mod:`uahl.signals` keys, SI, ISO 8855 signs. Extra
  numeric columns (e.g. simulator truth) are kept in :attr:`Recording.extra`.

The schema is detected from the header. The target (β) is optional in both. Every value
goes through :mod:`uahl.data.validate`; bad input raises :class:`uahl.errors.DataError`
with file, column and 1-based data row (CSV messages add the file line).

Precision: canonical CSV is written with the shortest round-trip representation (exact
float64 round trip); ReV-StED CSV writes time that way and the channels in file units with
12 significant digits, so that a file with up to 12 significant digits (the dataset has
3 decimals) is reproduced exactly after read -> write. Parquet stores float64 (exact).

This module holds the readers (:func:`read_recording`, :func:`read_as_logged`,
:func:`load_dataset`); the writers are :mod:`uahl.data.io_write`, re-exported here.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from uahl import signals
from uahl.data import consistency, timebase, timing_checks, validate
from uahl.data.io_write import (  # re-exported, where their callers import them
    revsted_frame as revsted_frame,
)
from uahl.data.io_write import write_canonical as write_canonical
from uahl.data.io_write import write_revsted as write_revsted
from uahl.data.recording import EXACT_BETA, Recording, Scenario
from uahl.data.tables import CSV_SUFFIXES, PARQUET_SUFFIXES, file_kind, read_table
from uahl.errors import DataError, DataWarning


def _pick(columns: Sequence[str], names: Sequence[str], file: str) -> str | None:
    present = [n for n in names if n in columns]
    if len(present) > 1:
        raise DataError(
            f"ambiguous: both {present[0]!r} and {present[1]!r} are present for the same channel",
            file=file,
            column=present[1],
        )
    return present[0] if present else None


def resolve_columns(columns: Sequence[str], file: str) -> tuple[str, dict[str, str | None]]:
    """Detect the schema and map every canonical key to the file's column name.

    Returns ``("revsted" | "canonical", {key: column})``; the target maps to None when
    absent. A missing input column is a DataError naming it.
    """
    columns = list(columns)
    keys = (signals.TIME.key, *signals.INPUT_KEYS)
    n_canonical = sum(k in columns for k in keys)
    n_revsted = sum(any(n in columns for n in signals.BY_KEY[k].revsted_names) for k in keys)
    if n_canonical == 0 and n_revsted == 0:
        raise DataError(
            f"neither a ReV-StED file ({signals.TIME.file_name!r} ...) nor a canonical one "
            f"({signals.TIME.key!r} ...): columns are {columns[:12]}",
            file=file,
        )
    schema = "canonical" if n_canonical > n_revsted else "revsted"
    mapping: dict[str, str | None] = {}
    for key in (*keys, signals.TARGET.key):
        ch = signals.BY_KEY[key]
        names = (key,) if schema == "canonical" else ch.revsted_names
        mapping[key] = _pick(columns, names, file)
        if mapping[key] is None and key != signals.TARGET.key:
            raise DataError(
                f"missing column for {ch.description} ({ch.key}); expected "
                + " or ".join(repr(n) for n in names),
                file=file,
                column=names[0],
            )
    return schema, mapping


def _numeric(series: pd.Series, column: str, file: str, line_offset: int | None) -> np.ndarray:
    if pd.api.types.is_numeric_dtype(series) and not pd.api.types.is_bool_dtype(series):
        return series.to_numpy(np.float64)
    if pd.api.types.is_bool_dtype(series):
        # True/False is a switch; read as 1/0 it would pass for a measured value
        raise validate.Problem(
            "boolean",
            "the column holds True/False (a switch, e.g. a brake switch), not the measured "
            "values this channel needs; `uahl run` replays such a file with the channel "
            "flagged",
            column,
            1,
        ).to_error(file, line_offset=line_offset)
    values = pd.to_numeric(series, errors="coerce")
    bad = np.flatnonzero(values.isna().to_numpy() & series.notna().to_numpy())
    if bad.size:
        r = int(bad[0]) + 1
        raise validate.Problem(
            "non_numeric",
            f"non-numeric value {series.iloc[r - 1]!r} ({bad.size} such cell(s))",
            column,
            r,
        ).to_error(file, line_offset=line_offset)
    return values.to_numpy(np.float64)


def _read_time(
    series: pd.Series, file: str, line_offset: int | None, notes: list[str]
) -> np.ndarray:
    """The time column in float64 seconds (see :mod:`uahl.data.timebase`)."""
    column = str(series.name)
    seconds, note = timebase.time_to_seconds(series, column=column, file=file)
    if seconds is None:  # text that is not a date-time: the non-numeric error
        return _numeric(series, column, file, line_offset)
    if note:
        notes.append(note)
    return seconds


@dataclass(frozen=True)
class _Table:
    """A file's table, its schema and which column holds each canonical key."""

    frame: pd.DataFrame
    schema: str
    mapping: dict[str, str | None]
    file: str
    line_offset: int | None

    def si(self, key: str) -> np.ndarray:
        """Channel ``key`` in SI (a ReV-StED column is in file units)."""
        column = self.mapping[key]
        raw = _numeric(self.frame[column], column, self.file, self.line_offset)
        return raw if self.schema == "canonical" else signals.BY_KEY[key].file_to_si(raw)

    def raise_first(self, problems: Sequence[validate.Problem]) -> None:
        validate.raise_first(problems, self.file, line_offset=self.line_offset)


@dataclass
class _Values:
    """A file's checked SI values on their way to a :class:`Recording`."""

    time: np.ndarray
    columns: list[np.ndarray]
    """The inputs, in :data:`uahl.signals.INPUT_KEYS` order."""
    target: np.ndarray | None
    extra: dict[str, np.ndarray]
    scenarios: tuple[Scenario, ...]
    notes: list[str]


def _open_table(path: Path, *, require_target: bool, dropped: list[int] | None = None) -> _Table:
    """The file's table and column map (a missing required target is an error); ragged
    rows are left out into ``dropped`` when it is given (:func:`read_table`)."""
    file = str(path)
    frame, line_offset = read_table(path, dropped=dropped)
    schema, mapping = resolve_columns(frame.columns, file)
    if require_target and mapping[signals.TARGET.key] is None:
        names = signals.TARGET.revsted_names if schema == "revsted" else (signals.TARGET.key,)
        raise DataError("the target column is required but missing", file=file, column=names[0])
    return _Table(frame, schema, mapping, file, line_offset)


def _checked_time(table: _Table, *, allow_gaps: bool, notes: list[str]) -> np.ndarray:
    """Time in s, finite, increasing and (unless ``allow_gaps``) without missing frames."""
    column = table.mapping[signals.TIME.key]
    time = _read_time(table.frame[column], table.file, table.line_offset, notes)
    table.raise_first(validate.check_time(time, column=column, allow_gaps=allow_gaps))
    return time


def _checked_channels(
    table: _Table, *, allow_target_nan: bool
) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The inputs and the target (if any) in SI, each within its plausible range; NaN β
    passes with ``allow_target_nan``."""
    columns = [table.si(k) for k in signals.INPUT_KEYS]
    target_col = table.mapping[signals.TARGET.key]
    target = table.si(signals.TARGET.key) if target_col is not None else None
    for key, values in zip(signals.INPUT_KEYS, columns, strict=True):
        table.raise_first(
            validate.check_values(values, signals.BY_KEY[key], column=table.mapping[key])
        )
    if target is not None:
        checked = np.where(np.isnan(target), 0.0, target) if allow_target_nan else target
        table.raise_first(validate.check_values(checked, signals.TARGET, column=target_col))
    return columns, target


def _extra_columns(table: _Table) -> dict[str, np.ndarray]:
    """A canonical file's further numeric or boolean columns (e.g. simulator truth); of a
    ReV-StED file's, only the simulator's exact β (:data:`EXACT_BETA`): the full dataset's
    files carry 78 columns, most of which the package does not read."""
    used = {c for c in table.mapping.values() if c is not None}
    frame = table.frame
    names = frame.columns if table.schema == "canonical" else [
        c for c in frame.columns if c == EXACT_BETA]  # fmt: skip
    return {
        str(c): frame[c].to_numpy()
        for c in names
        if c not in used
        and (pd.api.types.is_numeric_dtype(frame[c]) or pd.api.types.is_bool_dtype(frame[c]))
    }


def _fill_gaps(values: _Values, table: _Table, max_gap_s: float) -> None:
    """Interpolate the gaps of every channel (:func:`uahl.data.validate.fill_gaps`); mark
    the new rows in ``extra["gap_filled"]`` and move the scenarios to the new row indices."""
    series = values.columns + ([values.target] if values.target is not None else [])
    series += [np.asarray(v, dtype=np.float64) for v in values.extra.values()]
    time, filled_series, filled, new_index = validate.fill_gaps(
        values.time, series, max_gap_s=max_gap_s, file=table.file,
        time_column=table.mapping["time"],
    )  # fmt: skip
    values.time = time
    if not filled.any():
        return
    n_inputs = len(values.columns)
    values.columns, rest = filled_series[:n_inputs], filled_series[n_inputs:]
    if values.target is not None:
        values.target, rest = rest[0], rest[1:]
    values.extra = {**dict(zip(values.extra, rest, strict=True)), "gap_filled": filled}
    values.scenarios = _move_scenarios(values.scenarios, new_index, table.file)


def _names(table: _Table) -> dict[str, str]:
    return {k: v for k, v in table.mapping.items() if v is not None}


def _check_physics(inputs: np.ndarray, table: _Table) -> None:
    """Refuse a unit, sign or scale that contradicts the other channels; warn about the rest."""
    problems = consistency.check_physics(inputs, names=_names(table))
    validate.raise_first(problems, table.file)
    _warn(problems, table)  # only non-fatal ones are left


def _warn(problems: Sequence[validate.Problem], table: _Table) -> None:
    for p in problems:
        # stacklevel 4: the warning names the caller of read_recording.
        warnings.warn(f"{table.file}: column {p.column!r}: {p.message}", DataWarning, stacklevel=4)


def read_recording(
    path: str | os.PathLike,
    *,
    fill_gaps: bool = False,
    name: str | None = None,
    scenarios: Sequence[Scenario] = (),
    max_gap_s: float = validate.MAX_FILL_GAP_S,
    physics_checks: bool = True,
    require_target: bool = False,
    allow_target_nan: bool = False,
    allow_gaps: bool = False,
) -> Recording:
    """Read a ReV-StED or canonical CSV/Parquet file into a validated SI :class:`Recording`.

    ``fill_gaps`` opts in to :func:`uahl.data.validate.fill_gaps` (linear interpolation of
    gaps up to ``max_gap_s``; the inserted rows are marked in ``extra["gap_filled"]`` and
    ``scenarios`` — row indices of the file — are moved to the new rows).
    ``physics_checks=False`` disables the unit/sign plausibility tests of
    :func:`uahl.data.validate.check_physics` (e.g. for a recording of a standing vehicle
    whose channels are known to be right); everything else is always checked.
    ``allow_target_nan=True`` keeps missing/NaN β cells (reference-sensor dropouts) as NaN
    instead of refusing the file; inf and implausible β stay errors, and
    :class:`uahl.data.windows.WindowDataset` skips windows whose targets contain NaN.
    ``allow_gaps=True`` keeps time gaps as stored (no rows inserted), for row-counting
    protocols such as the time-continuous split (:mod:`uahl.data.continuous`).
    """
    path = Path(path)
    table = _open_table(path, require_target=require_target)
    notes: list[str] = []
    time = _checked_time(table, allow_gaps=fill_gaps or allow_gaps, notes=notes)
    columns, target = _checked_channels(table, allow_target_nan=allow_target_nan)
    values = _Values(time, columns, target, _extra_columns(table), tuple(scenarios), notes)
    if fill_gaps:
        _fill_gaps(values, table, max_gap_s)
    inputs = np.column_stack(values.columns)
    reversing = validate.reversing_note(inputs, values.time)
    if reversing:
        values.notes.append(reversing)
    if physics_checks:
        _check_physics(inputs, table)
        _warn(timing_checks.lag_problems(values.time, inputs, _names(table)), table)
    try:
        return Recording(
            name=name or path.stem,
            time=values.time,
            inputs=inputs,
            target=values.target,
            scenarios=values.scenarios,
            source=table.file,
            extra=values.extra,
            notes=tuple(values.notes),
        )
    except DataError as exc:  # scenario boundaries outside the file
        raise DataError(str(exc), file=table.file) from exc


def _logged_numbers(series: pd.Series) -> tuple[np.ndarray, int]:
    """A column as float64 with damaged cells (non-numeric text) as NaN, and their count;
    ``True``/``False`` cells as 1/0 (:func:`uahl.data.validate.check_distribution` then
    names the channel two-valued)."""
    if pd.api.types.is_bool_dtype(series):
        return series.to_numpy(np.float64), 0
    if pd.api.types.is_numeric_dtype(series):
        return series.to_numpy(np.float64), 0
    text = series.astype(str).str.strip()
    lowered = text.str.lower()
    values = pd.to_numeric(series, errors="coerce")
    switch = lowered.isin(("true", "false"))
    values = values.where(~switch, (lowered == "true").astype(np.float64))
    damaged = int((values.isna() & series.notna()).sum())
    return values.to_numpy(np.float64), damaged


def _logged_time(table: _Table, notes: list[str]) -> np.ndarray:
    """The time column in s as logged: damaged cells NaN; unit and resolution as checked by
    :mod:`uahl.data.timebase` (those stay errors: no time base, no replay)."""
    column = table.mapping[signals.TIME.key]
    series = table.frame[column]
    seconds, note = timebase.time_to_seconds(series, column=column, file=table.file)
    if seconds is None:  # text: damaged cells among numbers
        numbers, damaged = _logged_numbers(series)
        if damaged:
            notes.append(f"{column}: {damaged} damaged cell(s) read as no time")
        seconds, note = timebase.time_to_seconds(
            pd.Series(numbers, name=column), column=column, file=table.file
        )
    if note:
        notes.append(note)
    return seconds


def read_as_logged(
    path: str | os.PathLike, *, name: str | None = None, physics_checks: bool = True
) -> Recording:
    """A ReV-StED or canonical CSV/Parquet file as its logger wrote it, for a replay
    through the streaming sensor (``uahl run``), which detects and flags the damage.

    Kept as they are (and counted in ``Recording.notes``): gaps, duplicate and backward
    timestamps, non-finite times, NaN, empty or non-numeric cells (NaN) and physically
    impossible values. Still refused, because the sensor cannot repair them: a missing
    column, a time column whose unit or resolution cannot be told
    (:mod:`uahl.data.timebase`), and a unit or sign that the physics checks contradict
    (:func:`uahl.data.validate.check_physics`, on the rows without damage).
    """
    path = Path(path)
    ragged: list[int] = []
    table = _open_table(path, require_target=False, dropped=ragged)
    notes: list[str] = [ragged_note(ragged)] if ragged else []
    time = _logged_time(table, notes)
    column = table.mapping[signals.TIME.key]
    for p in validate.check_time(time, column=column, allow_gaps=True):
        if p.kind == "placeholder_time":  # not a time: the replay skips the row
            time = time.copy()
            time[0] = np.nan
            notes.append(f"{column}: {p.message.split('; drop')[0]}; row 1 is not replayed")
            continue
        notes.append(f"{column}: {p.message.split('; repair with')[0]} (row {p.row}; kept)")
    columns = []
    for key in (*signals.INPUT_KEYS, signals.TARGET.key):
        col = table.mapping[key]
        if col is None:
            continue
        raw, damaged = _logged_numbers(table.frame[col])
        values = raw if table.schema == "canonical" else signals.BY_KEY[key].file_to_si(raw)
        columns.append(values)
        lo, hi = signals.BY_KEY[key].plausible_si
        n_bad = int(np.count_nonzero(~((values >= lo) & (values <= hi))))
        if n_bad and key != signals.TARGET.key:
            notes.append(f"{col}: {n_bad} missing, damaged or impossible value(s) kept "
                         f"({damaged} non-numeric)")  # fmt: skip
    inputs = np.column_stack(columns[: signals.N_INPUTS])
    target = columns[signals.N_INPUTS] if len(columns) > signals.N_INPUTS else None
    if physics_checks:
        _check_physics(inputs[validate.undamaged_rows(inputs) & np.isfinite(time)], table)
    return Recording(name=name or path.stem, time=time, inputs=inputs, target=target,
                     source=table.file, notes=tuple(notes))  # fmt: skip


def ragged_note(lines: Sequence[int]) -> str:
    """The note on CSV rows left out for their field count (never shifted into columns)."""
    shown = ", ".join(map(str, lines[:5])) + (" ..." if len(lines) > 5 else "")
    return (f"{len(lines)} ragged row(s) (a field missing or extra: file line(s) {shown}) "
            f"left out and replayed as missing samples (flag gap), never shifted into other "
            f"columns")


def _move_scenarios(
    scenarios: tuple[Scenario, ...], new_index: np.ndarray, file: str
) -> tuple[Scenario, ...]:
    n = new_index.size
    moved = []
    for sc in scenarios:
        if sc.stop > n:
            raise DataError(
                f"scenario {sc.scenario_id!r} [{sc.start}, {sc.stop}) leaves the file ({n} rows)",
                file=file,
            )
        moved.append(
            replace(sc, start=int(new_index[sc.start]), stop=int(new_index[sc.stop - 1]) + 1)
        )
    return tuple(moved)


def detect_schema(path: str | os.PathLike) -> str:
    """``"revsted"`` or ``"canonical"`` from a file's header (reads the header only)."""
    path = Path(path)
    kind = file_kind(path)
    if kind == "parquet":
        import pyarrow.parquet as pq

        columns = pq.read_schema(path).names
    else:
        columns = list(pd.read_csv(path, nrows=0).columns)
    return resolve_columns(columns, str(path))[0]


def onboard_files(folder: Path) -> list[Path]:
    """The CSV and Parquet files of ``folder`` that hold onboard recordings (by their
    header, :func:`detect_schema`), sorted by name; others (e.g. a raw ADMA log) are left out."""
    files = []
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in CSV_SUFFIXES + PARQUET_SUFFIXES:
            try:
                detect_schema(p)
            except DataError:
                continue
            files.append(p)
    return files


# --------------------------------------------------------------------------- datasets


def load_dataset(
    directory: str | os.PathLike, *, fill_gaps: bool = False, cut: bool = True
) -> list[Recording]:
    """All recordings of a dataset folder.

    With ``manifest.json`` (:mod:`uahl.data.manifest`), the listed files in order with their
    scenarios; without, every ``*.csv`` / ``*.parquet`` file (sorted by name), cut into
    labelled scenarios from its signals (:func:`uahl.data.segment.cut_scenarios`, ids
    ``name/a000`` ...), or with ``cut=False`` as one scenario named after the file.
    """
    from uahl.data.manifest import MANIFEST_NAME, read_manifest

    directory = Path(directory)
    if not directory.is_dir():
        raise DataError("dataset folder does not exist", file=str(directory))
    if (directory / MANIFEST_NAME).is_file():
        manifest = read_manifest(directory)
        return [
            read_recording(
                directory / entry.file,
                fill_gaps=fill_gaps,
                name=Path(entry.file).stem,
                scenarios=entry.scenarios,
            )
            for entry in manifest.recordings
        ]
    files = sorted(
        p
        for p in directory.iterdir()
        if p.is_file() and p.suffix.lower() in CSV_SUFFIXES + PARQUET_SUFFIXES
    )
    if not files:
        raise DataError("no manifest.json and no CSV/Parquet files", file=str(directory))
    recordings = [read_recording(p, fill_gaps=fill_gaps) for p in files]
    if not cut:
        return recordings
    from uahl.data.segment import with_cut_scenarios

    return [with_cut_scenarios(r) for r in recordings]
