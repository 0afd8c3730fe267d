"""Correcting a stated clock offset of one channel (``--shift CHANNEL=SECONDS``).

When :mod:`uahl.data.timing_checks` names a lag (a channel on a bus whose clock runs a
few tenths of a second late), the user who knows the offset states it and the channel is
moved back onto the common time axis: its value at time t becomes the one it logged at
t + SECONDS (linear interpolation; the ends hold the first and last values; a time next to a
missing value stays missing). A positive
SECONDS corrects a channel that comes late. The reference β (``sideslip``) may be
shifted the same way before scoring.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from uahl import signals
from uahl.data.recording import Recording
from uahl.errors import ConfigError

MAX_SHIFT_S = 5.0
"""Largest offset accepted (a larger one is no clock offset but another recording)."""


def parse_shift(text: str) -> tuple[str, float]:
    """``"yaw_rate=0.3"`` → ``("yaw_rate", 0.3)``; a one-line ConfigError otherwise."""
    key, _, value = text.partition("=")
    key = key.strip()
    known = (*signals.INPUT_KEYS, signals.TARGET.key)
    if key not in known:
        raise ConfigError(f"--shift {text!r}: the channel must be one of {', '.join(known)}")
    try:
        seconds = float(value)
    except ValueError:
        raise ConfigError(f"--shift {text!r}: give CHANNEL=SECONDS, e.g. yaw_rate=0.3") from None
    if not abs(seconds) <= MAX_SHIFT_S:
        raise ConfigError(f"--shift {text!r}: at most {MAX_SHIFT_S:g} s either way")
    return key, seconds


def _moved(time: np.ndarray, values: np.ndarray, seconds: float) -> np.ndarray:
    """``values`` read ``seconds`` later; a time that falls next to a missing (NaN) value
    stays missing (a reference dropout is not interpolated over)."""
    ok = np.isfinite(time) & np.isfinite(values)
    out = np.full(values.shape, np.nan)
    if ok.sum() >= 2:
        at = np.isfinite(time)
        out[at] = np.interp(time[at] + seconds, time[ok], values[ok])
        if not ok[at].all():
            t, missing = time[at], ~ok[at]
            eps = 1e-3 * float(np.median(np.diff(t))) if t.size > 1 else 0.0  # round-off
            after = np.clip(np.searchsorted(t, t + seconds - eps), 0, t.size - 1)
            before = np.clip(after - 1, 0, t.size - 1)
            hole = missing[after] | (missing[before] & (t[after] > t + seconds + eps))
            out[np.flatnonzero(at)[hole]] = np.nan
    return out


def shift_channels(rec: Recording, shifts: Mapping[str, float]) -> Recording:
    """``rec`` with each named channel read ``seconds`` later (see the module docstring)."""
    if not shifts:
        return rec
    inputs = rec.inputs.copy()
    target = None if rec.target is None else rec.target.copy()
    for key, seconds in shifts.items():
        if key == signals.TARGET.key:
            if target is None:
                raise ConfigError("--shift sideslip=...: the recording has no reference β")
            target = _moved(rec.time, target, seconds)
        else:
            j = signals.IDX[key]
            inputs[:, j] = _moved(rec.time, inputs[:, j], seconds)
    note = ", ".join(f"{k} read {s:+g} s later" for k, s in shifts.items())
    return replace(rec, inputs=inputs, target=target,
                   notes=(*rec.notes, f"clock offset corrected: {note}"))  # fmt: skip
