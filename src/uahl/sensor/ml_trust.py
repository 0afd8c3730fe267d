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
drives, on the car it was fitted on too (:class:`OnlineTrust`, :func:`causal_scale`). At
sample t of a recording, over the samples so far that count (both estimates finite, the
speedometer at least ``MIN_SPEED``, the condition in the reference; in the streaming
sensor also no input fault),

    s_t = max(1, (Σ (β_ml − β_vm2)²·Δt + T₀·D̄_s) / (Σ D_s,g(k)·Δt + T₀·D̄_s))

with Δt the time a counted sample stands for (the stride over the sample rate), g(k)
sample k's condition and D̄_s the source's mean square over all its rows. The prior T₀
(``prior_s`` seconds, default 2 s) is the reference itself, so s starts at 1 and follows
the drive's own ratio after a few seconds of driving. The sensor uses max(s, s_t) on the
ML variance. On the real ReV-StED sample the ML model errs twice as much as on the
simulated test scenarios, and its δ_ml does not follow; s_t ends at 1.6, 2.9 and 8.5 for
the three seeds' sensors (docs/fusion.md, "Online ML trust"), while on the simulated test
scenarios its median is 1.00.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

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


def disagreement_by_condition(columns: Mapping[str, np.ndarray]) -> dict[str, list]:
    """Mean (β_ml − β_vm2)² (rad²) and rows per Table 2 condition, over the rows where
    both estimates exist. ``columns``: arrays ``beta_ml``, ``beta_vm2``, ``speed`` and
    ``lat_acc`` (m/s, m/s²)."""
    beta_ml = np.asarray(columns["beta_ml"], float).reshape(-1)
    beta_vm2 = np.asarray(columns["beta_vm2"], float).reshape(-1)
    X = np.column_stack([np.asarray(columns["speed"], float).reshape(-1),
                         np.abs(np.asarray(columns["lat_acc"], float).reshape(-1))])  # fmt: skip
    ok = np.isfinite(beta_ml) & np.isfinite(beta_vm2) & np.all(np.isfinite(X), axis=1)
    groups = table2_condition(X[ok, 0], X[ok, 1])
    d2 = (beta_ml[ok] - beta_vm2[ok]) ** 2
    rows = [int(np.sum(groups == g)) for g in range(N_CONDITIONS)]
    ms = [float(np.mean(d2[groups == g])) if rows[g] else None for g in range(N_CONDITIONS)]
    return {"mean_square_rad2": ms, "rows": rows}


def pooled(stats: Sequence[Mapping[str, list]]) -> dict[str, list]:
    """Several sets' statistics as one (row-weighted)."""
    rows = [sum(s["rows"][g] for s in stats) for g in range(N_CONDITIONS)]
    ms = []
    for g in range(N_CONDITIONS):
        total = sum(s["rows"][g] * s["mean_square_rad2"][g] for s in stats if s["rows"][g])
        ms.append(total / rows[g] if rows[g] else None)
    return {"mean_square_rad2": ms, "rows": rows}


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
    """What the online ratio compares with: the source's mean square per condition
    (rad²; NaN for a condition with fewer than ``MIN_ROWS`` rows), the row-weighted mean
    D̄_s over the used conditions, and the prior T₀ in seconds."""

    mean_square: tuple[float, ...]
    overall: float
    prior_s: float = PRIOR_S

    @classmethod
    def from_stats(cls, stats: Mapping[str, list], prior_s: float = PRIOR_S,
                   *, what: str = "ML/VMM-2 disagreement") -> OnlineReference:  # fmt: skip
        """From :func:`disagreement_by_condition` / :func:`pooled` statistics."""
        rows, ms = list(stats.get("rows", [])), list(stats.get("mean_square_rad2", []))
        if len(rows) != N_CONDITIONS or len(ms) != N_CONDITIONS:
            raise DataError(f"{what}: needs {N_CONDITIONS} conditions of rows and "
                            f"mean_square_rad2, got {len(rows)} and {len(ms)}")  # fmt: skip
        used = [g for g in range(N_CONDITIONS)
                if rows[g] >= MIN_ROWS and ms[g] is not None and math.isfinite(ms[g])
                and ms[g] > 0]  # fmt: skip
        if not used:
            raise DataError(f"{what}: no condition has {MIN_ROWS} rows and a positive mean")
        if not (math.isfinite(prior_s) and prior_s > 0):
            raise DataError(f"{what}: prior_s must be a positive number of seconds, "
                            f"got {prior_s!r}")  # fmt: skip
        mean_square = tuple(float(ms[g]) if g in used else math.nan for g in range(N_CONDITIONS))
        overall = sum(rows[g] * ms[g] for g in used) / sum(rows[g] for g in used)
        return cls(mean_square, float(overall), float(prior_s))

    @property
    def prior(self) -> float:
        """T₀·D̄_s (rad²·s): the pseudo-sums both running sums start from."""
        return self.prior_s * self.overall


class OnlineTrust:
    """s_t of the module docstring, one sample at a time (the streaming sensor)."""

    def __init__(self, reference: OnlineReference) -> None:
        self.reference = reference
        self.reset()

    def reset(self) -> None:
        """A new drive: the sums back to the prior, s = 1."""
        self.disagreement = 0.0  # Σ (β_ml − β_vm2)²·Δt
        self.expected = 0.0  # Σ D_s,g·Δt
        self.scale = 1.0

    def update(self, beta_ml: float, beta_vm2: float, speed: float, lat_acc: float,
               dt: float) -> float:  # fmt: skip
        """Count one sample (if it counts) and return s_t."""
        if not (math.isfinite(beta_ml) and math.isfinite(beta_vm2) and speed >= MIN_SPEED
                and math.isfinite(lat_acc)):  # fmt: skip
            return self.scale
        ref = self.reference.mean_square[table2_condition(float(speed), float(abs(lat_acc)))]
        if math.isnan(ref):
            return self.scale
        # Sequential sums in float64, as np.cumsum adds: batch and stream agree to the bit.
        gap = beta_ml - beta_vm2
        self.disagreement += gap * gap * dt
        self.expected += ref * dt
        prior = self.reference.prior
        self.scale = max(1.0, (self.disagreement + prior) / (self.expected + prior))
        return self.scale


def causal_scale(reference: OnlineReference, beta_ml: np.ndarray, beta_vm2: np.ndarray,
                 speed: np.ndarray, lat_acc: np.ndarray, row_dt: float) -> np.ndarray:  # fmt: skip
    """s_t at every sample of one recording (:class:`OnlineTrust` over its samples in
    order; a sample that does not count carries the last value). ``row_dt``: the seconds
    one evaluated sample stands for (stride / sample rate)."""
    beta_ml, beta_vm2 = np.asarray(beta_ml, float), np.asarray(beta_vm2, float)
    speed, lat_acc = np.asarray(speed, float), np.asarray(lat_acc, float)
    with np.errstate(invalid="ignore"):
        counts = (np.isfinite(beta_ml) & np.isfinite(beta_vm2) & (speed >= MIN_SPEED)
                  & np.isfinite(lat_acc))  # fmt: skip
    ref = np.full(beta_ml.shape, math.nan)
    if counts.any():
        groups = table2_condition(speed[counts], np.abs(lat_acc[counts]))
        ref[counts] = np.asarray(reference.mean_square)[groups]
    counts &= np.isfinite(ref)
    gap = beta_ml - beta_vm2
    d2 = np.where(counts, gap * gap * row_dt, 0.0)
    expected = np.where(counts, ref * row_dt, 0.0)
    prior = reference.prior
    # np.cumsum adds in order, as OnlineTrust does; adding 0.0 leaves a sum unchanged.
    s = (np.cumsum(d2) + prior) / (np.cumsum(expected) + prior)
    return np.maximum(1.0, s)
