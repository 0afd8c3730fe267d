"""The report's figures (PNG): β-bin MAE with the β distribution, a time series with ±2σ
bands, the reliability diagram. The Hypothesis 1 residual plot is
:func:`uahl.physics.hypothesis.hypothesis1_figure`."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from uahl.atomic import atomic_path
from uahl.evaluation.core import mae_by_beta_bin
from uahl.evaluation.scores import RELIABILITY_LEVELS
from uahl.signals import DEG

COLOURS = {
    "ML": "tab:blue",
    "VMM-1": "tab:orange",
    "VMM-2": "tab:green",
    "UAHL-EF": "tab:purple",
    "UAHL-DF": "tab:red",
    "UAHL-GF": "tab:brown",
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colour(name: str) -> str | None:
    return COLOURS.get("ML" if name.startswith("ML") else name)


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    _plt().close(fig)
    return path


def beta_bin_figure(
    estimates: Mapping[str, np.ndarray], truth: np.ndarray, path: str | os.PathLike,
    *, width_deg: float = 0.125, min_count: int = 5,
) -> Path:  # fmt: skip
    """MAE per 0.125° bin of the true β for each estimator, and the β distribution (%)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.0, 4.5), dpi=120)
    share_ax = ax.twinx()
    edges, _, share = mae_by_beta_bin(truth, truth, width_deg)
    counts = np.round(share * truth.size)
    share_ax.bar(edges + width_deg / 2, 100 * share, width=width_deg, color="0.85", zorder=0)
    share_ax.set_yscale("log")
    share_ax.set_ylabel("share of windows (%)")
    for name, beta in estimates.items():
        _, mae, _ = mae_by_beta_bin(beta, truth, width_deg)
        mae = np.where(counts >= min_count, mae, np.nan)
        ax.plot(edges + width_deg / 2, mae, lw=1.2, label=name, color=_colour(name))
    ax.set_zorder(share_ax.get_zorder() + 1)
    ax.patch.set_visible(False)
    ax.set_xlabel("true β (deg), 0.125° bins")
    ax.set_ylabel("MAE (deg)")
    ax.set_title(f"MAE per β bin (bins with ≥ {min_count} windows); grey: β distribution",
                 fontsize=10)  # fmt: skip
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    return _save(fig, path)


def time_series_figure(
    time: np.ndarray,
    truth: np.ndarray,
    series: Mapping[str, tuple[np.ndarray, np.ndarray | None]],
    path: str | os.PathLike,
    *,
    title: str,
) -> Path:
    """Truth and each estimator's β over time; ±2σ bands where a variance is given."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10.0, 4.8), dpi=120)
    t = time - time[0]
    ax.plot(t, truth / DEG, color="k", lw=1.6, label="truth (Correvit)")
    for name, (beta, var) in series.items():
        colour = _colour(name)
        ax.plot(t, beta / DEG, lw=1.0, label=name, color=colour)
        if var is not None:
            sd = np.sqrt(var) / DEG
            ax.fill_between(t, beta / DEG - 2 * sd, beta / DEG + 2 * sd, color=colour,
                            alpha=0.12, lw=0)  # fmt: skip
    lo, hi = np.nanmin(truth / DEG), np.nanmax(truth / DEG)
    pad = max(1.0, 0.3 * (hi - lo))
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("β (deg)")
    ax.set_title(title + " (bands: ±2σ)", fontsize=10)
    ax.legend(fontsize=8, ncol=4, loc="upper right")
    fig.tight_layout()
    return _save(fig, path)


def reliability_figure(observed: Mapping[str, list[float]], path: str | os.PathLike) -> Path:
    """Nominal vs observed coverage of the central intervals (the diagonal is calibrated)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.0, 5.0), dpi=120)
    levels = np.asarray(RELIABILITY_LEVELS)
    ax.plot([0, 1], [0, 1], "k--", lw=0.8, label="calibrated")
    for name, obs in observed.items():
        ax.plot(levels, obs, "o-", ms=3, lw=1.2, label=name, color=_colour(name))
    ax.set_xlabel("nominal central-interval coverage")
    ax.set_ylabel("observed coverage")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_title("Reliability of the predictive distributions", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
