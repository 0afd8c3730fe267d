"""An epistemic term in δ_ml: the novelty of a window in the model's own feature space.

The Student-t head gives the aleatoric spread the model learned on its training
distribution; it says nothing about a window unlike any it was trained on (another
car, a real recording). Here the features h the head reads (the decoder's output at
each step) are compared with the training windows' features by a Mahalanobis distance

    d²(h) = (h − m)ᵀ P (h − m),        m, P = Σ⁻¹ of the training features,

and mapped to an added variance (normalised target units)

    v_epi = g · max(d²/q − 1, 0),      q = the training windows' 95th percentile of d²,

so that the typical training window adds nothing and the term grows with the distance.
The gain g is chosen on the validation windows (held-out scenarios): the value of a
log grid (0 included) with the smallest Student-t NLL of the widened predictive
distribution. Everything lives in buffers (saved with the weights as safetensors) and
is plain tensor arithmetic, so batch prediction, the streaming sensor and the ONNX
export compute the same δ_ml = min(ν/(ν−2)·σ² + v_epi·scale², 1 deg²).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from uahl.ml.student_t import student_t_nll

THRESHOLD_QUANTILE = 0.95
FEATURE_WINDOWS = 8192
"""At most this many training windows (evenly spaced) for m and Σ."""
SHRINKAGE = 1e-3
"""Σ + shrinkage · tr(Σ)/d · I before the inverse (features can be nearly collinear)."""
GAIN_GRID = (0.0, *np.logspace(-3, 2, 31).tolist())


class Novelty(nn.Module):
    """h (..., d) → v_epi (...), zero until :func:`calibrate` has run (gain 0)."""

    def __init__(self, d_model: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(d_model))
        self.register_buffer("precision", torch.eye(d_model))
        self.register_buffer("threshold", torch.ones(()))
        self.register_buffer("gain", torch.zeros(()))

    def distance2(self, h: Tensor) -> Tensor:
        diff = h - self.mean
        return ((diff @ self.precision) * diff).sum(dim=-1)

    def forward(self, h: Tensor) -> Tensor:
        excess = torch.relu(self.distance2(h) / self.threshold - 1.0)
        return self.gain * excess


def _core(model: nn.Module) -> nn.Module:
    """The network that owns the features (a mirror wrapper's inner model)."""
    core = model.epistemic_core() if hasattr(model, "epistemic_core") else model
    if getattr(core, "novelty", None) is None:
        raise ValueError(f"{type(core).__name__} has no novelty module (epistemic='none')")
    return core


def _features_at_l(model: nn.Module, data: Any, indices: np.ndarray, batch_size: int) -> Tensor:
    """Head features at t = L (N, d) of the windows ``indices``; with a mirror wrapper
    the mirrored windows' features too (2N, d): both are the training distribution."""
    core = _core(model)
    feats = []
    with torch.inference_mode():
        for chunk in np.array_split(indices, max(1, math.ceil(len(indices) / batch_size))):
            batch = data.get_batch(chunk)
            feats.append(core.features(batch, horizon="L")[:, 0])
            if core is not model:
                feats.append(core.features(model.mirror_batch(batch), horizon="L")[:, 0])
    return torch.cat(feats).double()


def _fit_distribution(model: nn.Module, feats: Tensor) -> None:
    novelty = _core(model).novelty
    mean = feats.mean(dim=0)
    centred = feats - mean
    cov = centred.T @ centred / max(len(feats) - 1, 1)
    d = cov.shape[0]
    cov = cov + SHRINKAGE * torch.trace(cov) / d * torch.eye(d, dtype=cov.dtype)
    precision = torch.linalg.inv(cov)
    novelty.mean.copy_(mean.float())
    novelty.precision.copy_(((precision + precision.T) / 2).float())
    d2 = novelty.distance2(feats.float())
    novelty.threshold.copy_(torch.quantile(d2.double(), THRESHOLD_QUANTILE).float())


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
    """Fit m, P, q on the training windows and g on the validation windows, in place;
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
