"""Sensor synchronisation and the Correvit lever arm (paper, "Sensor Synchronization", Eq. 16).

Temporal: every stream is resampled onto the timestamps of the slowest stream (the 50 Hz
onboard CAN data) by taking, for each reference time ``t_ref``, the **closest preceding**
sample of the faster stream, i.e. the last sample with ``time <= t_ref``. A future sample
is never used, so the synchronised data is causal, as a real-time sensor would see it.

Spatial (Eq. 16): the Correvit measures the velocity at its point of installation (PoI).
For a rigid body, the velocity of a point B follows from that of a point A as
``v_B = v_A + omega x r_AB`` with ``r_AB = p_B - p_A``. Here A = PoI, B = CoG, so

    v_CoG = v_PoI + omega x r,   r = p_CoG - p_PoI   (the vector FROM the PoI TO the CoG),

all in the vehicle body frame (ISO 8855: x forward, y left, z up; omega in rad/s). For a
Correvit mounted 1.5 m ahead of the CoG, ``r = (-1.5, 0, 0)``. Then
``beta_CoG = atan2(v_CoG_y, v_CoG_x)``; the paper's ``atan(v_y / v_x)`` for ``v_x > 0``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Literal

import numpy as np

from uahl.errors import ConfigError, DataError


def preceding_indices(reference_time: np.ndarray, stream_time: np.ndarray) -> np.ndarray:
    """Index of the last stream sample with ``stream_time <= t`` for each reference t.

    -1 where the stream has no sample yet. ``stream_time`` must be strictly increasing.
    """
    stream_time = np.asarray(stream_time, dtype=np.float64)
    reference_time = np.asarray(reference_time, dtype=np.float64)
    if stream_time.ndim != 1 or stream_time.size == 0:
        raise DataError("stream time must be a non-empty 1-D array")
    steps = np.diff(stream_time)
    if np.any(~np.isfinite(stream_time)) or np.any(steps <= 0):
        bad = int(np.flatnonzero(~(steps > 0))[0]) + 1 if np.any(~(steps > 0)) else 0
        raise DataError("stream time must be finite and strictly increasing", row=bad + 1)
    # side="right": a sample stamped exactly at t_ref counts as preceding (not future).
    return np.searchsorted(stream_time, reference_time, side="right") - 1


def sync_to_reference(
    reference_time: np.ndarray,
    streams: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    before_first: Literal["error", "nan"] = "error",
    max_age: float | None = None,
) -> dict[str, np.ndarray]:
    """Resample each ``name: (time, values)`` stream onto ``reference_time`` (Eq.-16 text).

    ``values`` has the stream's samples on axis 0 (shape ``(M,)`` or ``(M, k)``). Reference
    times before a stream's first sample (and, with ``max_age``, times whose preceding
    sample is older than ``max_age`` seconds — a stalled stream) are a DataError naming the
    stream and the 1-based reference row (``before_first="error"``, the default), or NaN
    (``"nan"``; the result is then float and ``np.isnan`` is the mask: trim such rows).
    """
    if before_first not in ("error", "nan"):
        raise ConfigError(f"before_first must be 'error' or 'nan', got {before_first!r}")
    reference_time = np.asarray(reference_time, dtype=np.float64)
    out: dict[str, np.ndarray] = {}
    for name, (time, values) in streams.items():
        values = np.asarray(values)
        time = np.asarray(time, dtype=np.float64)
        if values.shape[0] != time.shape[0]:
            raise DataError(
                f"stream {name!r}: {time.shape[0]} timestamps but {values.shape[0]} values"
            )
        try:
            idx = preceding_indices(reference_time, time)
        except DataError as exc:
            raise DataError(f"stream {name!r}: {exc}", row=exc.row) from None
        invalid = idx < 0
        if max_age is not None:
            age = reference_time - time[np.maximum(idx, 0)]
            invalid |= age > max_age
        if invalid.any():
            first = int(np.flatnonzero(invalid)[0])
            if before_first == "error":
                why = (
                    "before the stream's first sample"
                    if idx[first] < 0
                    else f"more than max_age={max_age} s after the stream's last sample"
                )
                raise DataError(
                    f"stream {name!r}: reference time {float(reference_time[first])!r} is {why} "
                    f"({int(invalid.sum())} such reference row(s)); trim the reference or "
                    f"use before_first='nan'",
                    column=name,
                    row=first + 1,
                )
            picked = values[np.maximum(idx, 0)].astype(np.float64)
            picked[invalid] = np.nan
            out[name] = picked
        else:
            out[name] = values[idx]
    return out


class PrecedingSampleSync:
    """One-sample-at-a-time version of :func:`sync_to_reference` for a streaming sensor.

    ``push(name, t, value)`` as messages arrive (per stream in time order, possibly ahead
    of the reference); ``sample(t_ref)`` returns, per stream, the last pushed value with
    ``t <= t_ref`` (None if there is none yet). Samples newer than ``t_ref`` are kept for
    later reference times, never returned early.
    """

    def __init__(self) -> None:
        self._pending: dict[str, deque[tuple[float, object]]] = {}
        self._current: dict[str, tuple[float, object] | None] = {}

    def push(self, name: str, t: float, value: object) -> None:
        queue = self._pending.setdefault(name, deque())
        self._current.setdefault(name, None)
        last = queue[-1][0] if queue else (self._current[name] or (-np.inf,))[0]
        if not t > last:
            raise DataError(f"stream {name!r}: time {t!r} is not after the previous {last!r}")
        queue.append((float(t), value))

    def sample(self, t_ref: float) -> dict[str, object | None]:
        result: dict[str, object | None] = {}
        for name, queue in self._pending.items():
            while queue and queue[0][0] <= t_ref:
                self._current[name] = queue.popleft()
            current = self._current[name]
            result[name] = None if current is None else current[1]
        return result


def _as_3d(v: np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.shape[-1] == 2:  # planar (x, y) -> z = 0
        v = np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)
    if v.shape[-1] != 3:
        raise DataError(f"{what} must have 2 or 3 components on the last axis, got {v.shape}")
    return v


def correvit_to_cog(v_poi: np.ndarray, omega: np.ndarray, r_poi_to_cog: np.ndarray) -> np.ndarray:
    """Eq. 16: ``v_CoG = v_PoI + omega x r`` with ``r = p_CoG - p_PoI`` (PoI -> CoG).

    ``v_poi``: (N, 3) or (N, 2) body-frame velocity at the PoI, m/s. ``omega``: (N, 3)
    body angular velocity in rad/s, or (N,) yaw rate only (``omega = (0, 0, yaw_rate)``).
    ``r_poi_to_cog``: (3,) or (2,) vector from the sensor to the CoG in the body frame, m.
    Returns (N, 3).
    """
    v_poi = _as_3d(v_poi, "v_poi")
    omega = np.asarray(omega, dtype=np.float64)
    if omega.ndim == v_poi.ndim - 1 or omega.ndim == 0:  # yaw rate only
        omega = np.stack([np.zeros_like(omega), np.zeros_like(omega), omega], axis=-1)
    omega = _as_3d(omega, "omega")
    r = _as_3d(r_poi_to_cog, "r_poi_to_cog")
    return v_poi + np.cross(omega, r)


def lever_arm(position_poi: np.ndarray, position_cog: np.ndarray) -> np.ndarray:
    """``r = p_CoG - p_PoI``, the lever arm :func:`correvit_to_cog` expects."""
    return _as_3d(position_cog, "position_cog") - _as_3d(position_poi, "position_poi")


def sideslip_from_velocity(v: np.ndarray, *, min_speed: float = 0.0) -> np.ndarray:
    """Eq. 16: ``beta = atan2(v_y, v_x)`` over the last axis; NaN where |v_xy| < min_speed.

    atan2 equals the paper's atan(v_y / v_x) when driving forward and stays defined at
    v_x = 0. Near standstill the angle is meaningless; ``min_speed`` marks it as NaN.
    """
    v = np.asarray(v, dtype=np.float64)
    beta = np.arctan2(v[..., 1], v[..., 0])
    if min_speed > 0:
        beta = np.where(np.hypot(v[..., 0], v[..., 1]) < min_speed, np.nan, beta)
    return beta
