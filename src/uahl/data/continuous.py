"""The time-continuous split of ordered recordings (docs/conventions.md, "Splits").

On the real ReV-StED the paper's authors confirmed this cut, and the public benchmark's
protocol ``revsted-ssa-1`` uses it: the recordings are concatenated in index order
(``ReVSTED_recording_1`` … ``_7``, ordered by the number, not lexically), the first
``n_train = int(0.7 n)`` rows are train, the next ``n_valid = int(0.1 n)`` validation and
the rest test, and each recording's overlap with a part is a **piece** of its own, so no
window spans the join of two recordings. On the real lengths this gives train =
recordings 1-4 and the first 138 429 rows of 5, validation = the last 46 438 rows of 5
and the first 47 394 of 6, test = the last 146 405 rows of 6 and all of 7.

Rows are counted as stored: the recordings are read with their time gaps kept (no row
inserted; :func:`load_in_index_order`), because the protocol's piece boundaries and the
prediction files count stored rows.

The fusion needs two parts that the ML model never trained on (fusion-fit, fusion-check;
docs/conventions.md, "Splits"). Here **each validation piece is halved in time**: its
first ``rows // 2`` rows are fusion-fit, the rest fusion-check, so that both halves hold
some of every validation recording (on the real data, fast recording 5 and slow
recording 6) and fusion-check lies after fusion-fit in time. A validation piece of one
row is fusion-fit whole.

The pieces become the recordings' scenarios (ids ``RECORDING/train``,
``RECORDING/validation/fit``, ``RECORDING/validation/check``, ``RECORDING/test``) and the
split a :class:`uahl.data.splits.SplitManifest` with ``method = "time-continuous"`` and
the pieces listed, so that every later step (training, D_f, evaluation) runs unchanged on
scenario ids and :func:`apply_pieces` restores the same cut from ``split.json``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from uahl.data.recording import Recording, Scenario
from uahl.data.splits import SplitManifest, read_split
from uahl.errors import DataError
from uahl.signals import SAMPLE_RATE_HZ

TIME_CONTINUOUS = "time-continuous"
SCENARIO = "scenario"
SPLIT_METHODS = (TIME_CONTINUOUS, SCENARIO)
TRAIN_FRACTION = 0.7
VALID_FRACTION = 0.1
PARTS = ("train", "validation", "test")

#: The full ReV-StED's recordings and their rows (Zenodo record 15270060, 50 Hz).
REVSTED_LENGTHS: dict[str, int] = {
    f"ReVSTED_recording_{i}": n
    for i, n in enumerate((48_381, 87_475, 112_164, 270_377, 184_867, 193_799, 41_261), 1)
}
REVSTED_NAME = re.compile(r"ReVSTED_recording_(\d+)")


@dataclass(frozen=True)
class Piece:
    """Rows ``[start, start + rows)`` of one recording that belong to one part."""

    recording: str
    start: int
    rows: int
    part: str

    @property
    def stop(self) -> int:
        return self.start + self.rows

    @property
    def piece_id(self) -> str:
        return f"{self.recording}/{self.part}"

    def to_dict(self) -> dict:
        return {"recording": self.recording, "start": self.start, "rows": self.rows,
                "part": self.part}  # fmt: skip

    @classmethod
    def from_dict(cls, data: dict) -> Piece:
        try:
            piece = cls(str(data["recording"]), int(data["start"]), int(data["rows"]),
                        str(data["part"]))  # fmt: skip
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"malformed piece in a split manifest: {data!r}") from exc
        if piece.part not in PARTS or piece.start < 0 or piece.rows < 1:
            raise DataError(f"malformed piece in a split manifest: {data!r}")
        return piece


# ------------------------------------------------------------------ the cut on lengths


def index_key(name: str) -> tuple:
    """Sort key of index order: the digit runs of a name compared as numbers, so that
    ``ReVSTED_recording_10`` follows ``_9`` (lexical order would put it after ``_1``)."""
    parts = re.split(r"(\d+)", name)
    return tuple((0, int(p)) if p.isdigit() else (1, p) for p in parts)


def index_order(names: Sequence[str]) -> list[str]:
    return sorted(names, key=index_key)


def cut_pieces(
    lengths: Sequence[tuple[str, int]],
    *,
    train_fraction: float = TRAIN_FRACTION,
    valid_fraction: float = VALID_FRACTION,
) -> list[Piece]:
    """The pieces of ``(recording, rows)`` concatenated in the order given.

    ``n_train = int(train_fraction * n)`` and ``n_valid = int(valid_fraction * n)``, the
    float expression the protocol states (so that the cut equals the benchmark's); the
    test part is the rest.
    """
    n = sum(int(rows) for _, rows in lengths)
    if n == 0:
        raise DataError("no rows to split")
    n_train = int(train_fraction * n)
    n_valid = int(valid_fraction * n)
    bounds = ((0, n_train, "train"), (n_train, n_train + n_valid, "validation"),
              (n_train + n_valid, n, "test"))  # fmt: skip
    pieces, offset = [], 0
    for name, rows in lengths:
        for lo, hi, part in bounds:
            a, b = max(lo, offset), min(hi, offset + int(rows))
            if b > a:
                pieces.append(Piece(name, a - offset, b - a, part))
        offset += int(rows)
    return pieces


def fusion_halves(piece: Piece) -> list[tuple[str, int, int, str]]:
    """``(scenario id, start, stop, fusion part)`` of a validation piece halved in time."""
    half = piece.rows // 2
    if half == 0:
        return [(f"{piece.piece_id}/fit", piece.start, piece.stop, "fusion_fit")]
    return [
        (f"{piece.piece_id}/fit", piece.start, piece.start + half, "fusion_fit"),
        (f"{piece.piece_id}/check", piece.start + half, piece.stop, "fusion_check"),
    ]


def piece_scenarios(piece: Piece) -> list[tuple[str, int, int, str]]:
    """``(scenario id, start, stop, part)`` of the scenarios a piece becomes."""
    if piece.part == "validation":
        return fusion_halves(piece)
    return [(piece.piece_id, piece.start, piece.stop, piece.part)]


def split_from_pieces(
    pieces: Sequence[Piece], sample_rate_hz: float = SAMPLE_RATE_HZ
) -> SplitManifest:
    """The :class:`SplitManifest` of the pieces (validation halved for the fusion)."""
    parts: dict[str, list[str]] = {k: [] for k in ("train", "test", "fusion_fit",
                                                     "fusion_check")}  # fmt: skip
    durations = {}
    for piece in pieces:
        for sid, start, stop, part in piece_scenarios(piece):
            parts[part].append(sid)
            durations[sid] = (stop - start) / sample_rate_hz
    return SplitManifest(
        train=parts["train"],
        validation=parts["fusion_fit"] + parts["fusion_check"],
        test=parts["test"],
        fusion_fit=parts["fusion_fit"],
        fusion_check=parts["fusion_check"],
        fractions=(TRAIN_FRACTION, VALID_FRACTION, round(1 - TRAIN_FRACTION - VALID_FRACTION, 12)),
        durations=durations,
        maneuvers={sid: "unknown" for sid in durations},
        method=TIME_CONTINUOUS,
        pieces=[p.to_dict() for p in pieces],
    )


def pieces_of(split: SplitManifest) -> list[Piece]:
    if split.method != TIME_CONTINUOUS:
        raise DataError(f"a {split.method!r} split has no time-continuous pieces")
    return [Piece.from_dict(p) for p in split.pieces]


# ------------------------------------------------------------------ recordings


def split_time_continuous(recordings: Sequence[Recording]) -> SplitManifest:
    """The time-continuous split of ``recordings`` in index order (module docstring)."""
    ordered = sorted(recordings, key=lambda r: index_key(r.name))
    names = [r.name for r in ordered]
    if len(set(names)) != len(names):
        raise DataError(f"two recordings share a name: {sorted(names)}")
    rates = [r.sample_rate for r in ordered if len(r) > 1]
    rate = float(np.median(rates)) if rates else SAMPLE_RATE_HZ
    return split_from_pieces(cut_pieces([(r.name, len(r)) for r in ordered]), rate)


def recording_rows(split: SplitManifest) -> dict[str, int]:
    """Rows of every recording the time-continuous split was cut on."""
    rows: dict[str, int] = {}
    for piece in pieces_of(split):
        rows[piece.recording] = max(rows.get(piece.recording, 0), piece.stop)
    return rows


def pieces_match(recordings: Sequence[Recording], split: SplitManifest) -> bool:
    """True when the recordings are the ones the split was cut on (names and rows)."""
    have = {r.name: len(r) for r in recordings}
    return all(have.get(name) == n for name, n in recording_rows(split).items())


def apply_pieces(recordings: Sequence[Recording], split: SplitManifest) -> list[Recording]:
    """The split's recordings in index order, their scenarios replaced by the pieces.

    A recording the split names must be present with the very rows it was cut on (a
    DataError names the file otherwise); recordings the split does not name are left out.
    """
    by_name = {r.name: r for r in recordings}
    wanted = recording_rows(split)
    out = []
    for name in index_order(list(wanted)):
        rec = by_name.get(name)
        if rec is None:
            raise DataError(f"the time-continuous split names recording {name!r}, which is "
                            f"not in the data (have {sorted(by_name)})")  # fmt: skip
        if len(rec) != wanted[name]:
            raise DataError(
                f"has {len(rec)} rows, but the time-continuous split was cut on "
                f"{wanted[name]} (another version of the data, or gaps filled?)",
                file=rec.source or rec.name,
            )
        scenarios = [Scenario(sid, start, stop)
                     for piece in pieces_of(split) if piece.recording == name
                     for sid, start, stop, _ in piece_scenarios(piece)]  # fmt: skip
        out.append(replace(rec, scenarios=tuple(scenarios)))
    return out


def load_in_index_order(path: str | os.PathLike) -> list[Recording]:
    """The onboard recordings of a file or folder, in index order, rows as stored.

    Time gaps are kept (not filled: the protocol counts stored rows) and noted; a
    missing β cell stays NaN. In a folder, files that are not onboard recordings (by
    their header) are left out; ``manifest.json`` is not needed.
    """
    from uahl.data import validate
    from uahl.data.io import onboard_files, read_recording

    path = Path(path)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = onboard_files(path)
    else:
        raise DataError("no such file or folder", file=str(path))
    if not files:
        raise DataError("no onboard recording (ReV-StED or canonical file) found", file=str(path))
    out = []
    for p in sorted(files, key=lambda f: index_key(f.stem)):
        rec = read_recording(p, allow_gaps=True, allow_target_nan=True)
        gaps, period = validate.find_gaps(rec.time) if len(rec) > 1 else (np.empty(0), 0.0)
        if gaps.size:
            lost = sum(round((rec.time[g + 1] - rec.time[g]) / period) - 1 for g in gaps)
            note = f"{len(gaps)} time gap(s), {lost} frame(s) missing: kept as stored"
            rec = replace(rec, notes=(*rec.notes, note))
        out.append(rec)
    return out


# ------------------------------------------------------------------ choosing the split


def is_revsted_layout(names: Sequence[str]) -> bool:
    """True for exactly the seven recordings of the full ReV-StED (by name)."""
    return set(names) == set(REVSTED_LENGTHS)


def data_names(path: str | os.PathLike) -> list[str]:
    """Recording names of a data path by its file names alone (nothing is read)."""
    from uahl.data.io import CSV_SUFFIXES, PARQUET_SUFFIXES

    path = Path(path)
    if path.is_file():
        return [path.stem]
    if not path.is_dir():
        return []
    return [p.stem for p in path.iterdir()
            if p.is_file() and p.suffix.lower() in CSV_SUFFIXES + PARQUET_SUFFIXES]  # fmt: skip


def default_method(path: str | os.PathLike) -> str:
    """``time-continuous`` for the seven ``ReVSTED_recording_N`` files, else ``scenario``."""
    return TIME_CONTINUOUS if is_revsted_layout(data_names(path)) else SCENARIO


@dataclass
class SplitChoice:
    """Which split a command uses: a method, whether it was the default, a file."""

    method: str
    default: bool
    file: Path | None = None

    def describe(self) -> str:
        if self.file is not None:
            return f"split: {self.method} (from {self.file})"
        if self.default and self.method == TIME_CONTINUOUS:
            why = "the default for the seven ReVSTED_recording_N files"
        elif self.default:
            why = "the default; --split time-continuous for the ReV-StED protocol's cut"
        else:
            why = "as asked"
        return f"split: {self.method} ({why})"


def choose(path: str | os.PathLike, option: str | os.PathLike | None) -> SplitChoice:
    """``--split``'s value (None, a method name or a split.json) for the data ``path``."""
    if option is None:
        return SplitChoice(default_method(path), True)
    if str(option) in SPLIT_METHODS:
        return SplitChoice(str(option), False)
    file = Path(option)
    return SplitChoice(read_split(file).method, False, file)


@dataclass
class PreparedSplit:
    choice: SplitChoice
    recordings: list[Recording]
    split: SplitManifest | None
    """None: a scenario split the caller draws itself (seeded)."""


def prepare(
    path: str | os.PathLike,
    option: str | os.PathLike | None,
    *,
    load_scenario_data: Callable[[Path], list[Recording]],
) -> PreparedSplit:
    """Load the data the way the chosen split needs and return it with the split.

    time-continuous: :func:`load_in_index_order`, cut (or the given split.json's cut
    restored), scenarios = pieces. scenario: ``load_scenario_data(path)`` with the given
    split.json, or no split (the caller's seeded scenario split).
    """
    choice = choose(path, option)
    if choice.method == TIME_CONTINUOUS:
        recordings = load_in_index_order(path)
        split = read_split(choice.file) if choice.file else split_time_continuous(recordings)
        return PreparedSplit(choice, apply_pieces(recordings, split), split)
    split = read_split(choice.file) if choice.file else None
    return PreparedSplit(choice, load_scenario_data(Path(path)), split)


def pieces_table(split: SplitManifest) -> str:
    """The pieces as printed by ``uahl data split``: recording, first row, rows, part."""
    pieces = pieces_of(split)
    total = {part: sum(p.rows for p in pieces if p.part == part) for part in PARTS}
    width = max(len("recording"), *(len(p.recording) for p in pieces))
    lines = [
        f"time-continuous split: {sum(total.values())} rows in index order; "
        + ", ".join(f"{part} {total[part]}" for part in PARTS),
        f"  {'recording':<{width}}  {'first row':>9}  {'rows':>7}  part",
    ]
    lines += [f"  {p.recording:<{width}}  {p.start:>9}  {p.rows:>7}  {p.part}" for p in pieces]
    lines.append("  fusion: each validation piece halved in time (first half fusion-fit, "
                 "second half fusion-check)")  # fmt: skip
    return "\n".join(lines)


def load_for_split(
    path: str | os.PathLike,
    split: SplitManifest | None,
    *,
    load_scenario_data: Callable[[Path], list[Recording]],
) -> list[Recording]:
    """The data read as a fitted model's ``split`` needs it (evaluation, prediction).

    A time-continuous split, or the seven ReV-StED files whatever the split:
    :func:`load_in_index_order` (rows as stored), with the pieces as scenarios when these
    are the recordings the split was cut on (other data stay whole, one scenario named
    after each file, as :func:`uahl.evaluation.run.load_data` reads them). Otherwise
    ``load_scenario_data(path)``.
    """
    tc = split is not None and split.method == TIME_CONTINUOUS
    if not tc and default_method(path) != TIME_CONTINUOUS:
        return load_scenario_data(Path(path))
    recordings = load_in_index_order(path)
    if tc and pieces_match(recordings, split):
        return apply_pieces(recordings, split)
    return recordings
