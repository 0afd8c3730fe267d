"""The channel map: which logged signal feeds each channel of the schema, in which unit and sign.

A TOML file with one ``[signals]`` table keyed by the schema's channel keys::

    [signals]
    speedometer          = { signal = "KBI_Tachogeschwindigkeit", unit = "km/h" }
    steering_wheel_angle = { signal = "LWI_Lenkradwinkel", unit = "deg", sign = 1 }
    yaw_rate             = { signal = "ESP_Gierrate", unit = "deg/s", sign = -1 }
    ...
    sideslip             = { signal = "Correvit_Beta", unit = "deg" }   # optional

    [sync]                # optional
    rate_hz = 50.0        # the grid of the recording
    max_age_s = 0.1       # a signal older than this on a grid row is a gap

``sign`` (default 1) is +1 or -1 and turns the logged convention into ISO 8855 (positive
to the left). Optional per entry: ``message`` (the DBC message or MDF channel group
carrying the signal, when its name is not unique), ``channel`` (CAN bus number) and
``file`` (a reference sensor's own log beside the main one, e.g.
``file = "{stem}_correvit.mf4"``; it must share the main log's clock).
Every input is required; ``sideslip`` (the reference β) is optional.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from uahl import signals
from uahl.data.vehicle_logs import units
from uahl.errors import DataError

MAP_KEYS: tuple[str, ...] = (*signals.INPUT_KEYS, signals.TARGET.key)
DEFAULT_RATE_HZ = signals.SAMPLE_RATE_HZ
DEFAULT_MAX_AGE_S = 0.1
_ENTRY_FIELDS = {"signal", "unit", "sign", "message", "channel", "file"}


@dataclass(frozen=True)
class MapEntry:
    """One ``[signals]`` entry: ``package value = logged value * factor * sign``."""

    key: str
    signal: str
    unit: str
    sign: int = 1
    message: str | None = None
    channel: int | None = None
    file: str | None = None
    """Another log holding this signal (a reference sensor's own file), relative to the
    main log's folder; ``{stem}`` stands for the main log's name without suffix."""

    def source_path(self, log: Path) -> Path:
        """The file this entry's signal is read from, for the main log ``log``."""
        if self.file is None:
            return log
        return log.parent / self.file.replace("{stem}", log.name.split(".")[0])

    @property
    def factor(self) -> float:
        f = units.factor(self.key, self.unit)
        assert f is not None, "checked when the map was read"
        return f * self.sign

    @property
    def label(self) -> str:
        """How messages name this entry: the map key and the logged signal."""
        return f"[signals].{self.key} ({self.signal!r})"


@dataclass(frozen=True)
class ChannelMap:
    entries: dict[str, MapEntry]
    rate_hz: float = DEFAULT_RATE_HZ
    max_age_s: float = DEFAULT_MAX_AGE_S
    source: str | None = None

    @property
    def has_target(self) -> bool:
        return signals.TARGET.key in self.entries


def _entry(key: str, raw: object, file: str) -> MapEntry:
    where = f"[signals].{key}"
    if not isinstance(raw, dict):
        raise DataError(f"{where} must be a table {{ signal = ..., unit = ... }}", file=file)
    unknown = set(raw) - _ENTRY_FIELDS
    if unknown:
        raise DataError(
            f"{where}: unknown field(s) {sorted(unknown)}; allowed: {sorted(_ENTRY_FIELDS)}",
            file=file,
        )
    signal, unit = raw.get("signal"), raw.get("unit")
    if not isinstance(signal, str) or not signal:
        raise DataError(f"{where}: 'signal' (the logged signal's name) is missing", file=file)
    if not isinstance(unit, str):
        raise DataError(
            f"{where}: 'unit' is missing (one of: {units.known_units(key)})", file=file
        )
    if units.factor(key, unit) is None:
        other = units.quantity_of(unit)
        why = f"is a unit of {other}, not of {units.QUANTITY[key]}" if other else "is unknown"
        raise DataError(
            f"{where}: unit {unit!r} {why}; use one of: {units.known_units(key)}", file=file
        )
    sign = raw.get("sign", 1)
    if sign not in (1, -1) or isinstance(sign, bool):
        raise DataError(f"{where}: sign must be 1 or -1, got {sign!r}", file=file)
    message, channel = raw.get("message"), raw.get("channel")
    if message is not None and not isinstance(message, str):
        raise DataError(f"{where}: 'message' must be a string", file=file)
    if channel is not None and (not isinstance(channel, int) or isinstance(channel, bool)):
        raise DataError(f"{where}: 'channel' must be an integer bus number", file=file)
    file_ = raw.get("file")
    if file_ is not None and (not isinstance(file_, str) or not file_):
        raise DataError(f"{where}: 'file' must be a file name", file=file)
    return MapEntry(key, signal, unit, int(sign), message, channel, file_)


def channel_map_from_dict(data: dict, *, file: str | None = None) -> ChannelMap:
    """Check a parsed map (the TOML's tables) and build a :class:`ChannelMap`."""
    where = file or "channel map"
    table = data.get("signals")
    if not isinstance(table, dict):
        raise DataError("the map has no [signals] table", file=where)
    unknown = [k for k in table if k not in MAP_KEYS]
    if unknown:
        raise DataError(
            f"[signals] has unknown key(s) {unknown}; the schema's keys are {list(MAP_KEYS)}",
            file=where,
        )
    missing = [k for k in signals.INPUT_KEYS if k not in table]
    if missing:
        raise DataError(
            f"[signals] lacks the input(s) {missing}: every input needs a logged signal",
            file=where,
        )
    entries = {k: _entry(k, table[k], where) for k in MAP_KEYS if k in table}
    sync = data.get("sync", {})
    if not isinstance(sync, dict) or set(sync) - {"rate_hz", "max_age_s"}:
        raise DataError("[sync] may hold only rate_hz and max_age_s", file=where)
    rate, age = sync.get("rate_hz", DEFAULT_RATE_HZ), sync.get("max_age_s", DEFAULT_MAX_AGE_S)
    for name, value in (("rate_hz", rate), ("max_age_s", age)):
        if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
            raise DataError(f"[sync].{name} must be a positive number, got {value!r}", file=where)
    return ChannelMap(entries, float(rate), float(age), source=file)


def read_channel_map(path: str | os.PathLike) -> ChannelMap:
    """Read and check a TOML channel map; every problem is a DataError naming the entry."""
    path = Path(path)
    if not path.is_file():
        raise DataError("channel map does not exist", file=str(path))
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"not a valid TOML channel map: {exc}", file=str(path)) from exc
    return channel_map_from_dict(data, file=str(path))


def as_channel_map(channel_map: ChannelMap | dict | str | os.PathLike) -> ChannelMap:
    """A :class:`ChannelMap` from a map, a parsed dict or a TOML path."""
    if isinstance(channel_map, ChannelMap):
        return channel_map
    if isinstance(channel_map, dict):
        return channel_map_from_dict(channel_map)
    return read_channel_map(channel_map)


def _toml_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def entry_toml(entry: MapEntry) -> str:
    """One ``key = { ... }`` line of a map."""
    parts = [f"signal = {_toml_string(entry.signal)}", f"unit = {_toml_string(entry.unit)}",
             f"sign = {entry.sign}"]  # fmt: skip
    if entry.message is not None:
        parts.append(f"message = {_toml_string(entry.message)}")
    if entry.channel is not None:
        parts.append(f"channel = {entry.channel}")
    if entry.file is not None:
        parts.append(f"file = {_toml_string(entry.file)}")
    return f"{entry.key} = {{ {', '.join(parts)} }}"


def channel_map_toml(channel_map: ChannelMap, comments: dict[str, str] | None = None) -> str:
    """The TOML text of a map (``comments`` per key are appended to its line)."""
    comments = comments or {}
    lines = ["[signals]"]
    for key in MAP_KEYS:
        if key in channel_map.entries:
            note = f"  # {comments[key]}" if key in comments else ""
            lines.append(entry_toml(channel_map.entries[key]) + note)
    lines += ["", "[sync]", f"rate_hz = {channel_map.rate_hz!r}",
              f"max_age_s = {channel_map.max_age_s!r}", ""]  # fmt: skip
    return "\n".join(lines)
