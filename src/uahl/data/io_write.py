"""Writing recordings: the ReV-StED schema (full-dataset names, file units, the dataset's
signs; channels to 12 significant digits in CSV) and the canonical SI form, CSV or Parquet
by suffix, each written atomically. :mod:`uahl.data.io` (the readers) re-exports the
writers; its docstring states the schemas and the precision of a round trip.
"""

from __future__ import annotations

import os
from collections.abc import Collection
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv

from uahl import signals
from uahl.atomic import atomic_path
from uahl.data.recording import Recording
from uahl.data.tables import file_kind
from uahl.errors import DataError

REVSTED_SIGNIFICANT_DIGITS = 12

#: Column order written by :func:`write_revsted` (the order of the published sample).
REVSTED_WRITE_ORDER: tuple[signals.Channel, ...] = (
    signals.TIME,
    signals.LATERAL_ACCELERATION,
    signals.BRAKE_PRESSURE,
    signals.SPEEDOMETER,
    signals.STEERING_WHEEL_ANGLE,
    signals.WHEEL_SPEED_FR,
    signals.WHEEL_SPEED_FL,
    signals.WHEEL_SPEED_RR,
    signals.WHEEL_SPEED_RL,
    signals.YAW_RATE,
    signals.TARGET,
)



_POW10 = np.array([float(f"1e{i}") for i in range(23)])  # exact doubles 1e0 ... 1e22


def round_significant(x: np.ndarray, digits: int = REVSTED_SIGNIFICANT_DIGITS) -> np.ndarray:
    """The double nearest to ``x`` rounded to ``digits`` significant decimal digits.

    Vectorised ``float(f"{x:.{digits}g}")``: ``rint(x * 10^k) / 10^k`` with an exact power
    of ten is one correctly rounded division, so the shortest repr of the result has at
    most ``digits`` digits (e.g. 20.875000000000004 -> 20.875). Near an exact tie the last
    digit may differ by one from ``%.12g`` (the product ``x * 10^k`` is rounded first);
    the relative error stays below ``10^(1 - digits)``. Values whose scale needs
    more than 22 decimals (|x| < 1e-11 at 12 digits) are left as they are.
    """
    x = np.asarray(x, dtype=np.float64)
    out = x.copy()
    finite = np.isfinite(x) & (x != 0)
    k = np.zeros(x.shape, dtype=np.int64)
    k[finite] = digits - 1 - np.floor(np.log10(np.abs(x[finite]))).astype(np.int64)
    up = finite & (k >= 0) & (k <= 22)
    out[up] = np.rint(x[up] * _POW10[k[up]]) / _POW10[k[up]]
    down = finite & (k < 0) & (k >= -22)
    out[down] = np.rint(x[down] / _POW10[-k[down]]) * _POW10[-k[down]]
    return out


def _write_csv(frame: pd.DataFrame, tmp: Path) -> None:
    # pyarrow writes floats with the shortest exact repr, ~10x faster than pandas' to_csv.
    # Its header is always quoted; write a plain one so the file stays quote-free.
    bad = [c for c in frame.columns if any(ch in str(c) for ch in ',"\n')]
    if bad:
        raise DataError(f"column names must not contain commas, quotes or newlines: {bad}")
    table = pa.Table.from_pandas(frame, preserve_index=False)
    with open(tmp, "wb") as f:
        f.write((",".join(map(str, frame.columns)) + "\n").encode())
        pacsv.write_csv(table, f, write_options=pacsv.WriteOptions(include_header=False))


def _write_frame(frame: pd.DataFrame, path: Path) -> Path:
    kind = file_kind(path)
    with atomic_path(path) as tmp:
        if kind == "parquet":
            frame.to_parquet(tmp, index=False)
        else:
            _write_csv(frame, tmp)
    return path


def revsted_frame(
    recording: Recording, *, include_extra: bool | Collection[str] = False
) -> pd.DataFrame:
    """The recording in the ReV-StED schema: full-dataset names, file units, dataset sign.
    ``include_extra``: True appends every ``extra`` channel, a collection of names those."""
    data: dict[str, np.ndarray] = {}
    for ch in REVSTED_WRITE_ORDER:
        if ch is signals.TARGET and recording.target is None:
            continue
        data[ch.file_name] = ch.si_to_file(recording.channel(ch.key))
    if include_extra:
        wanted = recording.extra if include_extra is True else include_extra
        missing = [k for k in wanted if k not in recording.extra]
        if missing:
            raise DataError(f"no extra channel {missing[0]!r} to write",
                            file=recording.source or recording.name)
        for key in wanted:
            values = recording.extra[key]
            if key in data:
                raise DataError(f"extra channel {key!r} clashes with a ReV-StED column")
            data[key] = values
    return pd.DataFrame(data)


def write_revsted(
    recording: Recording, path: str | os.PathLike, *,
    include_extra: bool | Collection[str] = False,
) -> Path:
    """Write the ReV-StED schema (CSV or Parquet by suffix), atomically.

    ``include_extra`` appends ``recording.extra`` channels (True: all; or those named)
    under their own names, in SI (readers of the schema keep them in ``extra``).
    """
    path = Path(path)
    frame = revsted_frame(recording, include_extra=include_extra)
    if file_kind(path) == "csv":
        # Channels to 12 significant digits; the epoch time keeps its exact repr
        # (12 digits would cut sub-second digits).
        for ch in REVSTED_WRITE_ORDER[1:]:
            if ch.file_name in frame:
                frame[ch.file_name] = round_significant(frame[ch.file_name].to_numpy())
    return _write_frame(frame, path)


def write_canonical(recording: Recording, path: str | os.PathLike) -> Path:
    """Write the canonical SI form (columns = signal keys + extras), CSV or Parquet, atomic.

    Float64 round trip is exact in both formats (CSV uses the shortest exact repr).
    """
    return _write_frame(recording.to_frame(), Path(path))
