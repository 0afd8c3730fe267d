"""Reading a recording file into a table: the file's kind by suffix, the structural checks
of a CSV (encoding, line format, field counts, a unique header) and the Parquet reader, each
failure a located :class:`uahl.errors.DataError`. :mod:`uahl.data.io` turns the table into a
:class:`uahl.data.recording.Recording`.
"""

from __future__ import annotations

import csv
import io as _io
from pathlib import Path

import numpy as np
import pandas as pd

from uahl import signals
from uahl.errors import DataError

CSV_SUFFIXES = (".csv",)
PARQUET_SUFFIXES = (".parquet", ".pq")


def file_kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in CSV_SUFFIXES:
        return "csv"
    if suffix in PARQUET_SUFFIXES:
        return "parquet"
    raise DataError(
        f"unknown file type {suffix!r}; use {', '.join(CSV_SUFFIXES + PARQUET_SUFFIXES)}",
        file=str(path),
    )


# --------------------------------------------------------------------------- reading


def _field_counts(data: bytes, quoted: bool) -> np.ndarray:
    """Fields per line (0 for a blank line), one entry per line of ``data``."""
    if quoted:  # commas may sit inside quoted fields: let the csv module count
        text = data.decode("utf-8")
        counts = [len(row) for row in csv.reader(_io.StringIO(text, newline=""))]
        return np.asarray(counts, dtype=np.int64)
    buf = np.frombuffer(data, dtype=np.uint8)
    newlines = np.flatnonzero(buf == 10)
    ends_with_newline = buf.size > 0 and buf[-1] == 10
    line_ends = newlines if ends_with_newline else np.append(newlines, buf.size)
    line_starts = np.concatenate(([0], line_ends[:-1] + 1))
    commas = np.flatnonzero(buf == 44)
    per_line = np.bincount(np.searchsorted(line_ends, commas), minlength=line_ends.size) + 1
    # A line with only "\r" or nothing is blank.
    blank = (line_ends - line_starts) - (buf[np.maximum(line_ends - 1, 0)] == 13) <= 0
    per_line[blank] = 0
    return per_line


def _check_csv_structure(data: bytes, header: list[str], file: str) -> None:
    """Every line must have the header's number of fields (ragged / truncated rows).

    pandas fills a short row with NaN silently and turns a row with one field too many
    into an index column, shifting every column by one; so the fields are counted here.
    """
    n_fields = len(header)
    per_line = _field_counts(data, quoted=b'"' in data)
    content = np.flatnonzero(per_line > 0)
    last_content = int(content[-1]) if content.size else -1
    bad = np.flatnonzero((per_line != n_fields)[: last_content + 1])
    if not bad.size:
        return
    line = int(bad[0])
    got = int(per_line[line])
    ends_with_newline = data.endswith(b"\n")
    lines = data.split(b"\n", line + 1)
    text = lines[line].rstrip(b"\r") if line < len(lines) else b""
    if line == last_content and not ends_with_newline and got < n_fields:
        what = "truncated file: the last line is cut"
    elif header and header[-1] == "" and got == n_fields - 1:
        what = "the header ends with a delimiter (an empty last column name) that the rows lack"
    elif got == n_fields + 1 and text.endswith(b","):
        what = "the row ends with a delimiter that the header lacks (columns would shift)"
    else:
        what = "ragged row"
    raise DataError(
        f"{what}: file line {line + 1} has {got} field(s), the header has {n_fields}",
        file=file,
        row=line,
    )


def ragged_lines(data: bytes, n_fields: int) -> np.ndarray:
    """0-based file lines (after the header) whose field count is not ``n_fields``."""
    per_line = _field_counts(data, quoted=b'"' in data)
    bad = np.flatnonzero((per_line != n_fields) & (per_line > 0))
    return bad[bad > 0]


def drop_lines(data: bytes, lines: np.ndarray) -> bytes:
    """``data`` without the given 0-based lines (unquoted CSV: a line is a row)."""
    rows = data.split(b"\n")
    keep = np.ones(len(rows), dtype=bool)
    keep[lines[lines < len(rows)]] = False
    return b"\n".join(r for r, k in zip(rows, keep, strict=True) if k)


def _check_unique_header(names: list[str], file: str) -> None:
    """A channel named twice is ambiguous (pandas would rename the second ``name.1`` and
    silently use the first)."""
    known = {n for ch in signals.ALL_CHANNELS for n in (ch.key, *ch.revsted_names)}
    seen: set[str] = set()
    for name in names:
        if name in seen and name in known:
            raise DataError("the column appears twice in the header", file=file, column=name)
        seen.add(name)


def _check_utf8(data: bytes, file: str) -> None:
    """A byte that is not UTF-8, in the header or any cell, named by line and column."""
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start)
        line_start = data.rfind(b"\n", 0, exc.start) + 1
        field = data.count(b",", line_start, exc.start)
        header = data[: data.find(b"\n") if b"\n" in data else len(data)]
        names = header.decode("utf-8", errors="replace").rstrip("\r").split(",")
        where = "in the header" if line == 0 else f"in a data cell (file line {line + 1})"
        raise DataError(
            f"byte 0x{data[exc.start]:02x} {where} is not UTF-8 (likely a Latin-1 or "
            f"Windows-1252 export); save the file as UTF-8",
            file=file,
            column=names[field].strip().strip('"') if line and field < len(names) else None,
            row=line if line else None,
        ) from None


def _check_line_format(data: bytes, file: str) -> None:
    """Line endings and separators of other tools and locales, named as such."""
    if b"\n" not in data and b"\r" in data:
        raise DataError(
            "the lines end in a carriage return only (old Mac line endings), so the file "
            "reads as one line; convert it to LF or CRLF line endings",
            file=file,
        )
    header_end = data.find(b"\n")
    header = data[: header_end if header_end >= 0 else len(data)]
    if header.count(b"\t") > header.count(b","):
        raise DataError(
            "the file is tab-separated; export it with ',' as the separator", file=file
        )
    if header.count(b";") > header.count(b","):
        first_row = data[header_end + 1 :].split(b"\n", 1)[0] if header_end >= 0 else b""
        comma = " with decimal commas" if b"," in first_row else ""
        raise DataError(
            f"the file is semicolon-separated{comma} (a European-locale spreadsheet export); "
            f"export it with ',' as the separator and '.' as the decimal mark",
            file=file,
        )
    if header_end < 0 or not data[header_end + 1 :].strip():
        raise DataError("header only: the file has no data rows", file=file)


def _read_parquet(path: Path) -> pd.DataFrame:
    import pyarrow.parquet as pq

    file = str(path)
    try:
        names = pq.read_schema(path).names
        seen: set[str] = set()
        for name in names:
            if name in seen:
                raise DataError("the column appears twice in the Parquet file", file=file,
                                column=name)  # fmt: skip
            seen.add(name)
        frame = pd.read_parquet(path)
    except DataError:
        raise
    except Exception as exc:  # pyarrow raises several unrelated types
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"not a readable Parquet file: {first[:200]}", file=file) from exc
    if frame.shape[1] == 0:
        raise DataError("empty file: no columns", file=file)
    if len(frame) == 0:
        raise DataError("header only: the file has columns but no data rows", file=file)
    return frame


def read_table(
    path: Path, *, dropped: list[int] | None = None
) -> tuple[pd.DataFrame, int | None]:
    """The raw table (structure checked, values unconverted) and the data-row -> file-line
    offset (1 for CSV, None for Parquet).

    ``dropped`` (a list, for a replay of a damaged log): a CSV row whose field count is not
    the header's (ragged, or the last line cut) is left out instead of refused, and its
    1-based file line appended, so that no value is ever read into another column; the
    replay sees the row as a missing sample. Without it such a row is an error.
    """
    file = str(path)
    kind = file_kind(path)
    if not path.is_file():
        raise DataError("file does not exist", file=file)
    if kind == "parquet":
        return _read_parquet(path), None
    data = path.read_bytes()
    if not data.strip():
        raise DataError("empty file", file=file)
    _check_utf8(data, file)
    _check_line_format(data, file)
    header_line = data[: data.find(b"\n")].decode().rstrip("\r")
    header = [n.strip() for n in next(csv.reader([header_line]))]
    if dropped is not None and b'"' not in data:
        bad = ragged_lines(data, len(header))
        # Most rows ragged is the header's fault (a trailing delimiter): still refused.
        if bad.size and 2 * bad.size < data.count(b"\n"):
            dropped.extend(int(line) + 1 for line in bad)
            data = drop_lines(data, bad)
    _check_csv_structure(data, header, file)
    _check_unique_header(header, file)
    try:
        # index_col=False: a row with one field too many must never become an index.
        frame = pd.read_csv(_io.BytesIO(data), low_memory=False, index_col=False)
    except pd.errors.ParserError as exc:
        raise DataError(f"malformed CSV: {exc}", file=file) from exc
    # An empty last header name with empty cells (a trailing delimiter on every line).
    if header and header[-1] == "" and frame.iloc[:, -1].isna().all():
        frame = frame.iloc[:, :-1]
    return frame, 1
