"""How far to trust the ML component on a car it was not trained on, without β.

A sensor moved to another car (``uahl fit DATA --init SENSOR``, step (b) of
docs/transfer.md) re-identifies its physics on the target car's onboard signals, but
its ML model and fusions stay the source car's. The ML model's own δ_ml is an
aleatoric spread learnt on the source car: on the Golf and the Sprinter the Smart's
model errs by 2.3–2.5° while δ_ml stays as small as on the Smart, so every fusion keeps
trusting it.

What the onboard signals do tell, with no reference sensor, is how much the ML model
and the re-identified VMM-2 disagree. For independent errors
E[(β_ml − β_vm2)²] = E[e_ml²] + E[e_vm2²]; on the source car this mean square D_s,g is
measured on D_f per Table 2 condition g at fit time (the manifest's
``fusion_data.ml_vmm2_disagreement``). On the target car the same mean square D_t,g is
measured on its onboard data, and

    s = max(1, Σ_g n_t,g · D_t,g / Σ_g n_t,g · D_s,g)

compares the two over the target's own condition mix (n_t,g its rows per condition;
conditions the source saw fewer than ``MIN_ROWS`` times are left out). The excess is
put on the ML model, the part that was not re-identified: its variance is scaled by s
(``SensorBundle.ml_variance_scale``; δ_ml = min(s·variance, 1 deg²)) before every fusion,
in the batch path and the streaming sensor alike. s ≥ 1: the check can only lower the
trust in the ML model, never raise it above what the source car measured.

**Online, on every drive.** The same comparison also runs causally while the sensor
drives, on the car it was fitted on too (:class:`OnlineTrust`, :func:`causal_scale`),
per Table 2 condition g. What it estimates is the ML model's own error: if its mean
square error grows from M_g (measured on D_f with the reference β) by x while VMM-2's
stays, the mean square gap grows from D_g by the same x, so the ML variance is scaled by
1 + x / M_g. At sample t of a recording, over the samples so far of the condition g of
sample t that count (both estimates finite, the speedometer at least ``MIN_SPEED``, the
condition in the reference; in the streaming sensor also no input fault),

    s_t = max(1, 1 + Σ ((β_ml − β_vm2)² − D_g)·Δt / (M_g · (Σ Δt + T₀)))

with Δt the time a counted sample stands for (the stride over the sample rate). The prior
T₀ (``prior_s`` seconds, default 2 s) is T₀ seconds at exactly the reference, so s starts
at 1 and follows the drive's own excess after a few seconds in that condition. A sample in
a condition the reference lacks (or with no a_y) takes the largest of the conditions'
current scales. The sensor uses max(s, s_t) on the ML variance.

Why per condition and over M_g: the ML model and VMM-2 err together on the simulator
(their errors correlate at 0.84 on the demo's test scenarios), so the gap D_g is not the
sum of their variances, and a ratio of gaps (s = G/D) under-states how much worse the
model got where its own error is much smaller than the gap (above 20 km/h, M_g is half of
D_g). And a drive's excess gap sits in some conditions, not others: on the real
ReV-StED sample the ML model is 2.4 times VMM-2's error above 20 km/h and level with it
below (docs/sensor.md, "Online ML trust"). A reference written without M_g (a sensor
saved before it existed) uses M_g = D_g, the ratio per condition.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uahl.errors import DataError
from uahl.metrics import table2_condition

MIN_ROWS = 200
"""Rows of a condition the source must have for it to enter the ratio."""
N_CONDITIONS = 4
PRIOR_S = 2.0
"""Seconds of the source's own disagreement the online ratio starts from (T₀)."""
MIN_SPEED = 0.5
"""m/s below which a sample does not count online: at standstill both estimates are
about 0 and say nothing about the model (the sensor's standstill speed)."""


def disagreement_by_condition(columns: Mapping[str, np.ndarray],
                              truth: np.ndarray | None = None) -> dict[str, list]:  # fmt: skip
    """Mean (β_ml − β_vm2)² (rad²) and rows per Table 2 condition, over the rows where
    both estimates exist. ``columns``: arrays ``beta_ml``, ``beta_vm2``, ``speed`` and
    ``lat_acc`` (m/s, m/s²). With the reference ``truth`` (rad), also the ML model's mean
    square error over the same rows (``ml_mean_square_rad2``)."""
    beta_ml = np.asarray(columns["beta_ml"], float).reshape(-1)
    beta_vm2 = np.asarray(columns["beta_vm2"], float).reshape(-1)
    X = np.column_stack([np.asarray(columns["speed"], float).reshape(-1),
                         np.abs(np.asarray(columns["lat_acc"], float).reshape(-1))])  # fmt: skip
    ok = np.isfinite(beta_ml) & np.isfinite(beta_vm2) & np.all(np.isfinite(X), axis=1)
    groups = table2_condition(X[ok, 0], X[ok, 1])
    d2 = (beta_ml[ok] - beta_vm2[ok]) ** 2
    rows = [int(np.sum(groups == g)) for g in range(N_CONDITIONS)]
    out: dict[str, list] = {"mean_square_rad2": _means(d2, groups, rows), "rows": rows}
    if truth is not None:
        e2 = (beta_ml[ok] - np.asarray(truth, float).reshape(-1)[ok]) ** 2
        out["ml_mean_square_rad2"] = _means(e2, groups, rows)
    return out


def _means(values: np.ndarray, groups: np.ndarray, rows: list[int]) -> list:
    return [float(np.mean(values[groups == g])) if rows[g] else None
            for g in range(N_CONDITIONS)]  # fmt: skip


def pooled(stats: Sequence[Mapping[str, list]]) -> dict[str, list]:
    """Several sets' statistics as one (row-weighted)."""
    rows = [sum(s["rows"][g] for s in stats) for g in range(N_CONDITIONS)]
    keys = ["mean_square_rad2"]
    if all("ml_mean_square_rad2" in s for s in stats):
        keys.append("ml_mean_square_rad2")
    out: dict[str, list] = {"rows": rows}
    for key in keys:
        out[key] = [sum(s["rows"][g] * s[key][g] for s in stats if s["rows"][g]) / rows[g]
                    if rows[g] else None for g in range(N_CONDITIONS)]  # fmt: skip
    return out


def variance_scale(source: Mapping[str, list], target: Mapping[str, list]) -> dict:
    """s (module docstring) and the parts it came from: ``scale``, ``ratio`` (before the
    max with 1), ``conditions`` used."""
    used = [g for g in range(N_CONDITIONS)
            if source["rows"][g] >= MIN_ROWS and target["rows"][g] > 0]  # fmt: skip
    if not used:
        return {"scale": 1.0, "ratio": None, "conditions": []}
    num = sum(target["rows"][g] * target["mean_square_rad2"][g] for g in used)
    den = sum(target["rows"][g] * source["mean_square_rad2"][g] for g in used)
    ratio = float(num / den) if den > 0 else float("inf")
    return {"scale": max(1.0, ratio), "ratio": ratio, "conditions": [g + 1 for g in used]}


# ------------------------------------------------------------------ online, per drive

@dataclass(frozen=True)
class OnlineReference:
    """What the online scale compares with, per Table 2 condition: the source's mean square
    ML/VMM-2 gap D_g and the ML model's mean square error M_g (rad²; NaN for a condition
    with fewer than ``MIN_ROWS`` rows), and the prior T₀ in seconds."""

    mean_square: tuple[float, ...]
    ml_mean_square: tuple[float, ...]
    prior_s: float = PRIOR_S

    @classmethod
    def from_stats(cls, stats: Mapping[str, list], prior_s: float = PRIOR_S,
                   *, what: str = "ML/VMM-2 disagreement") -> OnlineReference:  # fmt: skip
        """From :func:`disagreement_by_condition` / :func:`pooled` statistics; without
        ``ml_mean_square_rad2``, M_g = D_g (module docstring)."""
        rows, ms = list(stats.get("rows", [])), list(stats.get("mean_square_rad2", []))
        ml = list(stats.get("ml_mean_square_rad2", ms))
        if not len(rows) == len(ms) == len(ml) == N_CONDITIONS:
            raise DataError(f"{what}: needs {N_CONDITIONS} conditions of rows, "
                            f"mean_square_rad2 and ml_mean_square_rad2, got {len(rows)}, "
                            f"{len(ms)} and {len(ml)}")  # fmt: skip
        used = [g for g in range(N_CONDITIONS)
                if rows[g] >= MIN_ROWS and _positive(ms[g]) and _positive(ml[g])]  # fmt: skip
        if not used:
            raise DataError(f"{what}: no condition has {MIN_ROWS} rows and positive means")
        if not (math.isfinite(prior_s) and prior_s > 0):
            raise DataError(f"{what}: prior_s must be a positive number of seconds, "
                            f"got {prior_s!r}")  # fmt: skip
        return cls(_on(ms, used), _on(ml, used), float(prior_s))

    @property
    def used(self) -> tuple[int, ...]:
        """The 0-based conditions the scale is computed in."""
        return tuple(g for g in range(N_CONDITIONS) if not math.isnan(self.mean_square[g]))


def _positive(value: Any) -> bool:
    return value is not None and math.isfinite(value) and value > 0


def _on(values: Sequence, used: Sequence[int]) -> tuple[float, ...]:
    return tuple(float(values[g]) if g in used else math.nan for g in range(N_CONDITIONS))


def _scale(excess: float, seconds: float, ml_mean_square: float, prior_s: float) -> float:
    """s of one condition from its sums (module docstring). :func:`causal_scale` computes
    the same expression elementwise, so that the stream and the batch agree to the bit."""
    return max(1.0, 1.0 + excess / (ml_mean_square * (seconds + prior_s)))


class OnlineTrust:
    """s_t of the module docstring, one sample at a time (the streaming sensor)."""

    def __init__(self, reference: OnlineReference) -> None:
        self.reference = reference
        self.reset()

    def reset(self) -> None:
        """A new drive: every condition's sums back to the prior, s = 1."""
        self.excess = [0.0] * N_CONDITIONS  # Σ ((β_ml − β_vm2)² − D_g)·Δt
        self.seconds = [0.0] * N_CONDITIONS  # Σ Δt
        self.scales = [1.0] * N_CONDITIONS
        self.scale = 1.0
        """The last value returned (what a tick that does not count carries)."""

    def update(self, beta_ml: float, beta_vm2: float, speed: float, lat_acc: float,
               dt: float) -> float:  # fmt: skip
        """Count one sample (if it counts) and return s_t for its condition."""
        ref = self.reference
        g = (table2_condition(float(speed), float(abs(lat_acc)))
             if math.isfinite(speed) and math.isfinite(lat_acc) else None)  # fmt: skip
        if g is None or math.isnan(ref.mean_square[g]):
            self.scale = max(self.scales[u] for u in ref.used)
            return self.scale
        if math.isfinite(beta_ml) and math.isfinite(beta_vm2) and speed >= MIN_SPEED:
            # Sequential sums in float64, as np.cumsum adds: batch and stream agree to the bit.
            gap = beta_ml - beta_vm2
            self.excess[g] += (gap * gap - ref.mean_square[g]) * dt
            self.seconds[g] += dt
            self.scales[g] = _scale(self.excess[g], self.seconds[g], ref.ml_mean_square[g],
                                    ref.prior_s)  # fmt: skip
        self.scale = self.scales[g]
        return self.scale


def causal_scale(reference: OnlineReference, beta_ml: np.ndarray, beta_vm2: np.ndarray,
                 speed: np.ndarray, lat_acc: np.ndarray, row_dt: float) -> np.ndarray:  # fmt: skip
    """s_t at every sample of one recording (:class:`OnlineTrust` over its samples in
    order). ``row_dt``: the seconds one evaluated sample stands for (stride / sample
    rate)."""
    beta_ml, beta_vm2 = np.asarray(beta_ml, float), np.asarray(beta_vm2, float)
    speed, lat_acc = np.asarray(speed, float), np.asarray(lat_acc, float)
    known = np.isfinite(speed) & np.isfinite(lat_acc)
    cond = np.full(beta_ml.shape, -1)
    cond[known] = table2_condition(speed[known], np.abs(lat_acc[known]))
    used = list(reference.used)
    cond[~np.isin(cond, used)] = -1
    with np.errstate(invalid="ignore"):
        counts = (cond >= 0) & np.isfinite(beta_ml) & np.isfinite(beta_vm2) & (speed >= MIN_SPEED)
    gap = beta_ml - beta_vm2
    per_condition = np.ones((len(used), beta_ml.size))
    for i, g in enumerate(used):
        mine = counts & (cond == g)
        # np.cumsum adds in order, as OnlineTrust does; adding 0.0 leaves a sum unchanged.
        excess = np.cumsum(np.where(mine, (gap * gap - reference.mean_square[g]) * row_dt, 0.0))
        seconds = np.cumsum(np.where(mine, row_dt, 0.0))
        per_condition[i] = np.maximum(1.0, 1.0 + excess / (
            reference.ml_mean_square[g] * (seconds + reference.prior_s)))
    out = per_condition.max(axis=0)  # no condition or a thin one: the largest
    for i, g in enumerate(used):
        out[cond == g] = per_condition[i, cond == g]
    return out
