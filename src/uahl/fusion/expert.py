"""Expert fusion (EF), paper Eq. 11, with a variance from its components.

    β_EF = β_vm1·w + β_ml·(1 − w)   if δ_ml ≥ δ_th and v_s ≤ v_th,
           β_vm2·w + β_ml·(1 − w)   if δ_ml ≥ δ_th and v_s > v_th,
           β_ml                     if δ_ml < δ_th.                         (Eq. 11)

(The paper writes > and ≤; the tie matters only at δ_ml's clip, see ``cases``.)

The paper blends with δ_ml itself, which works as a weight only in the paper's unit:
δ_ml ≤ 1 deg² by its clip (docs/conventions.md). So w = min(δ_ml / 1 deg², 1), with δ_ml in rad².
δ_th is the 90th percentile of δ_ml on the fit data (the validation scenarios' fusion_fit
part) unless given; v_th = 20 km/h on the speedometer.

Choice on fusion_check (beyond the paper; ``choose_on_check=True`` and
``fit(X, y, X_check=, y_check=)``): the trusted component T ∈ {ml, vm2} (``trusted``),
the percentile of δ_T that sets δ_th and v_th are chosen among ``TRUSTED``, ``QUANTILES``
and ``V_THS_KMH`` by the MAE on fusion_check (``selection_scores_``). With T = vm2 the
roles swap: β_vm2 below δ_th, above it the blend with VMM-1 at low speed and with the ML
model above v_th, and w = min(δ_vm2 / u_ref, 1) with u_ref the 99th percentile of δ_vm2
on the fit data (the paper's 1 deg² is a unit of δ_ml only). Measured on the default
benchmark, the paper's EF trusts the ML model on about 90 % of rows while there the ML
model was the weaker component on fusion_check (0.224° vs VMM-2's 0.190°).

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

from uahl.config import Constraints, Interval, Options, positive, validate_fields
from uahl.errors import DataError
from uahl.fusion.calibration import VarianceMap, VarianceMixin, prediction_matrix
from uahl.fusion.columns import EF_COLUMNS
from uahl.fusion.state import params_from_state, params_to_state
from uahl.signals import DEG

V_TH = 20.0 / 3.6  # 20 km/h in m/s (paper; docs/conventions.md)
_I = {c: i for i, c in enumerate(EF_COLUMNS)}
_COMPONENTS = ("ml", "vm1", "vm2")
TRUSTED = ("ml", "vm2")
QUANTILES = (50.0, 70.0, 80.0, 90.0, 95.0)
V_THS_KMH = (10.0, 20.0, 30.0)
_HIGH_SPEED_PARTNER = {"ml": "vm2", "vm2": "ml"}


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
    trusted : {"ml", "vm2"}
        The component Eq. 11 returns below δ_th (paper: ml).
    choose_on_check : bool
        Choose ``trusted``, the percentile and v_th on the check data given to ``fit``.
    columns : tuple of str or None
        X's column names: ``EF_COLUMNS`` first; ``abs_lat_acc`` after them gives the
        recalibration one scale per Table 2 condition.
    """

    _constraints: ClassVar[Constraints] = {
        "delta_th": [None, Interval(float, 0, None)],
        "v_th": [positive(float)],
        "quantile": [Interval(float, 0, 100)],
        "trusted": [Options(TRUSTED)],
        "choose_on_check": [bool],
    }

    def __init__(self, delta_th: float | None = None, v_th: float = V_TH, quantile: float = 90.0,
                 trusted: str = "ml", choose_on_check: bool = False,
                 columns: tuple[str, ...] | None = None):  # fmt: skip
        self.columns = columns
        self.delta_th = delta_th
        self.v_th = v_th
        self.quantile = quantile
        self.trusted = trusted
        self.choose_on_check = choose_on_check

    def fit(self, X, y, X_check=None, y_check=None):
        validate_fields(self)
        X, y = validate_data(self, X, y, y_numeric=True, dtype=np.float64)
        if X.shape[1] < len(EF_COLUMNS):  # further columns (|a_y|) serve the recalibration
            raise DataError(f"ExpertFusion needs {len(EF_COLUMNS)} columns {EF_COLUMNS} first")
        self.component_maps_ = {
            c: VarianceMap().fit(X[:, _I[f"delta_{c}"]], y - X[:, _I[f"beta_{c}"]])
            for c in _COMPONENTS
        }
        self.variance_map_ = None
        self.selection_scores_ = {}
        self._set_rule(X, self.trusted, self.quantile, self.v_th)
        if self.choose_on_check and X_check is not None:
            self._choose(X, np.asarray(X_check, np.float64), np.asarray(y_check, float))
        return self

    def _set_rule(self, X, trusted: str, quantile: float, v_th: float) -> None:
        d = X[:, _I[f"delta_{trusted}"]]
        self.trusted_, self.quantile_, self.v_th_ = trusted, float(quantile), float(v_th)
        self.delta_th_ = (float(np.percentile(d, quantile)) if self.delta_th is None
                          else float(self.delta_th))  # fmt: skip
        self.u_ref_ = DEG**2 if trusted == "ml" else float(np.percentile(d, 99.0))

    def _choose(self, X, X_check, y_check) -> None:
        """The rule with the lowest MAE on the check rows (module docstring)."""
        best = None
        for trusted in TRUSTED:
            for q in QUANTILES:
                for v_kmh in V_THS_KMH:
                    self._set_rule(X, trusted, q, v_kmh / 3.6)
                    beta, _ = self._predict_mean_var(X_check)
                    mae = float(np.mean(np.abs(beta - y_check)) / DEG)
                    self.selection_scores_[f"{trusted} q{q:g} v{v_kmh:g}"] = mae
                    if best is None or mae < best[0]:
                        best = (mae, trusted, q, v_kmh / 3.6)
        self._set_rule(X, *best[1:])

    def cases(self, X) -> np.ndarray:
        """Which line of Eq. 11 applies per row: 1 (VMM-1 blend), 2 (the other blend at
        speed), 3 (the trusted component alone)."""
        check_is_fitted(self)
        X = prediction_matrix(self, X)
        # ≥, not >: δ_ml is clipped at 1 deg² (docs/conventions.md), so when over 10 % of
        # the fit rows sit at the clip, the 90th percentile is the clip itself and a strict
        # > never fires; at the tie the clipped (most uncertain) rows go to the VMM lines.
        uncertain = X[:, _I[f"delta_{self._trusted()}"]] >= self.delta_th_
        slow = X[:, _I["speed"]] <= self._v_th()
        return np.where(uncertain, np.where(slow, 1, 2), 3)

    def _trusted(self) -> str:
        return getattr(self, "trusted_", "ml")

    def _v_th(self) -> float:
        return getattr(self, "v_th_", self.v_th)

    def _predict_mean_var(self, X):
        check_is_fitted(self)
        X = prediction_matrix(self, X)
        case = self.cases(X)
        t = self._trusted()
        partner = _HIGH_SPEED_PARTNER[t]
        u_ref = getattr(self, "u_ref_", DEG**2)
        w = np.minimum(X[:, _I[f"delta_{t}"]] / u_ref, 1.0)  # δ_T as a weight (δ_ml in deg²)
        w = np.where(case == 3, 0.0, w)
        beta_other = np.where(case == 1, X[:, _I["beta_vm1"]], X[:, _I[f"beta_{partner}"]])
        beta = w * beta_other + (1.0 - w) * X[:, _I[f"beta_{t}"]]  # Eq. 11
        v = {c: self.component_maps_[c](X[:, _I[f"delta_{c}"]]) for c in _COMPONENTS}
        v_other = np.where(case == 1, v["vm1"], v[partner])
        var = w**2 * v_other + (1.0 - w) ** 2 * v[t]
        return beta, var

    # persistence -----------------------------------------------------------------------
    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        check_is_fitted(self)
        params = params_to_state(self.get_params())
        meta = {
            "params": params,
            "n_features_in_": int(self.n_features_in_),
            "delta_th_": self.delta_th_,
            "rule_": {"trusted": self._trusted(), "quantile": getattr(self, "quantile_", None),
                      "v_th": self._v_th(), "u_ref": getattr(self, "u_ref_", DEG**2)},
            "selection_scores_": getattr(self, "selection_scores_", {}),
            "component_maps_": {c: m.to_dict() for c, m in self.component_maps_.items()},
            "variance_map_": self._calibration_state(),
        }
        return meta, {}

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> ExpertFusion:
        params = params_from_state(meta["params"])
        est = cls(**params)
        est.n_features_in_ = int(meta["n_features_in_"])
        est.delta_th_ = float(meta["delta_th_"])
        rule = meta.get("rule_")  # files before the choice on check: the paper's rule
        if rule is not None:
            est.trusted_, est.v_th_, est.u_ref_ = rule["trusted"], rule["v_th"], rule["u_ref"]
            est.quantile_ = rule["quantile"]
        est.selection_scores_ = dict(meta.get("selection_scores_", {}))
        est.component_maps_ = {
            c: VarianceMap.from_dict(d) for c, d in meta["component_maps_"].items()
        }
        est._set_calibration_state(meta["variance_map_"])
        return est
