"""Predictive distributions of the estimators and their proper scores (beyond the paper).

An estimator's uncertainty is a predictive distribution of β: Gaussian with the given
variance (VMM-2's P_ββ, the fusions' variances) or Student-t with ν degrees of freedom and
the given variance (Informer*'s head; scale σ = sqrt(variance·(ν−2)/ν)). Every score is
computed with β in degrees, so NLL, width and CRPS read the same for every estimator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from uahl.metrics import t_crps_standard
from uahl.signals import DEG

#: Nominal central-interval levels of the reliability diagram.
RELIABILITY_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)


@dataclass
class Prediction:
    """One estimator at the evaluated windows (SI: β in rad, variance in rad²).

    ``variance`` is the predictive variance (None: a point estimator); ``nu`` makes the
    distribution Student-t (None: Gaussian). ``delta`` is the estimator's own uncertainty
    signal (δ_ml, δ_vm1 in rad/s, P_ββ, a fused variance) whose rank correlation with |error|
    is reported; by default the variance.
    """

    beta: np.ndarray
    variance: np.ndarray | None = None
    nu: np.ndarray | None = None
    delta: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.beta = np.asarray(self.beta, dtype=np.float64)
        for name in ("variance", "nu", "delta"):
            value = getattr(self, name)
            if value is not None:
                value = np.broadcast_to(np.asarray(value, dtype=np.float64), self.beta.shape)
                setattr(self, name, value)
        if self.delta is None and self.variance is not None:
            self.delta = self.variance
        if self.variance is not None and not np.all(self.variance > 0):
            raise ValueError("predictive variance must be positive")
        if self.nu is not None and not np.all(self.nu > 2):
            raise ValueError("Student-t degrees of freedom must exceed 2 (finite variance)")

    @property
    def has_distribution(self) -> bool:
        return self.variance is not None

    def subset(self, mask: np.ndarray) -> Prediction:
        def pick(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[mask]

        return Prediction(self.beta[mask], pick(self.variance), pick(self.nu), pick(self.delta))

    def scale_deg(self) -> np.ndarray:
        """Scale parameter in degrees: σ of the Gaussian or of the Student-t."""
        var = self.variance / DEG**2
        if self.nu is None:
            return np.sqrt(var)
        return np.sqrt(var * (self.nu - 2.0) / self.nu)


def _standard(pred: Prediction, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(z, scale in deg) with z = (y − μ)/scale."""
    scale = pred.scale_deg()
    z = (np.asarray(truth) - pred.beta) / DEG / scale
    return z, scale


def nll(pred: Prediction, truth: np.ndarray) -> float:
    """Mean negative log-likelihood of the truth (β in degrees)."""
    z, scale = _standard(pred, truth)
    if pred.nu is None:
        logpdf = stats.norm.logpdf(z)
    else:
        logpdf = stats.t.logpdf(z, df=pred.nu)
    return float(np.mean(np.log(scale) - logpdf))


def interval_half_width_deg(pred: Prediction, level: float) -> np.ndarray:
    """Half width in degrees of the central interval at ``level``."""
    q = 0.5 + level / 2.0
    quantile = stats.norm.ppf(q) if pred.nu is None else stats.t.ppf(q, df=pred.nu)
    return quantile * pred.scale_deg()


def coverage(pred: Prediction, truth: np.ndarray, level: float = 0.9) -> float:
    """Fraction of truths inside the central interval at ``level``."""
    half = interval_half_width_deg(pred, level)
    err = np.abs(np.asarray(truth) - pred.beta) / DEG
    return float(np.mean(err <= half))


def mean_width_deg(pred: Prediction, level: float = 0.9) -> float:
    """Mean width in degrees of the central interval at ``level``."""
    return float(np.mean(2.0 * interval_half_width_deg(pred, level)))


def crps_deg(pred: Prediction, truth: np.ndarray) -> float:
    """Mean continuous ranked probability score in degrees (closed forms)."""
    z, scale = _standard(pred, truth)
    if pred.nu is None:
        # Gneiting & Raftery (2007), Eq. 5 / Gaussian closed form.
        std = z * (2.0 * stats.norm.cdf(z) - 1.0) + 2.0 * stats.norm.pdf(z)
        std = std - 1.0 / math.sqrt(math.pi)
    else:
        std = t_crps_standard(z, pred.nu)
    return float(np.mean(scale * std))


def reliability(
    pred: Prediction, truth: np.ndarray, levels: tuple[float, ...] = RELIABILITY_LEVELS
) -> list[float]:
    """Observed coverage of the central interval at each nominal level."""
    return [coverage(pred, truth, level) for level in levels]


def spearman(delta: np.ndarray, abs_error: np.ndarray) -> float:
    """Spearman's rank correlation of an uncertainty signal with |error| (NaN if constant)."""
    delta, abs_error = np.asarray(delta), np.asarray(abs_error)
    if delta.size < 3 or np.ptp(delta) == 0 or np.ptp(abs_error) == 0:
        return math.nan
    return float(stats.spearmanr(delta, abs_error).statistic)


def uncertainty_scores(pred: Prediction, truth: np.ndarray) -> dict[str, float]:
    """The ``uncertainty`` row of ``tables.json``: NLL, 90 % coverage / width, CRPS."""
    return {
        "nll": nll(pred, truth),
        "coverage90": coverage(pred, truth, 0.9),
        "width90_deg": mean_width_deg(pred, 0.9),
        "crps_deg": crps_deg(pred, truth),
    }
