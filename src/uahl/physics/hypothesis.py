"""Hypothesis 1 (paper section "Uncertainty Quantification in VMMs", checked in
"Dependency in error residuals"): the VMM-1 residuals are dependent.

e^β = |β_vm1 − β|, e^ψ̇ = |ψ̇_vm1 − ψ̇_obd| (the yaw-rate residual is Eq. 10's δ_vm1).
The paper reports Pearson r = 0.732 and t* = 453 on its test set; with
t* = r·√((n−2)/(1−r²)) that implies n ≈ 1.8·10⁵ samples (its test split at t = L).

Adjacent 50 Hz samples are far from independent, so the classic t-test overstates the
evidence. :func:`hypothesis1` also reports the test with the effective sample size of
Bartlett / Bretherton et al. (1999) for the correlation of two autocorrelated series,
N_eff = N / (1 + 2 Σ_k ρ_x(k) ρ_y(k)), the sum running over lags k ≥ 1 up to the first
lag where ρ_x(k)·ρ_y(k) ≤ 0 (or ``max_lag``); autocorrelations are pooled over the
recordings/scenarios given as ``segments`` and never cross their boundaries.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from uahl.atomic import atomic_path
from uahl.errors import DataError
from uahl.signals import DEG


@dataclass(frozen=True)
class Hypothesis1Result:
    """Pearson test of e^β vs e^ψ̇, classic and autocorrelation-aware."""

    r: float
    t_stat: float
    p_value: float
    n: int
    n_eff: float
    t_stat_eff: float
    p_value_eff: float
    lags_used: int
    slope_deg_per_deg_s: float
    """Least-squares slope of e^β (deg) on e^ψ̇ (deg/s), the line in the figure."""

    def reject_independence(self, level: float = 0.01, *, autocorrelation: bool = True) -> bool:
        """Whether "no correlation" is rejected at ``level`` (the paper: 99 % confidence)."""
        return (self.p_value_eff if autocorrelation else self.p_value) < level

    def summary(self) -> str:
        return (
            f"Hypothesis 1 (VMM-1): Pearson r = {self.r:.3f}, t* = {self.t_stat:.1f}, "
            f"p = {self.p_value:.3g} (n = {self.n}); autocorrelation-aware: "
            f"N_eff = {self.n_eff:.0f}, t* = {self.t_stat_eff:.1f}, p = {self.p_value_eff:.3g}"
        )

    def to_dict(self) -> dict:
        return asdict(self)


def vmm1_residuals(
    beta_true: np.ndarray, beta_vm1: np.ndarray, yaw_rate_obd: np.ndarray, yaw_rate_vm1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(e^ψ̇, e^β) = (|ψ̇_vm1 − ψ̇_obd|, |β_vm1 − β|), SI."""
    return np.abs(np.asarray(yaw_rate_vm1) - yaw_rate_obd), np.abs(np.asarray(beta_vm1) - beta_true)


def _t_and_p(r: float, n: float) -> tuple[float, float]:
    df = n - 2.0
    if df <= 0:
        return float("nan"), float("nan")
    if abs(r) >= 1.0:
        return math.copysign(math.inf, r), 0.0
    t = r * math.sqrt(df / (1.0 - r * r))
    return t, float(2.0 * stats.t.sf(abs(t), df))


def _pooled_acf(x: np.ndarray, segments: Sequence[int], max_lag: int) -> np.ndarray:
    """Autocorrelation at lags 0..max_lag, pooled over segments (no lag crosses one)."""
    xc = x - x.mean()
    num = np.zeros(max_lag + 1)
    cnt = np.zeros(max_lag + 1)
    start = 0
    for length in segments:
        seg = xc[start : start + length]
        start += length
        m = min(max_lag, length - 1)
        if m < 0:
            continue
        nfft = 1 << int(math.ceil(math.log2(2 * length)))
        f = np.fft.rfft(seg, nfft)
        acov = np.fft.irfft(f * np.conj(f), nfft)[: m + 1]
        num[: m + 1] += acov
        cnt[: m + 1] += length - np.arange(m + 1)
    var = num[0] / cnt[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        acf = (num / np.maximum(cnt, 1)) / var
    return np.nan_to_num(acf)


def effective_sample_size(
    x: np.ndarray, y: np.ndarray, segments: Sequence[int] | None = None, max_lag: int = 2000
) -> tuple[float, int]:
    """(N_eff, lags used) for the correlation of two autocorrelated series."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    segments = [x.size] if segments is None else [int(s) for s in segments]
    if sum(segments) != x.size or x.size != y.size:
        raise ValueError("segments must add up to the length of x and y (equal lengths)")
    max_lag = int(min(max_lag, max(segments) - 1))
    if max_lag < 1:
        return float(x.size), 0
    prod = (_pooled_acf(x, segments, max_lag) * _pooled_acf(y, segments, max_lag))[1:]
    stop = int(np.argmax(prod <= 0)) if np.any(prod <= 0) else prod.size
    factor = 1.0 + 2.0 * float(np.sum(prod[:stop]))
    return float(min(x.size, x.size / max(factor, 1e-12))), stop


def hypothesis1(
    yaw_residual: np.ndarray,
    beta_residual: np.ndarray,
    *,
    segments: Sequence[int] | None = None,
    max_lag: int = 2000,
) -> Hypothesis1Result:
    """Pearson r, t*, p (classic and with N_eff) between e^ψ̇ and e^β (SI inputs)."""
    x = np.asarray(yaw_residual, dtype=np.float64)
    y = np.asarray(beta_residual, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1 or x.size < 3:
        raise DataError("Hypothesis 1 needs two 1-D residual arrays of equal length >= 3")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise DataError("Hypothesis 1: the residuals contain NaN or inf")
    r = float(stats.pearsonr(x, y).statistic)
    t, p = _t_and_p(r, x.size)
    n_eff, lags = effective_sample_size(x, y, segments, max_lag)
    t_eff, p_eff = _t_and_p(r, n_eff)
    slope = float(np.polyfit(x / DEG, y / DEG, 1)[0])
    return Hypothesis1Result(r, t, p, int(x.size), n_eff, t_eff, p_eff, lags, slope)


def hypothesis1_figure(
    yaw_residual: np.ndarray,
    beta_residual: np.ndarray,
    result: Hypothesis1Result,
    path: str | os.PathLike,
    *,
    title: str = "VMM-1: yaw-rate residual vs sideslip residual",
    n_bins: int = 30,
) -> Path:
    """The paper's residual figure: density of (e^ψ̇, e^β), binned mean and the fit line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ex = np.asarray(yaw_residual) / DEG
    ey = np.asarray(beta_residual) / DEG
    fig, ax = plt.subplots(figsize=(6.0, 4.5), dpi=120)
    ax.hexbin(ex, ey, gridsize=60, bins="log", cmap="Blues", mincnt=1)
    edges = np.quantile(ex, np.linspace(0, 1, n_bins + 1))
    idx = np.clip(np.searchsorted(edges, ex, side="right") - 1, 0, n_bins - 1)
    counts = np.bincount(idx, minlength=n_bins)
    means = np.bincount(idx, weights=ey, minlength=n_bins) / np.maximum(counts, 1)
    centres = np.bincount(idx, weights=ex, minlength=n_bins) / np.maximum(counts, 1)
    ok = counts > 0
    ax.plot(centres[ok], means[ok], "o-", color="tab:orange", ms=3, label="binned mean e^β")
    line = np.array([0.0, float(np.max(ex))])
    intercept = float(np.mean(ey) - result.slope_deg_per_deg_s * np.mean(ex))
    ax.plot(line, intercept + result.slope_deg_per_deg_s * line, "k--", lw=1, label="LS fit")
    ax.set_xlabel("yaw-rate residual |ψ̇_vm1 − ψ̇_obd| (deg/s)")
    ax.set_ylabel("sideslip residual |β_vm1 − β| (deg)")
    ax.set_title(title, fontsize=10)
    ax.text(
        0.02, 0.97,
        f"r = {result.r:.3f}, t* = {result.t_stat:.0f} (n = {result.n})\n"
        f"N_eff = {result.n_eff:.0f}: t* = {result.t_stat_eff:.1f}, p = {result.p_value_eff:.2g}",
        transform=ax.transAxes, va="top", fontsize=8,
    )  # fmt: skip
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path
