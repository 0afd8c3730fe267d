"""Precision-weighted fusion (PF): the components weighted by their calibrated precision.

Each component c ∈ {ml, vm1, vm2} gets a :class:`~uahl.fusion.calibration.VarianceMap`
v_c(δ_c) per Table 2 condition g (v_s ≤ / > 20 km/h, |a_y| ≤ / > 3 m/s²), fitted on the
fit data by Gaussian NLL of that component's own error y − β_c (a condition with fewer
than ``MIN_GROUP_ROWS`` fit rows uses the map fitted on all rows). Treating the
component errors as independent and Gaussian, the minimum-variance unbiased combination
is the inverse-variance weighted mean:

    β_PF = Σ_c β_c / v_c,g(δ_c)  /  Σ_c 1 / v_c,g(δ_c),     v_PF = 1 / Σ_c 1 / v_c,g(δ_c),

and v_PF goes through the same per-condition recalibration as every fusion
(:class:`~uahl.fusion.calibration.Recalibration`). The sensor's PF is cross-fitted
(:mod:`uahl.fusion.crossfit`): one set of maps per half of D_f, the recalibration on
both halves' out-of-fold rows, so that it sees twice the scenarios per condition
(measured on the default benchmark's three seeds: the test 90 % coverage of the thinnest
condition 0.86–0.90 cross-fitted, 0.66–0.95 on fusion_fit alone; docs/fusion.md).

Why it is there, beside the learned fusions: nothing in it is clipped or learned past
the maps, so it extrapolates the way the uncertainties do. A δ that grows beyond the
fit range (an ML model out of its depth, VMM-2's P_ββ after a fault) lowers that
component's weight without bound, where a net fed a clipped uncertainty cannot react.
The per-condition maps let the ML model's weight fall at low speed, where on the
default benchmark it is the weaker component. Measured in the seed-0 demo (cross-fitted,
with the online ML trust; docs/fusion.md): test 0.170° MAE against EF's 0.170°; on the
real sample 0.162° against EF's 0.267° and VMM-2's 0.173°.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from uahl.config import Constraints, validate_fields
from uahl.errors import DataError
from uahl.fusion.calibration import (
    MIN_GROUP_ROWS,
    VarianceMap,
    VarianceMixin,
    condition_groups,
    prediction_matrix,
)
from uahl.fusion.columns import H_COLUMNS
from uahl.fusion.state import params_from_state, params_to_state
from uahl.metrics import table2_condition

PF_COLUMNS = (*H_COLUMNS, "speed", "abs_lat_acc")
"""H, then v_s (m/s) and |a_y| (m/s²): the condition of each row."""
_I = {c: i for i, c in enumerate(PF_COLUMNS)}
_COMPONENTS = ("ml", "vm1", "vm2")
N_CONDITIONS = 4


class PrecisionFusion(VarianceMixin, RegressorMixin, BaseEstimator):
    """Inverse-variance weighted mean of β_ml, β_vm1, β_vm2 (module docstring).

    Parameters
    ----------
    components : tuple of str
        The components weighted, a subset of ("ml", "vm1", "vm2").
    columns : tuple of str or None
        X's column names; ``PF_COLUMNS`` (the default order) is what the fit expects.
    """

    _constraints: ClassVar[Constraints] = {"components": [tuple]}

    def __init__(self, components: tuple[str, ...] = _COMPONENTS,
                 columns: tuple[str, ...] | None = None):  # fmt: skip
        self.components = components
        self.columns = columns

    def _check_components(self) -> None:
        unknown = [c for c in self.components if c not in _COMPONENTS]
        if unknown or not self.components:
            raise DataError(f"PrecisionFusion components must be a non-empty subset of "
                            f"{_COMPONENTS}, got {self.components}")  # fmt: skip

    def _conditions(self, X: np.ndarray) -> np.ndarray:
        return condition_groups(X, PF_COLUMNS)

    def fit(self, X, y):
        validate_fields(self)
        self._check_components()
        X, y = validate_data(self, X, y, y_numeric=True, dtype=np.float64)
        if X.shape[1] != len(PF_COLUMNS):
            raise DataError(f"PrecisionFusion needs the {len(PF_COLUMNS)} columns {PF_COLUMNS}, "
                            f"got {X.shape[1]}")  # fmt: skip
        groups = self._conditions(X)
        self.maps_ = {}
        for c in self.components:
            u, e = X[:, _I[f"delta_{c}"]], y - X[:, _I[f"beta_{c}"]]
            pooled = VarianceMap().fit(u, e)
            self.maps_[c] = [VarianceMap().fit(u[groups == g], e[groups == g])
                             if np.sum(groups == g) >= MIN_GROUP_ROWS else pooled
                             for g in range(N_CONDITIONS)]  # fmt: skip
        self.variance_map_ = None
        return self

    def component_variances(self, X) -> dict[str, np.ndarray]:
        """v_c,g(δ_c) per component (rad²), each row's condition g."""
        check_is_fitted(self, "maps_")
        X = prediction_matrix(self, X)
        groups = self._conditions(X)
        out = {}
        for c in self.components:
            u = X[:, _I[f"delta_{c}"]]
            v = np.empty(u.size)
            for g in np.unique(groups):  # the conditions present (one for a tick's row)
                sel = groups == g
                v[sel] = self.maps_[c][g](u[sel])
            out[c] = v
        return out

    def weights(self, X) -> dict[str, np.ndarray]:
        """Each component's weight per row (they sum to 1)."""
        precision = {c: 1.0 / v for c, v in self.component_variances(X).items()}
        total = sum(precision.values())
        return {c: p / total for c, p in precision.items()}

    def _predict_mean_var(self, X):
        X = np.asarray(X, dtype=np.float64)
        precision = {c: 1.0 / v for c, v in self.component_variances(X).items()}
        total = sum(precision.values())
        beta = sum(X[:, _I[f"beta_{c}"]] * p for c, p in precision.items()) / total
        return beta, 1.0 / total

    def row_form(self) -> RowPrecisionFusion:
        """The per-row form (the streaming sensor's tick): :class:`RowPrecisionFusion`."""
        return RowPrecisionFusion(self)

    # persistence -----------------------------------------------------------------------
    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        check_is_fitted(self, "maps_")
        params = params_to_state(self.get_params())
        return {"params": params, "n_features_in_": int(self.n_features_in_),
                "maps_": {c: [m.to_dict() for m in maps] for c, maps in self.maps_.items()},
                "variance_map_": self._calibration_state()}, {}  # fmt: skip

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> PrecisionFusion:
        params = params_from_state(meta["params"])
        est = cls(**params)
        est._check_components()
        est.n_features_in_ = int(meta["n_features_in_"])
        est.maps_ = {c: [VarianceMap.from_dict(d) for d in maps]
                     for c, maps in meta["maps_"].items()}  # fmt: skip
        if sorted(est.maps_) != sorted(est.components) or any(
                len(m) != N_CONDITIONS for m in est.maps_.values()):
            raise DataError(f"PrecisionFusion state: maps for {sorted(est.maps_)} do not match "
                            f"the components {est.components}")  # fmt: skip
        est._set_calibration_state(meta["variance_map_"])
        return est


class RowPrecisionFusion(VarianceMixin):
    """One row of :meth:`PrecisionFusion.predict` in plain floats: the same maps, the same
    sums in the same order. Why: on one row numpy's per-call overhead is the whole cost
    (the cross-fitted PF took 0.18 ms per tick through the array path)."""

    def __init__(self, est: PrecisionFusion) -> None:
        check_is_fitted(est, "maps_")
        self.estimator = est
        self._parts = [(_I[f"beta_{c}"], _I[f"delta_{c}"],
                        [(m.a, m.b, m.p, m.u_ref) for m in est.maps_[c]])
                       for c in est.components]  # fmt: skip
        self._speed, self._lat = _I["speed"], _I["abs_lat_acc"]

    @property
    def variance_map_(self):
        return self.estimator.variance_map_

    def _predict_mean_var(self, X):
        row = np.asarray(X, dtype=np.float64)
        if row.shape[0] != 1:
            return self.estimator._predict_mean_var(row)
        x = row[0].tolist()
        g = table2_condition(x[self._speed], x[self._lat])
        weighted, total = 0, 0  # int zeros, as builtin sum starts (the same floats after)
        for ib, iu, maps in self._parts:
            a, b, p, u_ref = maps[g]
            precision = 1.0 / (a + b * (max(x[iu], 0.0) / u_ref) ** p)  # v_c,g(δ_c)
            weighted += x[ib] * precision
            total += precision
        return np.array([weighted / total]), np.array([1.0 / total])
