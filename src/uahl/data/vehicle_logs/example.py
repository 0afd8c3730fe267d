"""An example car's logs, written from a recording: a DBC, an MDF4 file, BLF and ASC logs.

The logs look like a test vehicle's: each signal travels in its CAN message at the
message's own rate (steering and the reference β at 100 Hz, the rest at 50 Hz), quantised
by the DBC's scaling, each frame stamped with a random transmission delay (CAN timing
jitter, below half a grid period), yaw rate logged positive clockwise (the map's
``sign = -1`` undoes it) and brake pressure in bar. The MDF4 file holds the same decoded
signals, one channel group per message, as a logger that decodes on board writes them.
``bus_off`` drops every frame in a time window (a bus-off), after one error frame.

``python -m uahl.data.vehicle_logs.example OUT_DIR`` (or ``uahl data log-example OUT_DIR``)
writes ``car.dbc``, ``car.toml``, ``drive.mf4``, ``drive.blf``, ``drive.asc`` and
``drive.can.mf4`` (the raw frames as MDF4 bus logging).
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from uahl import signals
from uahl.atomic import atomic_path
from uahl.data.recording import Recording
from uahl.data.vehicle_logs._extra import require
from uahl.data.vehicle_logs.channel_map import channel_map_from_dict, channel_map_toml
from uahl.data.vehicle_logs.units import factor
from uahl.errors import DataError

JITTER_S = 0.003
"""Largest transmission delay of a frame; the grid rows sit 5 ms after the nominal times."""
GRID_PHASE_S = 0.005


@dataclass(frozen=True)
class ExampleSignal:
    key: str
    name: str
    unit: str
    sign: int
    scale: float
    signed: bool = True
    bits: int = 16


@dataclass(frozen=True)
class ExampleMessage:
    name: str
    frame_id: int
    rate_hz: float
    signals: tuple[ExampleSignal, ...]


MESSAGES: tuple[ExampleMessage, ...] = (
    ExampleMessage("KOMBI_01", 0x320, 50.0, (
        ExampleSignal("speedometer", "KBI_Tachogeschwindigkeit", "km/h", 1, 0.01),)),
    ExampleMessage("LWI_01", 0x086, 100.0, (
        ExampleSignal("steering_wheel_angle", "LWI_Lenkradwinkel", "deg", 1, 0.1),)),
    ExampleMessage("ESP_21", 0x101, 50.0, (
        ExampleSignal("yaw_rate", "ESP_Gierrate", "deg/s", -1, 0.01),
        ExampleSignal("lateral_acceleration", "ESP_Querbeschleunigung", "m/s^2", 1, 0.001))),
    ExampleMessage("ESP_05", 0x106, 50.0, (
        ExampleSignal("brake_pressure", "ESP_Bremsdruck", "bar", 1, 0.01),)),
    ExampleMessage("ESP_10", 0x116, 50.0, (
        ExampleSignal("wheel_speed_fl", "ESP_VL_Radgeschw", "km/h", 1, 0.01),
        ExampleSignal("wheel_speed_fr", "ESP_VR_Radgeschw", "km/h", 1, 0.01),
        ExampleSignal("wheel_speed_rl", "ESP_HL_Radgeschw", "km/h", 1, 0.01),
        ExampleSignal("wheel_speed_rr", "ESP_HR_Radgeschw", "km/h", 1, 0.01))),
    ExampleMessage("CORREVIT_01", 0x600, 100.0, (
        ExampleSignal("sideslip", "Correvit_Schwimmwinkel", "deg", 1, 0.001, bits=32),)),
)  # fmt: skip
SIGNALS = {s.key: s for m in MESSAGES for s in m.signals}


def resolution_si(key: str) -> float:
    """One DBC step of channel ``key`` in package units (the round trip's tolerance)."""
    s = SIGNALS[key]
    return s.scale * factor(key, s.unit)


def example_map() -> dict:
    """The channel map of the example car (dict form of ``car.toml``)."""
    return {"signals": {s.key: {"signal": s.name, "unit": s.unit, "sign": s.sign}
                        for s in SIGNALS.values()}}  # fmt: skip


def example_dbc():
    """The example car's DBC as a cantools database."""
    cantools = require("cantools", "writing a DBC")
    from cantools.database.conversion import BaseConversion

    messages = []
    for m in MESSAGES:
        sigs = [
            cantools.database.can.Signal(
                name=s.name, start=16 * i, length=s.bits, byte_order="little_endian",
                is_signed=s.signed, unit=s.unit,
                conversion=BaseConversion.factory(scale=s.scale, offset=0.0),
            )
            for i, s in enumerate(m.signals)
        ]  # fmt: skip
        messages.append(cantools.database.can.Message(
            frame_id=m.frame_id, name=m.name, length=8, signals=sigs,
            cycle_time=round(1000 / m.rate_hz)))  # fmt: skip
    return cantools.database.Database(messages=messages)


def _message_values(rec: Recording, m: ExampleMessage) -> tuple[np.ndarray, np.ndarray]:
    """Nominal send times (relative to the first row) and the logged physical values.

    A 100 Hz message sends the 50 Hz rows and, between them, the linear interpolation."""
    t = rec.time - rec.time[0]
    cols = [rec.channel(s.key) / factor(s.key, s.unit) * s.sign for s in m.signals]
    values = np.column_stack(cols)
    per_row = round(m.rate_hz / signals.SAMPLE_RATE_HZ)
    if per_row <= 1:
        return t, values
    fine_t = (t[:, None] + np.arange(per_row) / m.rate_hz).ravel()[: (len(t) - 1) * per_row + 1]
    fine = np.column_stack([np.interp(fine_t, t, c) for c in values.T])
    return fine_t, fine


def _frames(rec: Recording, db, rng: np.random.Generator, bus_off: tuple[float, float] | None):
    """(timestamp, frame id, payload, physical values) of every frame, in time order."""
    out = []
    for m in MESSAGES:
        t, values = _message_values(rec, m)
        dbc_msg = db.get_message_by_name(m.name)
        stamps = t + rng.uniform(0.0, JITTER_S, size=t.size)
        for ts, row in zip(stamps, values, strict=True):
            if bus_off is not None and bus_off[0] <= ts < bus_off[0] + bus_off[1]:
                continue
            phys = {s.name: float(v) for s, v in zip(m.signals, row, strict=True)}
            try:
                payload = dbc_msg.encode(phys, scaling=True, strict=True)
            except Exception as exc:  # cantools' EncodeError: a value outside the DBC range
                raise DataError(f"{rec.source or rec.name}: message {m.name} at t = {ts:.3f} s "
                                f"cannot carry {phys}: {exc}") from exc  # fmt: skip
            out.append((float(ts), m.frame_id, payload, dbc_msg.decode(payload)))
    out.sort(key=lambda f: f[0])
    return out


def _t0(rec: Recording) -> float:
    """Log start: a 50 Hz raster time minus the grid phase, near the recording's own start."""
    return math.ceil(rec.time[0] * signals.SAMPLE_RATE_HZ) / signals.SAMPLE_RATE_HZ - GRID_PHASE_S


def write_can_log(path: Path, frames, t0: float, *, error_at: float | None = None) -> Path:
    """BLF, ASC or (``.mf4``) MDF4 bus logging of the frames, by suffix."""
    can = require("can", "writing CAN logs")
    suffix = path.suffix.lower()
    writers = {".blf": can.BLFWriter, ".asc": can.ASCWriter, ".mf4": can.MF4Writer}
    with atomic_path(path) as tmp:
        tmp_named = tmp.with_suffix(suffix)
        writer = writers[suffix](str(tmp_named))
        with writer:
            for ts, fid, payload, _ in frames:
                if error_at is not None and ts >= error_at:
                    writer.on_message_received(can.Message(timestamp=t0 + error_at,
                                                           is_error_frame=True, channel=0))
                    error_at = None
                writer.on_message_received(can.Message(timestamp=t0 + ts, arbitration_id=fid,
                                                       data=payload, is_extended_id=False,
                                                       channel=0))  # fmt: skip
        os.replace(tmp_named, tmp)
    return path


def write_mdf(path: Path, frames, t0: float) -> Path:
    asammdf = require("asammdf", "writing MDF4 files")
    mdf = asammdf.MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(t0, tz=UTC)
    t0 = mdf.header.start_time.timestamp()  # the header keeps microseconds
    for m in MESSAGES:
        mine = [f for f in frames if f[1] == m.frame_id]
        stamps = np.array([f[0] for f in mine])
        sigs = [asammdf.Signal(np.array([f[3][s.name] for f in mine], dtype=np.float64),
                               stamps, name=s.name, unit=s.unit) for s in m.signals]  # fmt: skip
        mdf.append(sigs, acq_name=m.name, comment=f"CAN message {m.name}")
    with atomic_path(path) as tmp:
        out = mdf.save(tmp.with_suffix(".mf4"), overwrite=True)
        os.replace(out, tmp)
    mdf.close()
    return path


def write_example_logs(
    recording: Recording,
    out_dir: str | os.PathLike,
    *,
    seed: int = 0,
    bus_off: tuple[float, float] | None = None,
    stem: str = "drive",
    formats: tuple[str, ...] = ("mf4", "blf", "asc", "can.mf4"),
) -> dict[str, Path]:
    """Write ``car.dbc``, ``car.toml`` and ``{stem}.mf4/.blf/.asc/.can.mf4`` of ``recording``
    (``.can.mf4``: the raw CAN frames as MDF4 bus logging, decoded with the DBC).

    ``bus_off = (start, duration)`` in s after the recording's start drops every frame in
    that window (after one error frame). Returns the written paths by suffix/name.
    """
    cantools = require("cantools", "writing a DBC")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    db = example_dbc()
    frames = _frames(recording, db, rng, bus_off)
    t0 = _t0(recording)
    paths = {"dbc": out / "car.dbc", "map": out / "car.toml"}
    with atomic_path(paths["dbc"]) as tmp:
        cantools.database.dump_file(db, str(tmp), database_format="dbc")
    with atomic_path(paths["map"]) as tmp:
        tmp.write_text("# Channel map of the example car (uahl docs/vehicle-logs.md)\n"
                       + channel_map_toml(channel_map_from_dict(example_map())))  # fmt: skip
    error_at = bus_off[0] if bus_off is not None else None
    for fmt in formats:
        path = out / f"{stem}.{fmt}"
        if fmt == "mf4":  # decoded signals, one channel group per message
            paths[fmt] = write_mdf(path, frames, t0)
        else:
            paths[fmt] = write_can_log(path, frames, t0, error_at=error_at)
    return paths


def example_recording(seconds: float = 30.0, seed: int = 0) -> Recording:
    """The recording the example logs carry: :func:`uahl.data.synthetic.synthetic_recording`."""
    from uahl.data.synthetic import synthetic_recording

    return synthetic_recording(int(seconds * signals.SAMPLE_RATE_HZ), name="drive", seed=seed)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m uahl.data.vehicle_logs.example OUT_DIR", file=sys.stderr)
        return 2
    for path in write_example_logs(example_recording(), argv[0]).values():
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
