"""Accuracy of the VMMs: MAE, MSE, MaxE in degrees, overall and in the four conditions of
the paper's Table 2 (speedometer v_s ≤ / > 20 km/h × |a_y| ≤ / > 3 m/s²).

The definitions are the shared ones of :mod:`uahl.metrics`; this module only arranges
them as the physics area reports them (rows c1..c4 as in the paper's Table 2).
"""

from __future__ import annotations

import numpy as np

from uahl.metrics import point_metrics, table2_masks

CONDITIONS: dict[str, str] = {
    "all": "all samples",
    "c1": "v_s <= 20 km/h, |a_y| <= 3",
    "c2": "v_s <= 20 km/h, |a_y| > 3",
    "c3": "v_s > 20 km/h, |a_y| <= 3",
    "c4": "v_s > 20 km/h, |a_y| > 3",
}


def condition_masks(speedometer: np.ndarray, lateral_acceleration: np.ndarray) -> dict:
    """Boolean masks of Table 2's conditions (SI inputs), keyed all, c1..c4."""
    masks = list(table2_masks(speedometer, lateral_acceleration).values())
    return {
        "all": np.ones_like(masks[0]),
        **dict(zip(("c1", "c2", "c3", "c4"), masks, strict=True)),
    }


def errors_deg(
    beta_true: np.ndarray,
    beta_est: np.ndarray,
    speedometer: np.ndarray,
    lateral_acceleration: np.ndarray,
) -> dict[str, dict[str, float]]:
    """{condition: {"mae", "mse", "maxe" (deg, deg²), "n"}}; NaN where a condition is empty."""
    truth, est = np.asarray(beta_true), np.asarray(beta_est)
    out = {}
    for name, mask in condition_masks(speedometer, lateral_acceleration).items():
        m = point_metrics(est[mask], truth[mask])
        out[name] = {"mae": m.mae_deg, "mse": m.mse_deg2, "maxe": m.maxe_deg, "n": m.n}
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
