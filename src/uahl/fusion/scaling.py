"""Standardisation of the fusion inputs and target on the fit data.

DF and GF standardise on fusion_fit (docs/conventions.md, "Fusion").

Each column of X is centred and scaled by its fit-data mean and standard deviation
(a constant column keeps scale 1), and so is y. With ``clip_inputs`` (the default of DF
and GF; beyond the paper) X is first clipped to the fit data's per-column range: a
ReLU net or a Gaussian conditional extrapolates linearly, and one δ_vm1 ten times
larger than any in the fit data drove a fitted variance head to 1e-9 rad² at a 1.4°
error (measured on the synthetic data). Inside the fit range clipping changes nothing.
"""

from __future__ import annotations

import numpy as np

_X = ("x_mean_", "x_scale_", "x_min_", "x_max_")


class ScalingMixin:
    clip_inputs: bool

    def _fit_scaling(self, X: np.ndarray, y: np.ndarray) -> None:
        self.x_mean_ = X.mean(axis=0)
        sd = X.std(axis=0)
        self.x_scale_ = np.where(sd > 0, sd, 1.0)
        self.x_min_, self.x_max_ = X.min(axis=0), X.max(axis=0)
        self.y_mean_ = float(y.mean())
        self.y_scale_ = float(y.std()) if y.std() > 0 else 1.0

    def _standardise(self, X: np.ndarray) -> np.ndarray:
        if self.clip_inputs:
            X = np.clip(X, self.x_min_, self.x_max_)
        return (X - self.x_mean_) / self.x_scale_

    def _scaling_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        return {"y_mean_": self.y_mean_, "y_scale_": self.y_scale_}, {
            k: getattr(self, k) for k in _X
        }

    def _set_scaling_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        self.y_mean_, self.y_scale_ = float(meta["y_mean_"]), float(meta["y_scale_"])
        for k in _X:
            setattr(self, k, np.asarray(arrays[k], np.float64))
