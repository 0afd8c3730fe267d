"""One evaluator: every estimator scored on the same windows at t = L.

See docs/conventions.md, "Evaluation".

The windows are :func:`uahl.data.window_rows.window_set`'s: those of
:class:`uahl.data.windows.WindowDataset` (one per start, every ``stride``-th, none across
a scenario boundary, none whose F+1 targets hold a NaN) with what the tables need at
t = L: truth, speedometer, lateral acceleration, recording, row, maneuver.
:func:`evaluate` scores a mapping name → :class:`Prediction` (or a callable producing one
from the window set) with the point metrics of Table 1, Table 2 by condition and, for every
estimator with a predictive distribution, NLL, 90 % coverage and width, CRPS, Spearman(δ,
|e|) and the reliability curve. Where the windows hold the simulator's exact β
(:attr:`WindowSet.exact`), it also scores every estimator against it and the reference
itself against it (:func:`exact_beta_scores`): the reference's own error is the floor
below which no estimator's MAE against the reference can fall.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from uahl import metrics
from uahl.data.window_rows import WindowSet
from uahl.evaluation import scores
from uahl.evaluation.scores import Prediction
from uahl.signals import DEG

#: Table 1's point-metric keys in ``tables.json``.
POINT_KEYS = ("mae_deg", "mse_deg2", "maxe_deg")


Estimator = Callable[[WindowSet], Prediction]


@dataclass
class Evaluation:
    """Everything :func:`evaluate` measured; ``to_tables`` is ``tables.json``."""

    n_windows: int
    table1: dict[str, dict[str, float]] = field(default_factory=dict)
    table2: dict[str, dict[str, float]] = field(default_factory=dict)
    condition_shares: dict[str, float] = field(default_factory=dict)
    uncertainty: dict[str, dict[str, float]] = field(default_factory=dict)
    uncertainty_by_condition: dict[str, dict[str, dict[str, float]]] = field(
        default_factory=dict)
    """Estimator → Table 2 condition → NLL, 90 % coverage and width, CRPS."""
    spearman: dict[str, float] = field(default_factory=dict)
    reliability: dict[str, list[float]] = field(default_factory=dict)
    exact_beta: dict | None = None
    """:func:`exact_beta_scores`, or None when the windows hold no exact β."""
    predictions: dict[str, Prediction] = field(default_factory=dict, repr=False)

    def to_tables(self) -> dict:
        return {
            "n_windows": self.n_windows,
            "table1": self.table1,
            "table2": self.table2,
            "condition_shares": self.condition_shares,
            "uncertainty": self.uncertainty,
            "uncertainty_by_condition": self.uncertainty_by_condition,
            "spearman_delta_abs_error": self.spearman,
            "reliability": {
                "levels": list(scores.RELIABILITY_LEVELS),
                "observed": self.reliability,
            },
            "exact_beta": self.exact_beta,
        }


def _finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def point_row(beta: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    m = metrics.point_metrics(beta, truth)
    return {"mae_deg": m.mae_deg, "mse_deg2": m.mse_deg2, "maxe_deg": m.maxe_deg}


def evaluate(
    estimators: Mapping[str, Prediction | Estimator],
    windows: WindowSet,
    *,
    spearman_only: Mapping[str, np.ndarray] | None = None,
) -> Evaluation:
    """Score every estimator on ``windows`` (see the module docstring).

    ``spearman_only`` adds uncertainty signals that are not a predictive distribution
    (δ_vm1 in rad/s, an alternative δ_vm2) to the Spearman table, keyed by label.
    """
    truth = windows.truth
    result = Evaluation(n_windows=len(windows))
    masks = metrics.table2_masks(windows.speed, windows.lat_acc)
    result.condition_shares = {c: float(np.mean(m)) for c, m in masks.items()}
    for name, est in estimators.items():
        pred = est if isinstance(est, Prediction) else est(windows)
        if pred.beta.shape != truth.shape:
            raise ValueError(f"{name}: {pred.beta.shape[0]} estimates for {truth.size} windows")
        result.predictions[name] = pred
        result.table1[name] = point_row(pred.beta, truth)
        result.table2[name] = {
            c: metrics.point_metrics(pred.beta[m], truth[m]).mae_deg for c, m in masks.items()
        }
        abs_err = np.abs(pred.beta - truth)
        if pred.delta is not None:
            result.spearman[name] = scores.spearman(pred.delta, abs_err)
        if pred.has_distribution:
            result.uncertainty[name] = scores.uncertainty_scores(pred, truth)
            result.uncertainty_by_condition[name] = {
                c: scores.uncertainty_scores(pred.subset(m), truth[m])
                for c, m in masks.items() if m.any()}  # fmt: skip
            result.reliability[name] = scores.reliability(pred, truth)
    for label, delta in (spearman_only or {}).items():
        # The first estimator whose name the label starts with gives the error.
        owner = next((n for n in result.predictions if label.startswith(n)), None)
        if owner is not None:
            err = np.abs(result.predictions[owner].beta - truth)
            result.spearman[label] = scores.spearman(delta, err)
    if windows.exact is not None:
        result.exact_beta = exact_beta_scores(
            {n: p.beta for n, p in result.predictions.items()}, windows, masks)
    return result


def exact_beta_scores(
    estimates: Mapping[str, np.ndarray], windows: WindowSet, masks: Mapping[str, np.ndarray]
) -> dict:
    """Scores against the simulator's exact β: the reference's own error and every
    estimator's, overall (MAE, MSE, MaxE) and per Table 2 condition (MAE), in degrees.

    Why it is a floor: given the onboard signals and β, the reference's noise n = y − β
    is symmetric, and c ↦ E|c − n| is convex and even, so it is least at c = 0: every
    estimate β̂ of the signals has E|β̂ − y| ≥ E|y − β|. The reference's MAE here bounds
    every Table 1 MAE from below (up to the sampling error of the windows); an
    estimator's MAE against the exact β is its own error without the reference's."""
    exact = windows.exact

    def by_condition(x: np.ndarray) -> dict[str, float | None]:
        return {c: metrics.point_metrics(x[m], exact[m]).mae_deg if m.any() else None
                for c, m in masks.items()}  # fmt: skip

    return {
        "reference_error": {**point_row(windows.truth, exact),
                            "by_condition": by_condition(windows.truth)},
        "table1": {n: point_row(b, exact) for n, b in estimates.items()},
        "table2": {n: by_condition(b) for n, b in estimates.items()},
    }


def mae_by_beta_bin(
    beta: np.ndarray, truth: np.ndarray, width_deg: float = 0.125
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bin left edges in deg, MAE in deg per bin (NaN if empty), sample share per bin)."""
    t = truth / DEG
    lo = math.floor(float(np.min(t)) / width_deg) * width_deg
    idx = np.floor((t - lo) / width_deg + 1e-9).astype(int)
    n_bins = int(idx.max()) + 1
    counts = np.bincount(idx, minlength=n_bins)
    sums = np.bincount(idx, weights=np.abs(beta - truth) / DEG, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mae = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return lo + width_deg * np.arange(n_bins), mae, counts / counts.sum()
