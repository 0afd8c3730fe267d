"""The shape of a set of recordings next to ReV-StED's: Table 2's condition shares.

The paper evaluates in four conditions (Table 2): speedometer v_s ≤ / > 20 km/h ×
|a_y| ≤ / > 3 m/s². Their shares of ReV-StED's samples follow from the paper's own
numbers: its text says 10 % of the data have |a_y| > 3 m/s², and solving Table 1 (overall
MAE of six models) against Table 2 (their MAE per condition) for the shares gives
c1 0.50, c2 0.02, c3 0.40, c4 0.08 for every model at once (residual < 0.01°). Large
sideslip is a rare tail. :func:`condition_shares` measures the same quantities on any
recordings (simulated or real), :func:`shares_table` prints them side by side.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from uahl.metrics import LAT_ACC_THRESHOLD, table2_masks
from uahl.signals import DEG, I_LAT_ACC, I_SPEEDOMETER

__all__ = ["BETA_TAIL", "REVSTED", "TARGET_RANGES", "ConditionShares", "condition_shares",
           "shares_table"]

BETA_TAIL = 7.5 * DEG
"""|β| above which a sample counts as the tail, rad."""

REVSTED: dict[str, float] = {"c1": 0.50, "c2": 0.02, "c3": 0.40, "c4": 0.08,
                             "high_ay": 0.10}
"""ReV-StED's shares implied by the paper (see the module docstring); no β tail value is
published, only that large β is rare."""

TARGET_RANGES: dict[str, tuple[float, float]] = {
    "c1": (0.45, 0.55), "c2": (0.01, 0.04), "c3": (0.35, 0.45), "c4": (0.06, 0.11),
    "beta_tail": (0.0005, 0.02),
}
"""The ranges the embedded benchmark is planned to fall into (docs/simulate.md)."""

_LABELS = {
    "c1": "c1: v ≤ 20 km/h, |a_y| ≤ 3 m/s²",
    "c2": "c2: v ≤ 20 km/h, |a_y| > 3",
    "c3": "c3: v > 20 km/h, |a_y| ≤ 3",
    "c4": "c4: v > 20 km/h, |a_y| > 3",
    "high_ay": "|a_y| > 3 m/s²",
    "beta_tail": "|β| > 7.5°",
}


@dataclass(frozen=True)
class ConditionShares:
    """Shares of samples (0…1) in each condition; ``beta_tail`` needs a reference β."""

    c1: float
    c2: float
    c3: float
    c4: float
    high_ay: float
    beta_tail: float | None
    max_abs_beta_deg: float | None
    n_samples: int

    def as_dict(self) -> dict[str, float | None]:
        return {k: getattr(self, k) for k in ("c1", "c2", "c3", "c4", "high_ay", "beta_tail")}


def condition_shares(recordings: Iterable) -> ConditionShares:
    """Table 2 shares of ``recordings`` (:class:`uahl.data.Recording`, SI inputs)."""
    recs = list(recordings)
    inputs = np.concatenate([r.inputs for r in recs]) if recs else np.zeros((0, 9))
    n = len(inputs)
    masks = list(table2_masks(inputs[:, I_SPEEDOMETER], inputs[:, I_LAT_ACC]).values())
    share = [float(m.mean()) if n else float("nan") for m in masks]
    high = float(np.mean(np.abs(inputs[:, I_LAT_ACC]) > LAT_ACC_THRESHOLD)) if n else np.nan
    tail = max_beta = None
    if recs and all(r.has_target for r in recs):
        beta = np.abs(np.concatenate([r.target for r in recs]))
        tail = float(np.mean(beta > BETA_TAIL)) if n else float("nan")
        max_beta = float(np.rad2deg(beta.max())) if n else float("nan")
    return ConditionShares(*share, high_ay=high, beta_tail=tail,
                           max_abs_beta_deg=max_beta, n_samples=n)


def shares_table(shares: ConditionShares, title: str = "these recordings") -> str:
    """A plain-text table: each share next to ReV-StED's and the benchmark's target range."""
    head = f"{'condition (Table 2)':<34} {title:>18} {'ReV-StED':>9} {'target':>13}"
    lines = [head, "-" * len(head)]
    for key, value in shares.as_dict().items():
        ref = f"{100 * REVSTED[key]:.0f} %" if key in REVSTED else "rare"
        lo_hi = TARGET_RANGES.get(key)
        target = f"{100 * lo_hi[0]:g}–{100 * lo_hi[1]:g} %" if lo_hi else ""
        shown = "n/a (no β)" if value is None else f"{100 * value:.2f} %"
        lines.append(f"{_LABELS[key]:<34} {shown:>18} {ref:>9} {target:>13}")
    if shares.max_abs_beta_deg is not None:
        lines.append(f"largest |β|: {shares.max_abs_beta_deg:.1f}° over {shares.n_samples} "
                     "samples")
    return "\n".join(lines)
