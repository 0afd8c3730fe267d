"""Point and uncertainty metrics of the paper's tables (Table 1, Table 2) and beyond.

A foundation module (numpy/scipy only) so that every branch reports with the same
definitions: physics and ml may import it without importing the evaluation layer.

Inputs are SI (rad, m/s, m/s^2); MAE / MaxE are reported in degrees and MSE in deg^2,
as the paper's tables are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special, stats

RAD2DEG = 180.0 / math.pi

#: Table 2 thresholds: speedometer 20 km/h and |a_y| 3 m/s^2
#: (paper; docs/conventions.md, "Evaluation").
SPEED_THRESHOLD = 20.0 / 3.6
LAT_ACC_THRESHOLD = 3.0


@dataclass(frozen=True)
class PointMetrics:
    mae_deg: float
    mse_deg2: float
    maxe_deg: float
    n: int

    def as_row(self) -> dict[str, float]:
        return {
            "MAE [deg]": self.mae_deg,
            "MSE [deg^2]": self.mse_deg2,
            "MaxE [deg]": self.maxe_deg,
        }


def point_metrics(estimate: np.ndarray, truth: np.ndarray) -> PointMetrics:
    """MAE, MSE and maximum absolute error in degrees of estimates vs truth (both rad)."""
    estimate, truth = np.asarray(estimate, float), np.asarray(truth, float)
    if estimate.shape != truth.shape:
        raise ValueError(f"shape mismatch: estimate {estimate.shape} vs truth {truth.shape}")
    if estimate.size == 0:
        return PointMetrics(math.nan, math.nan, math.nan, 0)
    err = (estimate - truth) * RAD2DEG
    if not np.all(np.isfinite(err)):
        raise ValueError("non-finite estimate or truth")
    return PointMetrics(
        mae_deg=float(np.mean(np.abs(err))),
        mse_deg2=float(np.mean(err**2)),
        maxe_deg=float(np.max(np.abs(err))),
        n=int(err.size),
    )


def table2_condition(speedometer, abs_lateral_acceleration):
    """Table 2's condition index per sample (0: v ≤ 20 km/h, |a_y| ≤ 3; 1: slow, |a_y| > 3;
    2: fast, calm; 3: fast, |a_y| > 3): an int for floats, an int array for arrays (the
    order of :func:`table2_masks`)."""
    if isinstance(speedometer, float) and isinstance(abs_lateral_acceleration, float):
        return 2 * int(speedometer > SPEED_THRESHOLD) + int(
            abs_lateral_acceleration > LAT_ACC_THRESHOLD)  # fmt: skip
    fast = np.asarray(speedometer, float) > SPEED_THRESHOLD
    hard = np.asarray(abs_lateral_acceleration, float) > LAT_ACC_THRESHOLD
    return 2 * fast.astype(int) + hard.astype(int)


def table2_masks(
    speedometer: np.ndarray, lateral_acceleration: np.ndarray
) -> dict[str, np.ndarray]:
    """The four Table 2 conditions: v_s <= / > 20 km/h x |a_y| <= / > 3 m/s^2."""
    slow = np.asarray(speedometer) <= SPEED_THRESHOLD
    calm = np.abs(np.asarray(lateral_acceleration)) <= LAT_ACC_THRESHOLD
    return {
        "v<=20km/h, |ay|<=3": slow & calm,
        "v<=20km/h, |ay|>3": slow & ~calm,
        "v>20km/h, |ay|<=3": ~slow & calm,
        "v>20km/h, |ay|>3": ~slow & ~calm,
    }


def table2_mae(
    estimate: np.ndarray,
    truth: np.ndarray,
    speedometer: np.ndarray,
    lateral_acceleration: np.ndarray,
) -> dict[str, tuple[float, int]]:
    """MAE in degrees and sample count in each Table 2 condition."""
    out = {}
    for name, mask in table2_masks(speedometer, lateral_acceleration).items():
        m = point_metrics(np.asarray(estimate)[mask], np.asarray(truth)[mask])
        out[name] = (m.mae_deg, m.n)
    return out


def gaussian_nll(mean: np.ndarray, variance: np.ndarray, truth: np.ndarray) -> float:
    """Mean negative log-likelihood of truth under N(mean, variance) (SI units)."""
    variance = np.asarray(variance, float)
    if np.any(variance <= 0):
        raise ValueError("variance must be positive")
    return float(-np.mean(stats.norm.logpdf(truth, loc=mean, scale=np.sqrt(variance))))


def student_t_nll(mu: np.ndarray, sigma: np.ndarray, nu: np.ndarray, truth: np.ndarray) -> float:
    """Mean negative log-likelihood under a Student-t (location mu, scale sigma, dof nu)."""
    return float(-np.mean(stats.t.logpdf(truth, df=nu, loc=mu, scale=sigma)))


def interval_coverage(lower: np.ndarray, upper: np.ndarray, truth: np.ndarray) -> float:
    """Fraction of truth values inside [lower, upper]."""
    truth = np.asarray(truth)
    return float(np.mean((truth >= lower) & (truth <= upper)))


def gaussian_interval(mean: np.ndarray, variance: np.ndarray, level: float = 0.9):
    """Central interval of N(mean, variance) at the given level."""
    z = stats.norm.ppf(0.5 + level / 2.0)
    half = z * np.sqrt(variance)
    return mean - half, mean + half


def gaussian_crps_rows(mean: np.ndarray, variance: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """CRPS of N(mean, variance) per row (closed form, Gneiting & Raftery 2007), SI units."""
    sd = np.sqrt(np.asarray(variance, float))
    z = (np.asarray(truth, float) - np.asarray(mean, float)) / sd
    return sd * (z * (2 * stats.norm.cdf(z) - 1) + 2 * stats.norm.pdf(z) - 1 / math.sqrt(math.pi))


def t_crps_standard(z: np.ndarray, nu) -> np.ndarray:
    """CRPS of the standard Student-t (scale 1) at z (closed form; Jordan, Krüger &
    Lerch 2019, Eq. 13)."""
    cdf, pdf = stats.t.cdf(z, df=nu), stats.t.pdf(z, df=nu)
    log_b = special.betaln(0.5, nu - 0.5) - 2.0 * special.betaln(0.5, nu / 2.0)
    return (
        z * (2.0 * cdf - 1.0)
        + 2.0 * pdf * (nu + z**2) / (nu - 1.0)
        - 2.0 * np.sqrt(nu) / (nu - 1.0) * np.exp(log_b)
    )


def predictive_crps_rows(mean: np.ndarray, variance: np.ndarray, truth: np.ndarray,
                         nu: float = math.inf) -> np.ndarray:  # fmt: skip
    """CRPS per row of the predictive with this mean and variance: Gaussian for ν = ∞,
    else Student-t with ν (> 2) degrees of freedom (scale √(variance·(ν−2)/ν)). SI."""
    if not math.isfinite(nu):
        return gaussian_crps_rows(mean, variance, truth)
    scale = np.sqrt(np.asarray(variance, float) * (nu - 2.0) / nu)
    z = (np.asarray(truth, float) - np.asarray(mean, float)) / scale
    return scale * t_crps_standard(z, nu)


def unit_quantile(q: float, nu: float = math.inf) -> float:
    """The q-quantile of a zero-mean, unit-variance predictive: Gaussian for ν = ∞, else
    Student-t with ν degrees of freedom (its quantile × √((ν−2)/ν)). The central
    ``level`` interval is mean ± unit_quantile(0.5 + level/2, ν)·√variance."""
    if not math.isfinite(nu):
        return float(stats.norm.ppf(q))
    return float(stats.t.ppf(q, nu) * math.sqrt((nu - 2.0) / nu))


def gaussian_crps(mean: np.ndarray, variance: np.ndarray, truth: np.ndarray) -> float:
    """Mean CRPS of N(mean, variance) (:func:`gaussian_crps_rows`), SI units."""
    return float(np.mean(gaussian_crps_rows(mean, variance, truth)))
