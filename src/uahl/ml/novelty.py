"""An epistemic term in δ_ml: the novelty of a window against the training windows.

The Student-t head gives the aleatoric spread the model learned on its training
distribution; it says nothing about a window unlike any it was trained on (another
car, a real recording). Here each window is summarised by the mean and the standard
deviation of its 9 normalised inputs over the encoder window (18 numbers, float64) and
compared with the training windows by a Mahalanobis distance

    d²(h) = (h − m)ᵀ Σ⁻¹ (h − m) = ‖W (h − m)‖²,   Σ = C Cᵀ, W = C⁻¹,

m and Σ of the training windows' summaries (a sum of squares of whitened values), and
mapped to an added variance (normalised target units)

    v_epi = g · max(d²/q − 1, 0),      q = the training windows' 95th percentile of d²,

so that the typical training window adds nothing and the term grows with the distance.
The gain g is chosen on the validation windows (held-out scenarios): the value of a
log grid (0 included) with the smallest Student-t NLL of the widened predictive
distribution. Everything lives in buffers (saved with the weights as safetensors) and
is plain tensor arithmetic, so batch prediction, the streaming sensor and the ONNX
export compute the same δ_ml = min(ν/(ν−2)·σ² + v_epi·scale², 1 deg²). The network's
own features (the decoder's output) were tried first: their float32 round-off between a
window alone and a batch, amplified by the score, moved δ_ml by up to 1e-4.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from uahl.ml.student_t import student_t_nll
from uahl.signals import N_INPUTS

N_NOVELTY_FEATURES = 2 * N_INPUTS


def novelty_features(x_enc: Tensor) -> Tensor:
    """Per window (N, 18), float64: mean and standard deviation of each normalised input
    over the encoder window — reductions along time only, so a window alone and in a
    batch give the same value to float64 round-off (the network's float32 features do
    not: their round-off, amplified by the score, moved δ_ml by 1e-4 between the
    streaming sensor and batch prediction)."""
    x = x_enc.double()
    return torch.cat([x.mean(dim=1), x.std(dim=1, correction=0)], dim=-1)


THRESHOLD_QUANTILE = 0.95
FEATURE_WINDOWS = 8192
"""At most this many training windows (evenly spaced) for m and Σ."""
SHRINKAGE = 0.1
"""Σ + shrinkage · tr(Σ)/d · I before the factorisation: features can be nearly
collinear, and the directions of tiny variance would amplify float32 round-off of h
(a window alone vs. in a batch) into the score; 0.1 bounds W's condition number by
√(1 + d/0.1) and kept the streaming sensor equal to batch prediction within 1e-5."""
GAIN_GRID = (0.0, *np.logspace(-4, 1, 31).tolist())
"""Candidate gains g (normalised target variance per unit of excess): at g = 10 a window
at d² = 2q gets √10 target standard deviations more, far past the 1 deg² clip of δ_ml;
larger gains only amplify round-off of the features."""


class Novelty(nn.Module):
    """h (..., d) → v_epi (...), zero until :func:`calibrate` has run (gain 0)."""

    def __init__(self, n_features: int) -> None:
        super().__init__()
        # float64: the score's inputs are exact, keep the score so too.
        self.register_buffer("mean", torch.zeros(n_features, dtype=torch.float64))
        self.register_buffer("whitening", torch.eye(n_features, dtype=torch.float64))
        self.register_buffer("threshold", torch.ones((), dtype=torch.float64))
        self.register_buffer("gain", torch.zeros((), dtype=torch.float64))

    def distance2(self, h: Tensor) -> Tensor:
        # float64 for the score itself: only the features' own round-off remains.
        z = (h.double() - self.mean) @ self.whitening.T
        return (z * z).sum(dim=-1)

    def forward(self, h: Tensor) -> Tensor:
        excess = torch.relu(self.distance2(h) / self.threshold - 1.0)
        return (self.gain * excess).float()


def _core(model: nn.Module) -> nn.Module:
    """The network that owns the features (a mirror wrapper's inner model)."""
    core = model.epistemic_core() if hasattr(model, "epistemic_core") else model
    if getattr(core, "novelty", None) is None:
        raise ValueError(f"{type(core).__name__} has no novelty module (epistemic='none')")
    return core


def _features_at_l(model: nn.Module, data: Any, indices: np.ndarray, batch_size: int) -> Tensor:
    """Novelty features (N, 18) of the windows ``indices``; with a mirror wrapper the
    mirrored windows' too (2N, 18): both are the training distribution."""
    core = _core(model)
    feats = []
    for chunk in np.array_split(indices, max(1, math.ceil(len(indices) / batch_size))):
        batch = data.get_batch(chunk)
        feats.append(novelty_features(batch["x_enc"]))
        if core is not model:
            feats.append(novelty_features(model.mirror_batch(batch)["x_enc"]))
    return torch.cat(feats).double()


def _fit_distribution(model: nn.Module, feats: Tensor) -> None:
    novelty = _core(model).novelty
    mean = feats.mean(dim=0)
    centred = feats - mean
    cov = centred.T @ centred / max(len(feats) - 1, 1)
    d = cov.shape[0]
    cov = cov + SHRINKAGE * torch.trace(cov) / d * torch.eye(d, dtype=cov.dtype)
    whitening = torch.linalg.inv(torch.linalg.cholesky(cov))
    novelty.mean.copy_(mean)
    novelty.whitening.copy_(whitening)
    d2 = novelty.distance2(feats)
    novelty.threshold.copy_(torch.quantile(d2, THRESHOLD_QUANTILE))


def _validation_outputs(model: nn.Module, data: Any, batch_size: int) -> dict[str, Tensor]:
    """μ, σ, ν (normalised), y_norm and v_epi/g at t = L on every validation window."""
    novelty = _core(model).novelty
    keep = novelty.gain.clone()
    novelty.gain.fill_(1.0)
    rows: dict[str, list[Tensor]] = {k: [] for k in ("mu", "sigma", "nu", "epistemic", "y")}
    try:
        with torch.inference_mode():
            for start in range(0, len(data), batch_size):
                batch = data.get_batch(np.arange(start, min(start + batch_size, len(data))))
                out = model(batch, horizon="L")
                for key in ("mu", "sigma", "nu", "epistemic"):
                    rows[key].append(out[key][:, 0].double())
                rows["y"].append(model.normalise_target(batch["y"][:, 0]).double())
    finally:
        novelty.gain.copy_(keep)
    return {k: torch.cat(v) for k, v in rows.items()}


def choose_gain(outputs: dict[str, Tensor]) -> tuple[float, dict[str, float]]:
    """The grid gain with the smallest mean validation NLL of the widened Student-t:
    σ_g² = σ² + g·v₁·(ν−2)/ν keeps ν and adds g·v₁ to the variance."""
    mu, sigma, nu, v1, y = (outputs[k] for k in ("mu", "sigma", "nu", "epistemic", "y"))
    scores = {}
    for g in GAIN_GRID:
        widened = torch.sqrt(sigma**2 + g * v1 * (nu - 2) / nu)
        scores[g] = float(student_t_nll(y, mu, widened, nu).mean())
    best = min(scores, key=lambda g: (scores[g], g))
    return best, {"nll_gain0": scores[0.0], "nll_chosen": scores[best]}


def calibrate(
    model: nn.Module, train_data: Any, val_data: Any, *, batch_size: int = 1024
) -> dict[str, float]:
    """Fit m, W, q on the training windows and g on the validation windows, in place;
    returns what was chosen (for the checkpoint's metadata)."""
    was_training = model.training
    model.eval()
    try:
        n = len(train_data)
        take = np.unique(np.linspace(0, n - 1, min(n, FEATURE_WINDOWS)).astype(np.int64))
        _fit_distribution(model, _features_at_l(model, train_data, take, batch_size))
        outputs = _validation_outputs(model, val_data, batch_size)
        gain, scores = choose_gain(outputs)
        novelty = _core(model).novelty
        novelty.gain.fill_(gain)
        active = outputs["epistemic"] > 0
        return {
            "gain": gain,
            "threshold_d2": float(novelty.threshold),
            "feature_windows": int(len(take)),
            "validation_windows": int(len(val_data)),
            "validation_share_above_threshold": float(active.double().mean()),
            **scores,
        }
    finally:
        model.train(was_training)
