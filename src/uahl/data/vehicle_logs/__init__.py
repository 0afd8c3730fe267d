"""Vehicle logs as recordings: MDF4 files and BLF/ASC CAN logs mapped onto the signal schema.

Optional extra ``uahl[vehicle-logs]`` (asammdf, python-can, cantools), imported only when
a log is read. A TOML channel map (:mod:`.channel_map`) says which logged signal feeds
each schema channel, in which unit and sign; :func:`read_vehicle_log` reads the mapped
signals with their own timestamps and builds the recording on the 50 Hz grid with the
closest-preceding rule (:mod:`.build`), returning a :class:`SyncReport` beside it.
:func:`load_recording` is the one entry point for commands: a vehicle log with a map, or a
ReV-StED / canonical CSV/Parquet file. See docs/vehicle-logs.md.
"""

from __future__ import annotations

import os
from pathlib import Path

from uahl.data.recording import Recording
from uahl.data.vehicle_logs._extra import MissingExtraError
from uahl.data.vehicle_logs.build import GapPolicy, SignalSync, SyncReport, build_recording
from uahl.data.vehicle_logs.channel_map import (
    MAP_KEYS,
    ChannelMap,
    MapEntry,
    as_channel_map,
    channel_map_from_dict,
    channel_map_toml,
    read_channel_map,
)
from uahl.data.vehicle_logs.sources import LOG_SUFFIXES, is_vehicle_log, read_mapped_signals
from uahl.errors import DataError

__all__ = [
    "LOG_SUFFIXES",
    "MAP_KEYS",
    "ChannelMap",
    "MapEntry",
    "MissingExtraError",
    "SignalSync",
    "SyncReport",
    "as_channel_map",
    "channel_map_from_dict",
    "channel_map_toml",
    "is_vehicle_log",
    "load_recording",
    "read_channel_map",
    "read_vehicle_log",
]


def read_vehicle_log(
    path: str | os.PathLike,
    *,
    channel_map: ChannelMap | dict | str | os.PathLike,
    dbc: str | os.PathLike | None = None,
    gaps: GapPolicy = "error",
    start: float | None = None,
    name: str | None = None,
    as_logged: bool = False,
) -> tuple[Recording, SyncReport]:
    """An MDF4 (``.mf4``/``.mdf``) or CAN (``.blf``/``.asc``, needs ``dbc``) log as a
    validated SI :class:`Recording` on the map's grid (default 50 Hz), and its sync report.

    ``channel_map``: a :class:`ChannelMap`, its dict form or the TOML file's path.
    ``gaps``: what to do with grid rows where a signal has no current sample ("error", the
    default, or "split": cut them out, one scenario per remaining part).
    ``start``: the first grid time (Unix s); default the first raster time
    ``k / rate_hz`` at which every mapped signal has a sample.
    ``as_logged``: keep what a replay through the streaming sensor repairs (NaN samples,
    impossible values, a signal without a current sample: NaN on those rows; rows where
    no signal has one are cut), see :func:`.build.build_recording`.
    """
    path = Path(path)
    cmap = as_channel_map(channel_map)
    contents = read_mapped_signals(path, cmap.entries.values(), dbc)
    return build_recording(contents, cmap, file=str(path), name=name or path.stem, gaps=gaps,
                           start=start, as_logged=as_logged)  # fmt: skip


def load_recording(
    path: str | os.PathLike,
    *,
    channel_map: ChannelMap | dict | str | os.PathLike | None = None,
    dbc: str | os.PathLike | None = None,
    gaps: GapPolicy = "error",
    **read_kwargs,
) -> Recording:
    """Any recording file a command accepts: a vehicle log (with ``channel_map``) or a
    ReV-StED / canonical CSV/Parquet file (``read_kwargs`` go to
    :func:`uahl.data.io.read_recording`). ``as_logged=True``: the file with its damage
    kept for a replay through the streaming sensor (:func:`uahl.data.io.read_as_logged`,
    ``read_vehicle_log(as_logged=True)``)."""
    as_logged = bool(read_kwargs.pop("as_logged", False))
    if is_vehicle_log(path):
        if channel_map is None:
            raise DataError(
                "a vehicle log needs a channel map (--map car.toml); "
                "`uahl data map-template` writes a first one",
                file=str(path),
            )
        if read_kwargs.get("fill_gaps"):
            raise DataError(
                "gap filling applies to CSV/Parquet files; a vehicle log's gaps are cut "
                "out with gaps='split' (--gaps split)",
                file=str(path),
            )
        return read_vehicle_log(path, channel_map=channel_map, dbc=dbc, gaps=gaps,
                                as_logged=as_logged)[0]  # fmt: skip
    if channel_map is not None or dbc is not None:
        raise DataError(
            f"--map/--dbc apply to vehicle logs ({', '.join(LOG_SUFFIXES)}) only",
            file=str(path),
        )
    from uahl.data import io

    if as_logged:
        return io.read_as_logged(path)
    return io.read_recording(path, **read_kwargs)
