"""Student-t output head, its negative log-likelihood (paper Eq. 4) and δ_ml (Eq. 5).

The final fully connected layer predicts μ_t, σ_t, ν_t per output step with
σ = softplus(·) + ε (σ > 0) and ν = 3 + softplus(·) (ν ≥ 3, so the variance
ν/(ν−2)·σ² exists). The loss is the Student-t NLL summed over t = L … L+F and averaged
over the batch. δ_ml = min(ν/(ν−2)·σ², 1 deg²) replaces the paper's max(…, 1), which
would make δ_ml ≥ 1 and the expert-fusion blend meaningless (docs/ml.md, "Decisions");
the unclipped predictive variance is returned as well.

These are the package's only definitions of the Student-t pieces: DF's Student-t head
(:mod:`uahl.fusion.deep`) and the streaming sensor use them too. ``student_t_params``,
``predictive_variance`` and ``delta_ml`` take torch tensors or numpy arrays (and floats),
so that training, batch prediction and the per-tick numpy path share one formula.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.stats
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from uahl.signals import DEG

NU_MIN = 3.0
DELTA_CLIP_RAD2 = DEG**2  # 1 deg² in rad²
_HALF_LOG_PI = 0.5 * math.log(math.pi)


class StudentTHead(nn.Module):
    """(N, T, d) → μ, σ, ν each (N, T), in the model's (normalised) target units."""

    def __init__(self, d_model: int, *, sigma_eps: float = 1e-3) -> None:
        super().__init__()
        self.projection = nn.Linear(d_model, 3)
        self.sigma_eps = sigma_eps

    def forward(self, h: Tensor) -> dict[str, Tensor]:
        out = student_t_params(self.projection(h), sigma_eps=self.sigma_eps)  # (N, T, 3)
        if self.training and torch.is_grad_enabled():
            # σ and ν again from the features with their gradient stopped: the faithful
            # loss trains them by the NLL without the NLL reaching the network's trunk,
            # which then learns for μ alone (Stirn et al. 2023). Same values; training only.
            stopped = student_t_params(self.projection(h.detach()), sigma_eps=self.sigma_eps)
            out["sigma_trunk_stopped"], out["nu_trunk_stopped"] = stopped["sigma"], stopped["nu"]
        return out


def student_t_params(raw, *, sigma_eps: float, softplus=F.softplus) -> dict:
    """Raw outputs (..., 3) → μ, σ = softplus(·) + ε, ν = 3 + softplus(·), each (...).

    ``softplus`` is the array library's (torch's by default; numpy's for a numpy ``raw``).
    """
    mu, sigma_raw, nu_raw = raw.unbind(-1) if isinstance(raw, Tensor) else np.moveaxis(raw, -1, 0)
    return {
        "mu": mu,
        "sigma": softplus(sigma_raw) + sigma_eps,
        "nu": NU_MIN + softplus(nu_raw),
    }


def student_t_nll(y: Tensor, mu: Tensor, sigma: Tensor, nu: Tensor) -> Tensor:
    """Elementwise −ln p(y | μ, σ, ν) (the summand of Eq. 4); broadcasting shapes.

    −ln Γ((ν+1)/2) + ln Γ(ν/2) + ln σ + ½ ln(νπ) + (ν+1)/2 · ln(1 + (y−μ)²/(νσ²)).
    """
    z2 = ((y - mu) / sigma) ** 2
    return (
        torch.lgamma(nu / 2)
        - torch.lgamma((nu + 1) / 2)
        + torch.log(sigma)
        + 0.5 * torch.log(nu)
        + _HALF_LOG_PI
        + (nu + 1) / 2 * torch.log1p(z2 / nu)
    )


def student_t_loss(y: Tensor, mu: Tensor, sigma: Tensor, nu: Tensor) -> Tensor:
    """Eq. 4: NLL summed over the F+1 output steps (last dim), averaged over the batch."""
    return student_t_nll(y, mu, sigma, nu).sum(dim=-1).mean()


def predictive_variance(sigma, nu):
    """Var[y] = ν/(ν−2)·σ² (finite for ν > 2; the head guarantees ν ≥ 3)."""
    return nu / (nu - 2) * sigma**2


_DELTA_CLIP_FLOAT32 = float(np.float32(DELTA_CLIP_RAD2))


def scaled_delta_ml(variance_rad2, scale: float):
    """(s·variance, δ_ml of it) for a variance scale s ≠ 1 (:mod:`uahl.sensor.ml_trust`),
    clipped as the model's float32 clamp clips, so that batch and stream agree."""
    variance = variance_rad2 * scale
    if isinstance(variance, float):
        return variance, min(variance, _DELTA_CLIP_FLOAT32)
    return variance, np.minimum(variance, _DELTA_CLIP_FLOAT32)


def delta_ml(variance_rad2):
    """δ_ml = min(variance, 1 deg²) from a variance in rad², in rad² (tensor, array or float)."""
    if isinstance(variance_rad2, Tensor):
        return variance_rad2.clamp(max=DELTA_CLIP_RAD2)
    if isinstance(variance_rad2, float):
        # The clip as the model's float32 clamp gives it: a per-tick δ_ml at the clip must
        # equal the batch's to the bit, because EF's δ_th (a percentile of the batch δ_ml)
        # is often the clip itself and Eq. 11 compares with ≥.
        return min(variance_rad2, _DELTA_CLIP_FLOAT32)
    return np.minimum(variance_rad2, DELTA_CLIP_RAD2)


def central_interval(
    mu: np.ndarray, sigma: np.ndarray, nu: np.ndarray, level: float = 0.9
) -> tuple[np.ndarray, np.ndarray]:
    """Equal-tailed ``level`` interval of the Student-t, numpy (torch has no t quantile)."""
    half = np.asarray(sigma) * scipy.stats.t.ppf(0.5 + level / 2, np.asarray(nu))
    return np.asarray(mu) - half, np.asarray(mu) + half
