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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from uahl.fusion.calibration import condition_groups

MIN_ROWS = 200
"""Rows of a condition the source must have for it to enter the ratio."""
N_CONDITIONS = 4


def disagreement_by_condition(columns: Mapping[str, np.ndarray]) -> dict[str, list]:
    """Mean (β_ml − β_vm2)² (rad²) and rows per Table 2 condition, over the rows where
    both estimates exist. ``columns``: arrays ``beta_ml``, ``beta_vm2``, ``speed`` and
    ``lat_acc`` (m/s, m/s²)."""
    beta_ml = np.asarray(columns["beta_ml"], float).reshape(-1)
    beta_vm2 = np.asarray(columns["beta_vm2"], float).reshape(-1)
    X = np.column_stack([np.asarray(columns["speed"], float).reshape(-1),
                         np.abs(np.asarray(columns["lat_acc"], float).reshape(-1))])  # fmt: skip
    ok = np.isfinite(beta_ml) & np.isfinite(beta_vm2) & np.all(np.isfinite(X), axis=1)
    groups = condition_groups(X[ok], ("speed", "abs_lat_acc"))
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
