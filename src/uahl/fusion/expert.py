"""Expert fusion (EF), paper Eq. 11, with a variance from its components.

    β_EF = β_vm1·w + β_ml·(1 − w)   if δ_ml ≥ δ_th and v_s ≤ v_th,
           β_vm2·w + β_ml·(1 − w)   if δ_ml ≥ δ_th and v_s > v_th,
           β_ml                     if δ_ml < δ_th.                         (Eq. 11)

(The paper writes > and ≤; the tie matters only at δ_ml's clip, see ``cases``.)

The paper blends with δ_ml itself, which works as a weight only in the paper's unit:
δ_ml ≤ 1 deg² by its clip (docs/conventions.md). So w = min(δ_ml / 1 deg², 1), with δ_ml in rad².
δ_th is the 90th percentile of δ_ml on the fit data (the validation scenarios' fusion_fit
part) unless given; v_th = 20 km/h on the speedometer.

Variance (beyond the paper): each component c ∈ {ml, vm1, vm2} gets a
:class:`~uahl.fusion.calibration.VarianceMap` v_c(δ_c), fitted on the fit data by
Gaussian NLL of that component's own error y − β_c. Treating the component errors as
independent, the blend's variance is w²·v_vm(δ_vm) + (1 − w)²·v_ml(δ_ml), and v_ml(δ_ml)
where EF returns β_ml.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from uahl.config import Constraints, Interval, positive, validate_fields
from uahl.errors import DataError
from uahl.fusion.calibration import VarianceMap, VarianceMixin
from uahl.fusion.columns import EF_COLUMNS
from uahl.signals import DEG

V_TH = 20.0 / 3.6  # 20 km/h in m/s (paper; docs/conventions.md)
_I = {c: i for i, c in enumerate(EF_COLUMNS)}
_COMPONENTS = ("ml", "vm1", "vm2")


class ExpertFusion(VarianceMixin, RegressorMixin, BaseEstimator):
    """Eq. 11 on X with the columns ``EF_COLUMNS`` (H columns then the speedometer, m/s).

    Parameters
    ----------
    delta_th : float or None
        ML-uncertainty threshold in rad²; None: the ``quantile`` of δ_ml in the fit data.
    v_th : float
        Speed threshold (m/s) choosing VMM-1 (v_s ≤ v_th) or VMM-2.
    quantile : float
        Percentile (0–100) of δ_ml that sets δ_th when ``delta_th`` is None (paper: 90).
    """

    _constraints: ClassVar[Constraints] = {
        "delta_th": [None, Interval(float, 0, None)],
        "v_th": [positive(float)],
        "quantile": [Interval(float, 0, 100)],
    }

    def __init__(self, delta_th: float | None = None, v_th: float = V_TH, quantile: float = 90.0):
        self.delta_th = delta_th
        self.v_th = v_th
        self.quantile = quantile

    def fit(self, X, y):
        validate_fields(self)
        X, y = validate_data(self, X, y, y_numeric=True, dtype=np.float64)
        if X.shape[1] != len(EF_COLUMNS):
            raise DataError(f"ExpertFusion needs {len(EF_COLUMNS)} columns {EF_COLUMNS}")
        self.delta_th_ = (
            float(np.percentile(X[:, _I["delta_ml"]], self.quantile))
            if self.delta_th is None
            else float(self.delta_th)
        )
        self.component_maps_ = {
            c: VarianceMap().fit(X[:, _I[f"delta_{c}"]], y - X[:, _I[f"beta_{c}"]])
            for c in _COMPONENTS
        }
        self.variance_map_ = None
        return self

    def cases(self, X) -> np.ndarray:
        """Which line of Eq. 11 applies per row: 1 (VMM-1 blend), 2 (VMM-2 blend), 3 (β_ml)."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64)
        # ≥, not >: δ_ml is clipped at 1 deg² (docs/conventions.md), so when over 10 % of
        # the fit rows sit at the clip, the 90th percentile is the clip itself and a strict
        # > never fires; at the tie the clipped (most uncertain) rows go to the VMM lines.
        uncertain = X[:, _I["delta_ml"]] >= self.delta_th_
        slow = X[:, _I["speed"]] <= self.v_th
        return np.where(uncertain, np.where(slow, 1, 2), 3)

    def _predict_mean_var(self, X):
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64)
        case = self.cases(X)
        w = np.minimum(X[:, _I["delta_ml"]] / DEG**2, 1.0)  # δ_ml as a weight, in deg²
        w = np.where(case == 3, 0.0, w)
        beta_vm = np.where(case == 1, X[:, _I["beta_vm1"]], X[:, _I["beta_vm2"]])
        beta = w * beta_vm + (1.0 - w) * X[:, _I["beta_ml"]]  # Eq. 11
        v = {c: self.component_maps_[c](X[:, _I[f"delta_{c}"]]) for c in _COMPONENTS}
        v_vm = np.where(case == 1, v["vm1"], v["vm2"])
        var = w**2 * v_vm + (1.0 - w) ** 2 * v["ml"]
        return beta, var

    # persistence -----------------------------------------------------------------------
    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        check_is_fitted(self)
        meta = {
            "params": self.get_params(),
            "n_features_in_": int(self.n_features_in_),
            "delta_th_": self.delta_th_,
            "component_maps_": {c: m.to_dict() for c, m in self.component_maps_.items()},
            "variance_map_": self._calibration_state(),
        }
        return meta, {}

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> ExpertFusion:
        est = cls(**meta["params"])
        est.n_features_in_ = int(meta["n_features_in_"])
        est.delta_th_ = float(meta["delta_th_"])
        est.component_maps_ = {
            c: VarianceMap.from_dict(d) for c, d in meta["component_maps_"].items()
        }
        est._set_calibration_state(meta["variance_map_"])
        return est
