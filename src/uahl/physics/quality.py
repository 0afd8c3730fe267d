"""Minimal accuracy figures for the VMMs: MAE, MSE, MaxE in degrees, overall and in the
four conditions of the paper's Table 2 (speedometer v_s ≤ / > 20 km/h × |a_y| ≤ / > 3 m/s²).

Only what the physics area needs to report its own quality; the evaluation package owns
the full tables.
"""

from __future__ import annotations

import numpy as np

from uahl.signals import DEG, KMH

CONDITIONS: dict[str, str] = {
    "all": "all samples",
    "c1": "v_s <= 20 km/h, |a_y| <= 3",
    "c2": "v_s <= 20 km/h, |a_y| > 3",
    "c3": "v_s > 20 km/h, |a_y| <= 3",
    "c4": "v_s > 20 km/h, |a_y| > 3",
}


def condition_masks(speedometer: np.ndarray, lateral_acceleration: np.ndarray) -> dict:
    """Boolean masks of Table 2's conditions (SI inputs)."""
    slow = np.asarray(speedometer) <= 20.0 * KMH
    low = np.abs(np.asarray(lateral_acceleration)) <= 3.0
    return {
        "all": np.ones_like(slow),
        "c1": slow & low,
        "c2": slow & ~low,
        "c3": ~slow & low,
        "c4": ~slow & ~low,
    }


def errors_deg(
    beta_true: np.ndarray,
    beta_est: np.ndarray,
    speedometer: np.ndarray,
    lateral_acceleration: np.ndarray,
) -> dict[str, dict[str, float]]:
    """{condition: {"mae", "mse", "maxe" (deg, deg²), "n"}}; NaN where a condition is empty."""
    err = (np.asarray(beta_est) - np.asarray(beta_true)) / DEG
    out = {}
    for name, mask in condition_masks(speedometer, lateral_acceleration).items():
        e = err[mask]
        out[name] = {
            "mae": float(np.mean(np.abs(e))) if e.size else float("nan"),
            "mse": float(np.mean(e**2)) if e.size else float("nan"),
            "maxe": float(np.max(np.abs(e))) if e.size else float("nan"),
            "n": int(e.size),
        }
    return out


def format_table(results: dict[str, dict[str, dict[str, float]]]) -> str:
    """Rows: model × metric; columns: all, c1..c4 (as printed in docs/physics.md)."""
    head = f"{'model':<30}{'metric':<7}" + "".join(f"{c:>10}" for c in CONDITIONS)
    lines = [head]
    for model, res in results.items():
        for metric in ("mae", "mse", "maxe"):
            cells = "".join(f"{res[c][metric]:>10.3f}" for c in CONDITIONS)
            lines.append(f"{model:<30}{metric:<7}{cells}")
    n_row = "".join(f"{next(iter(results.values()))[c]['n']:>10d}" for c in CONDITIONS)
    lines.append(f"{'(samples)':<37}{n_row}")
    return "\n".join(lines)
