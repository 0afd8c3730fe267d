"""Decode many CAN frames of one DBC message at once (numpy), cantools as the reference.

A message without multiplexing and with integer signals of a classic CAN frame (up to 8
bytes) is decoded for all frames together: the payloads as one 64-bit integer per frame
(little-endian for Intel signals, big-endian for Motorola ones), then per signal a shift,
a mask, the two's complement and the DBC's ``raw * scale + offset``. Everything else
(multiplexed or float signals, CAN FD payloads) goes frame by frame through cantools'
``Message.decode``. A test compares both on random payloads and layouts.
"""

from __future__ import annotations

import numpy as np

from uahl.errors import DataError


def vectorisable(message) -> bool:
    return (
        message.length <= 8
        and not message.is_multiplexed()
        and all(not s.is_float and s.length <= 64 for s in message.signals)
    )


def _bits(words: np.ndarray, shift: int, length: int) -> np.ndarray:
    mask = np.uint64((1 << length) - 1)
    return (words >> np.uint64(shift)) & mask


def raw_values(signal, payload8: np.ndarray) -> np.ndarray:
    """Raw (unscaled) integer values of ``signal`` for an ``(n, 8)`` uint8 payload array."""
    if signal.byte_order == "little_endian":
        words = payload8.view("<u8")[:, 0]
        raw = _bits(words, signal.start, signal.length)
    else:  # Motorola: start is the MSB in DBC numbering (bit 7 of byte 0 = the top bit)
        words = payload8.view(">u8")[:, 0]
        top = (signal.start // 8) * 8 + (7 - signal.start % 8)
        raw = _bits(words, 64 - top - signal.length, signal.length)
    if not signal.is_signed:
        return raw.astype(np.float64)
    # Sign extension: the sign bit to the top, then an arithmetic shift back.
    spare = np.uint64(64 - signal.length)
    value = (raw << spare).view(np.int64) >> spare.astype(np.int64)
    return value.astype(np.float64)


def decode_frames(message, times: np.ndarray, payload: np.ndarray, dlc: np.ndarray,
                  file: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """Signal name -> (times, physical values) of every frame of ``message``."""
    short = np.flatnonzero(dlc < message.length)
    if short.size:
        i = int(short[0])
        raise DataError(
            f"frame of message {message.name} (0x{message.frame_id:X}) at t = {times[i]:.6f} "
            f"does not decode: {int(dlc[i])} data bytes, the DBC says {message.length} "
            f"({short.size} such frame(s))",
            file=file,
        )
    if vectorisable(message):
        p8 = np.zeros((payload.shape[0], 8), dtype=np.uint8)
        width = min(payload.shape[1], 8)
        p8[:, :width] = payload[:, :width]
        return {s.name: (times, raw_values(s, p8) * s.scale + s.offset)
                for s in message.signals}  # fmt: skip
    return _decode_each(message, times, payload, dlc, file)


def _decode_each(message, times, payload, dlc, file):
    out: dict[str, tuple[list[float], list[float]]] = {}
    for t, row, n in zip(times, payload, dlc, strict=True):
        try:
            decoded = message.decode(bytes(row[:n]), decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises several types
            raise DataError(
                f"frame of message {message.name} (0x{message.frame_id:X}) at t = {t:.6f} "
                f"does not decode: {exc}",
                file=file,
            ) from exc
        for name, value in decoded.items():
            ts, vs = out.setdefault(name, ([], []))
            ts.append(float(t))
            vs.append(float(value))
    return {k: (np.asarray(ts), np.asarray(vs)) for k, (ts, vs) in out.items()}
