"""Transformation and standardisation of the fusion inputs and target on the fit data.

DF and GF standardise on fusion_fit (docs/conventions.md, "Fusion").

Each column of X is centred and scaled by its fit-data mean and standard deviation
(a constant column keeps scale 1), and so is y. Before that, two documented steps:

* ``log_uncertainty`` (needs ``columns``): every uncertainty column (a name starting
  ``delta_`` or ``variance_``) becomes ln(max(u, 0) + u₀), u₀ = 1 % of the column's
  median positive value on the fit data (δ_vm1 can be exactly 0). δ spans four decades
  (rad² and rad/s alike); on the log scale a net sees its ratios, not its outliers.
* ``clip_inputs``: X (after the log) is clipped to the fit data's per-column range: a
  ReLU net or a Gaussian conditional extrapolates linearly, and one δ_vm1 ten times
  larger than any in the fit data drove a fitted variance head to 1e-9 rad² at a 1.4°
  error (measured on the synthetic data). Inside the fit range clipping changes
  nothing. With ``clip_estimates=False`` (needs ``columns``) the estimate columns
  (``beta_*``) pass unclipped: the fusion data hold no |β| above 7.2° while test reaches
  19°, and clipping β caps the fused β at the fit range (measured: DF MaxE 12.8° with
  the clip, 7.4° without, same fitted net). Uncertainties and context stay clipped,
  where extrapolation is the danger.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uahl.errors import ConfigError
from uahl.fusion.columns import ESTIMATE_COLUMNS

_X = ("x_mean_", "x_scale_", "x_min_", "x_max_")
_LOG = ("x_log_floor_",)
LOG_FLOOR_SHARE = 0.01
"""u₀ as a share of the fit data's median positive uncertainty."""
UNCERTAINTY_PREFIXES = ("delta_", "variance_")


def is_uncertainty(column: str) -> bool:
    return column.startswith(UNCERTAINTY_PREFIXES)


def is_estimate(column: str) -> bool:
    """A component estimate (:data:`uahl.fusion.columns.ESTIMATE_COLUMNS`), not context
    such as ``beta_gap``."""
    return column in ESTIMATE_COLUMNS


class ScalingMixin:
    clip_inputs: bool
    clip_estimates: bool = True
    log_uncertainty: bool = False
    columns: Sequence[str] | None = None

    def _column_names(self, n: int) -> list[str] | None:
        if self.columns is None:
            if self.log_uncertainty or not self.clip_estimates:
                raise ConfigError(f"{type(self).__name__}: log_uncertainty / clip_estimates="
                                  "False need the column names (columns=...)")  # fmt: skip
            return None
        names = [str(c) for c in self.columns]
        if len(names) != n:
            raise ConfigError(f"{type(self).__name__}: {len(names)} column names for {n} columns")
        return names

    def _fit_scaling(self, X: np.ndarray, y: np.ndarray) -> None:
        names = self._column_names(X.shape[1])
        floor = np.zeros(X.shape[1])
        if self.log_uncertainty:
            for j, name in enumerate(names):
                if is_uncertainty(name):
                    positive = X[:, j][X[:, j] > 0]
                    median = float(np.median(positive)) if positive.size else 1.0
                    floor[j] = LOG_FLOOR_SHARE * median
        self.x_log_floor_ = floor
        T = self._transform(X)
        self.x_mean_ = T.mean(axis=0)
        sd = T.std(axis=0)
        self.x_scale_ = np.where(sd > 0, sd, 1.0)
        self.x_min_, self.x_max_ = T.min(axis=0), T.max(axis=0)
        if names is not None and not self.clip_estimates:
            free = np.array([is_estimate(c) for c in names])
            self.x_min_ = np.where(free, -np.inf, self.x_min_)
            self.x_max_ = np.where(free, np.inf, self.x_max_)
        self.y_mean_ = float(y.mean())
        self.y_scale_ = float(y.std()) if y.std() > 0 else 1.0

    def _log_mask(self) -> np.ndarray:
        return np.asarray(getattr(self, "x_log_floor_", np.zeros(0))) > 0

    def _transform(self, X: np.ndarray) -> np.ndarray:
        """The log of the uncertainty columns (where ``log_uncertainty``), else X."""
        mask = self._log_mask()
        if not mask.any():
            return X
        X = np.array(X, dtype=np.float64, copy=True)
        X[:, mask] = np.log(np.maximum(X[:, mask], 0.0) + self.x_log_floor_[mask])
        return X

    def _standardise(self, X: np.ndarray) -> np.ndarray:
        X = self._transform(X)
        if self.clip_inputs:
            X = np.clip(X, self.x_min_, self.x_max_)
        return (X - self.x_mean_) / self.x_scale_

    def _scaling_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {k: getattr(self, k) for k in _X}
        if self._log_mask().any():
            arrays["x_log_floor_"] = self.x_log_floor_
        return {"y_mean_": self.y_mean_, "y_scale_": self.y_scale_}, arrays

    def _set_scaling_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        self.y_mean_, self.y_scale_ = float(meta["y_mean_"]), float(meta["y_scale_"])
        for k in _X:
            setattr(self, k, np.asarray(arrays[k], np.float64))
        # Files without the log floor are fusions without the log transform.
        self.x_log_floor_ = np.asarray(
            arrays.get("x_log_floor_", np.zeros(self.x_mean_.size)), np.float64
        )
