"""Logged signals out of MDF4 files (asammdf) and CAN logs (python-can + a cantools DBC).

Each signal keeps its own timestamps (absolute seconds, Unix epoch): MDF channel times are
relative to the measurement's start time in the file header; BLF and ASC frames carry
their own. Nothing is resampled here (see :mod:`uahl.data.vehicle_logs.build`).
"""

from __future__ import annotations

import gc
import os
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uahl.data.vehicle_logs._extra import require
from uahl.data.vehicle_logs.can_decode import decode_frames
from uahl.data.vehicle_logs.channel_map import MapEntry
from uahl.errors import DataError

MDF_SUFFIXES = (".mf4", ".mdf")
CAN_SUFFIXES = (".blf", ".asc")
LOG_SUFFIXES = MDF_SUFFIXES + CAN_SUFFIXES


@dataclass
class RawSignal:
    """One logged signal as the file holds it (file units, the file's sign)."""

    name: str
    time: np.ndarray
    values: np.ndarray
    unit: str
    origin: str
    """Where it came from, for messages: ``MDF group 3`` or ``CAN 0x1A0 ESP_21 (bus 0)``."""
    message: str = ""
    """The DBC message or MDF channel group name (what a map's ``message`` names)."""


@dataclass
class LogContents:
    """What a log holds: its signals by name and, for CAN logs, frame statistics."""

    signals: dict[str, list[RawSignal]]
    """By signal name (every occurrence) when listing a log; by map key when reading one."""
    n_frames: int = 0
    n_error_frames: int = 0
    error_frame_times: list[float] = field(default_factory=list)
    unknown_ids: dict[int, int] = field(default_factory=dict)
    """Frame ID -> number of frames, for IDs the DBC does not define."""


def is_vehicle_log(path: str | os.PathLike) -> bool:
    return Path(path).suffix.lower() in LOG_SUFFIXES


# --------------------------------------------------------------------------- MDF4


def _open_mdf(path: Path):
    asammdf = require("asammdf", "reading MDF4 files")
    if not path.is_file():
        raise DataError("file does not exist", file=str(path))
    message = None
    # asammdf's half-built object fails again in __del__ for a broken file: that second
    # report ("Exception ignored in ...") is noise beside the error raised here.
    hook, sys.unraisablehook = sys.unraisablehook, lambda _: None
    try:
        return asammdf.MDF(path)
    except Exception as exc:  # asammdf raises many unrelated types for a broken file
        message = f"not a readable MDF file: {exc}"
    finally:
        gc.collect()
        sys.unraisablehook = hook
    raise DataError(message, file=str(path))


def has_can_frames(path: Path) -> bool:
    """An MDF4 bus logging file: raw CAN frames (``CAN_DataFrame``) to decode with a DBC."""
    with _open_mdf(path) as mdf:
        return "CAN_DataFrame" in mdf.channels_db


def _mdf_start(mdf) -> float:
    return float(mdf.header.start_time.timestamp())


def _mdf_signal(mdf, path: Path, name: str, group: int, index: int, t0: float) -> RawSignal:
    try:
        sig = mdf.get(name, group=group, index=index)
    except Exception as exc:
        raise DataError(f"channel {name!r} cannot be read: {exc}", file=str(path)) from exc
    values = np.asarray(sig.samples)
    if values.dtype.kind not in "iufb" or values.ndim != 1:
        raise DataError(f"channel {name!r} is not a numeric scalar signal", file=str(path))
    unit = sig.unit if isinstance(sig.unit, str) else ""
    return RawSignal(name, t0 + np.asarray(sig.timestamps, dtype=np.float64),
                     values.astype(np.float64), unit, f"MDF group {group}",
                     _group_name(mdf, group))  # fmt: skip


def _mdf_occurrences(mdf, name: str) -> list[tuple[int, int]]:
    masters = {(g, i) for g, grp in enumerate(mdf.groups) for i, ch in enumerate(grp.channels)
               if getattr(ch, "channel_type", 0) in (2, 3)}  # fmt: skip
    return [occ for occ in mdf.channels_db.get(name, ()) if tuple(occ) not in masters]


def _group_name(mdf, group: int) -> str:
    cg = mdf.groups[group].channel_group
    return str(getattr(cg, "acq_name", "") or "")


def read_mdf_signals(path: Path, entries: Iterable[MapEntry]) -> LogContents:
    """The mapped channels of an MDF4 file by map key; a channel not in the file is a
    DataError."""
    with _open_mdf(path) as mdf:
        t0 = _mdf_start(mdf)
        found: dict[str, list[RawSignal]] = {}
        for entry in entries:
            occ = _mdf_occurrences(mdf, entry.signal)
            if entry.message is not None:
                occ = [o for o in occ if _group_name(mdf, o[0]) == entry.message]
            if not occ:
                raw_can = "CAN_DataFrame" in mdf.channels_db
                raise DataError(
                    f"{entry.label}: the file has no channel {entry.signal!r}"
                    + (f" in group {entry.message!r}" if entry.message else "")
                    + ("; it logs raw CAN frames: give the DBC (--dbc car.dbc)" if raw_can
                       else "; `uahl data map-template` lists its channels"),
                    file=str(path),
                )
            if len(occ) > 1:
                groups = ", ".join(f"{o[0]} ({_group_name(mdf, o[0]) or 'unnamed'})" for o in occ)
                raise DataError(
                    f"{entry.label}: channel {entry.signal!r} occurs in groups {groups}; "
                    f"name the group with message = \"...\"",
                    file=str(path),
                )
            found[entry.key] = [_mdf_signal(mdf, path, entry.signal, *occ[0], t0)]
        return LogContents(found)


def list_mdf_signals(path: Path) -> LogContents:
    """Every numeric scalar channel of an MDF4 file (for map templates)."""
    with _open_mdf(path) as mdf:
        t0 = _mdf_start(mdf)
        found: dict[str, list[RawSignal]] = {}
        for name in mdf.channels_db:
            for group, index in _mdf_occurrences(mdf, name):
                try:
                    sig = _mdf_signal(mdf, path, name, group, index, t0)
                except DataError:
                    continue
                found.setdefault(name, []).append(sig)
        return LogContents(found)


# --------------------------------------------------------------------------- CAN


def load_dbc(path: str | os.PathLike):
    cantools = require("cantools", "decoding CAN logs")
    path = Path(path)
    if not path.is_file():
        raise DataError("DBC file does not exist", file=str(path))
    try:
        return cantools.database.load_file(str(path), strict=False)
    except Exception as exc:  # cantools raises parser-specific types
        raise DataError(f"not a readable DBC file: {exc}", file=str(path)) from exc


@dataclass
class _Frames:
    """Data frames by (bus, frame ID): times (s), payloads ``(n, width)`` uint8, lengths."""

    times: dict[tuple[int, int], np.ndarray]
    data: dict[tuple[int, int], np.ndarray]
    dlc: dict[tuple[int, int], np.ndarray]
    n_frames: int
    error_times: list[float]


def _pack(times: dict, payloads: dict, n: int, errors: list[float]) -> _Frames:
    data, dlc = {}, {}
    for k, rows in payloads.items():
        width = max(8, max(len(r) for r in rows))
        data[k] = np.frombuffer(b"".join(r.ljust(width, b"\0") for r in rows),
                                dtype=np.uint8).reshape(len(rows), width)  # fmt: skip
        dlc[k] = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    return _Frames({k: np.asarray(v) for k, v in times.items()}, data, dlc, n, errors)


def _read_python_can(path: Path, kind: str) -> _Frames:
    can = require("can", "reading BLF/ASC CAN logs")
    times: dict[tuple[int, int], list[float]] = {}
    payloads: dict[tuple[int, int], list[bytes]] = {}
    errors: list[float] = []
    n = 0
    try:
        if kind == "BLF":
            reader = can.BLFReader(str(path))
        else:
            reader = can.ASCReader(str(path), relative_timestamp=False)
        with reader:
            for msg in reader:
                n += 1
                if msg.is_error_frame:
                    errors.append(float(msg.timestamp))
                    continue
                if msg.is_remote_frame:
                    continue
                bus = msg.channel if isinstance(msg.channel, int) else 0
                k = (bus, int(msg.arbitration_id))
                times.setdefault(k, []).append(float(msg.timestamp))
                payloads.setdefault(k, []).append(bytes(msg.data))
            expected = getattr(reader, "object_count", None)
    except Exception as exc:  # python-can raises parser-specific types
        raise DataError(f"not a readable {kind} file: {exc}", file=str(path)) from exc
    if kind == "BLF":
        header_size = getattr(reader, "file_size", 0)
        if expected and n < expected or header_size and path.stat().st_size < header_size:
            raise DataError(
                f"truncated BLF file: {n} of the {expected} logged objects could be read "
                f"({path.stat().st_size} of {header_size} bytes)",
                file=str(path),
            )
    return _pack(times, payloads, n, errors)


def _read_mdf_bus_logging(path: Path) -> _Frames:
    """The ``CAN_DataFrame`` groups of an MDF4 bus logging file, read as arrays."""
    with _open_mdf(path) as mdf:
        t0 = _mdf_start(mdf)
        parts = []
        for group, _ in mdf.channels_db.get("CAN_DataFrame.ID", ()):
            def get(name, group=group):
                return mdf.get(f"CAN_DataFrame.{name}", group=group)

            ident = get("ID")
            parts.append((t0 + ident.timestamps, ident.samples.astype(np.int64) & 0x1FFFFFFF,
                          get("BusChannel").samples.astype(np.int64),
                          get("DataBytes").samples, get("DataLength").samples))  # fmt: skip
        errors = [t0 + float(t) for g, _ in mdf.channels_db.get("CAN_ErrorFrame.ID", ())
                  for t in mdf.get("CAN_ErrorFrame.ID", group=g).timestamps]  # fmt: skip
    frames = _Frames({}, {}, {}, sum(p[0].size for p in parts) + len(errors), errors)
    for t, ident, bus, payload, dlc in parts:
        for k in set(zip(bus.tolist(), ident.tolist(), strict=True)):
            sel = (bus == k[0]) & (ident == k[1])
            old = (frames.times.get(k), frames.data.get(k), frames.dlc.get(k))
            new = (t[sel], payload[sel], dlc[sel].astype(np.int64))
            if old[0] is not None:
                new = tuple(np.concatenate([o, m]) for o, m in zip(old, new, strict=True))
            frames.times[k], frames.data[k], frames.dlc[k] = new
    return frames


def _read_frames(path: Path) -> _Frames:
    if not path.is_file():
        raise DataError("file does not exist", file=str(path))
    kind = {".blf": "BLF", ".asc": "ASC"}.get(path.suffix.lower(), "MF4")
    if kind == "MF4":
        require("asammdf", "reading MDF4 bus logging")
        try:
            frames = _read_mdf_bus_logging(path)
        except DataError:
            raise
        except Exception as exc:  # asammdf raises many unrelated types
            raise DataError(f"not a readable MDF4 bus logging file: {exc}", file=str(path)) from exc
    else:
        frames = _read_python_can(path, kind)
    if frames.n_frames == 0:
        raise DataError(f"no CAN frames in the {kind} file", file=str(path))
    return frames


def _find_dbc_signal(db, entry: MapEntry, dbc_name: str):
    hits = [(m, s) for m in db.messages for s in m.signals if s.name == entry.signal
            and (entry.message is None or m.name == entry.message)]  # fmt: skip
    if not hits:
        raise DataError(
            f"{entry.label}: the DBC {dbc_name} defines no signal {entry.signal!r}"
            + (f" in message {entry.message!r}" if entry.message else ""),
        )
    if len(hits) > 1:
        names = ", ".join(m.name for m, _ in hits)
        raise DataError(
            f"{entry.label}: signal {entry.signal!r} is in messages {names} of {dbc_name}; "
            f"name one with message = \"...\""
        )
    return hits[0]


def _decode(message, key: tuple[int, int], frames: _Frames, file: str) -> dict:
    """Decode every frame of ``message`` on one bus: signal -> (times, values)."""
    return decode_frames(message, frames.times[key], frames.data[key], frames.dlc[key], file)


def _bus_keys(frames: _Frames, frame_id: int, bus: int | None) -> list[tuple[int, int]]:
    return [k for k in frames.times if k[1] == frame_id and (bus is None or k[0] == bus)]


def read_can_signals(
    path: Path, dbc: str | os.PathLike, entries: Iterable[MapEntry]
) -> LogContents:
    """The mapped signals of a BLF/ASC/MDF4-bus-logging file, by map key, decoded through
    ``dbc``."""
    db = load_dbc(dbc)
    frames = _read_frames(path)
    file, dbc_name = str(path), Path(dbc).name
    found: dict[str, list[RawSignal]] = {}
    decoded_cache: dict[tuple[int, int], dict] = {}
    for entry in entries:
        try:
            message, sig = _find_dbc_signal(db, entry, dbc_name)
        except DataError as exc:
            raise DataError(str(exc), file=file) from None
        keys = _bus_keys(frames, message.frame_id, entry.channel)
        if not keys:
            ids = ", ".join(f"0x{i:X}" for i in sorted({k[1] for k in frames.times})[:20])
            raise DataError(
                f"{entry.label}: the log has no frame of DBC message {message.name} "
                f"(0x{message.frame_id:X})"
                + (f" on bus {entry.channel}" if entry.channel is not None else "")
                + f"; its frame IDs are {ids}",
                file=file,
            )
        if len(keys) > 1:
            raise DataError(
                f"{entry.label}: message {message.name} (0x{message.frame_id:X}) is on buses "
                f"{sorted(k[0] for k in keys)}; name one with channel = N",
                file=file,
            )
        if keys[0] not in decoded_cache:
            decoded_cache[keys[0]] = _decode(message, keys[0], frames, file)
        ts, vs = decoded_cache[keys[0]].get(sig.name, ([], []))
        if len(ts) == 0:
            raise DataError(f"{entry.label}: no frame carries the signal (multiplexed?)",
                            file=file)  # fmt: skip
        origin = f"CAN 0x{message.frame_id:X} {message.name} (bus {keys[0][0]})"
        found[entry.key] = [RawSignal(sig.name, np.asarray(ts), np.asarray(vs),
                                      sig.unit or "", origin, message.name)]  # fmt: skip
    return _contents(found, frames, db)


def _contents(found: dict, frames: _Frames, db) -> LogContents:
    known = {m.frame_id for m in db.messages}
    unknown: dict[int, int] = {}
    for (_, fid), ts in frames.times.items():
        if fid not in known:
            unknown[fid] = unknown.get(fid, 0) + len(ts)
    return LogContents(found, frames.n_frames, len(frames.error_times),
                       frames.error_times, unknown)  # fmt: skip


def list_can_signals(path: Path, dbc: str | os.PathLike) -> LogContents:
    """Every DBC signal the log carries (for map templates)."""
    db = load_dbc(dbc)
    frames = _read_frames(path)
    found: dict[str, list[RawSignal]] = {}
    for message in db.messages:
        for bus in sorted({k[0] for k in frames.times if k[1] == message.frame_id}):
            for name, (ts, vs) in _decode(message, (bus, message.frame_id), frames,
                                          str(path)).items():  # fmt: skip
                unit = message.get_signal_by_name(name).unit or ""
                origin = f"CAN 0x{message.frame_id:X} {message.name} (bus {bus})"
                found.setdefault(name, []).append(
                    RawSignal(name, np.asarray(ts), np.asarray(vs), unit, origin, message.name)
                )
    return _contents(found, frames, db)


def read_log_signals(
    path: str | os.PathLike, entries: Iterable[MapEntry], dbc: str | os.PathLike | None
) -> LogContents:
    """Dispatch on the suffix: MDF4 by channel name, BLF/ASC through the DBC."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in MDF_SUFFIXES and not (dbc is not None and has_can_frames(path)):
        return read_mdf_signals(path, entries)
    if suffix in LOG_SUFFIXES:
        if dbc is None:
            raise DataError("a CAN log needs the car's DBC file (--dbc car.dbc)", file=str(path))
        return read_can_signals(path, dbc, entries)
    raise DataError(f"not a vehicle log: use {', '.join(LOG_SUFFIXES)}", file=str(path))


def read_mapped_signals(
    path: Path, entries: Iterable[MapEntry], dbc: str | os.PathLike | None
) -> LogContents:
    """The mapped signals of the main log and of the entries' own files (``file = ...``)."""
    by_file: dict[Path, list[MapEntry]] = {}
    for entry in entries:
        by_file.setdefault(entry.source_path(path), []).append(entry)
    merged = LogContents({})
    for file, mine in by_file.items():
        if file != path and not file.is_file():
            raise DataError(f"{mine[0].label}: its file {file} does not exist", file=str(path))
        part = read_log_signals(file, mine, dbc)
        for entry in mine:
            merged.signals[entry.key] = part.signals[entry.key]
        merged.n_frames += part.n_frames
        merged.n_error_frames += part.n_error_frames
        merged.error_frame_times += part.error_frame_times
        for fid, n in part.unknown_ids.items():
            merged.unknown_ids[fid] = merged.unknown_ids.get(fid, 0) + n
    return merged


def list_log_signals(path: str | os.PathLike, dbc: str | os.PathLike | None) -> LogContents:
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in MDF_SUFFIXES and not (dbc is not None and has_can_frames(path)):
        return list_mdf_signals(path)
    if suffix in LOG_SUFFIXES:
        if dbc is None:
            raise DataError("a CAN log needs the car's DBC file (--dbc car.dbc)", file=str(path))
        return list_can_signals(path, dbc)
    raise DataError(f"not a vehicle log: use {', '.join(LOG_SUFFIXES)}", file=str(path))
