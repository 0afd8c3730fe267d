"""Cross-fitted fusions over the two halves of D_f, and single components as fusions.

:class:`CrossFitFusion`: D_f's two scenario-disjoint halves (fusion_fit, fusion_check)
each fit one member of the same estimator; each member predicts the other half (its
out-of-fold rows). The recalibration map (:class:`~uahl.fusion.calibration.Recalibration`)
is fitted on those out-of-fold predictions of all D_f rows, and the fusion's estimate is
the members' mean:

    β_CF(h) = ½ (f_fit(h) + f_check(h)),   v_CF(h) = s·v(½ (v_fit(h) + v_check(h))).

So every D_f row serves once for fitting and once for checking, the fusion sees every
maneuver of either half, and the out-of-fold scores on fusion_check are what a fusion
fitted on fusion_fit alone would score there (measured on the default benchmark: the
gated DF 0.176° MAE fitted on fusion_fit alone, 0.166° cross-fitted; one net fitted on
both halves 0.172°).

:class:`ComponentFusion`: one component (β_ml, β_vm1 or β_vm2) as the sensor's output,
with a variance map of its own δ fitted on fusion_fit and recalibrated on fusion_check
like any fusion: what the sensor outputs when no fusion beats its best component on
fusion_check.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data
from torch import nn

from uahl.config import Constraints, Options, validate_fields
from uahl.errors import DataError
from uahl.fusion.calibration import Recalibration, VarianceMap, VarianceMixin
from uahl.fusion.state import params_from_state, params_to_state

COMPONENTS = ("ml", "vm1", "vm2")


class CrossFitFusion(VarianceMixin, RegressorMixin, BaseEstimator):
    """The mean of fitted members (module docstring); built by :func:`cross_fit`."""

    def __init__(self, members: tuple = ()):
        self.members = members

    @property
    def columns(self):
        """The members' column names (Table 2's groups of the recalibration read them)."""
        members = getattr(self, "members_", None)
        return getattr(members[0], "columns", None) if members else None

    def _fitted(self) -> None:
        if not getattr(self, "members_", None):
            raise DataError("CrossFitFusion has no fitted members (build it with cross_fit)")

    def _predict_mean_var(self, X):
        self._fitted()
        parts = [m._predict_mean_var(X) for m in self.members_]
        beta = np.mean([p[0] for p in parts], axis=0)
        var = np.mean([p[1] for p in parts], axis=0)
        return beta, var

    def torch_module(self, softplus=None) -> nn.Module:
        """The members' torch modules averaged (each member must have ``torch_module``)."""
        kw = {} if softplus is None else {"softplus": softplus}
        return _MeanModule([m.torch_module(**kw) for m in self.members_]).eval()

    def row_form(self):
        """Per-row form: the members' per-row forms, averaged (the streaming sensor)."""
        from uahl.fusion.deep import row_predictor

        return _RowMean(self, [row_predictor(m) for m in self.members_])

    # persistence -----------------------------------------------------------------------
    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        self._fitted()
        members, arrays = [], {}
        for k, m in enumerate(self.members_):
            meta, arr = m.get_state()
            members.append({"class": type(m).__name__, "meta": meta})
            arrays.update({f"m{k}.{name}": a for name, a in arr.items()})
        return {"members": members, "variance_map_": self._calibration_state()}, arrays

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> CrossFitFusion:
        from uahl.fusion.deep import DeepFusion
        from uahl.fusion.expert import ExpertFusion
        from uahl.fusion.mixture import GaussianMixtureFusion
        from uahl.fusion.precision import PrecisionFusion

        classes = {c.__name__: c for c in (DeepFusion, ExpertFusion, GaussianMixtureFusion,
                                           PrecisionFusion, ComponentFusion)}  # fmt: skip
        members = []
        for k, entry in enumerate(meta["members"]):
            prefix = f"m{k}."
            arr = {n[len(prefix):]: a for n, a in arrays.items() if n.startswith(prefix)}
            member_cls = classes.get(entry["class"])
            if member_cls is None:
                raise DataError(f"unknown fusion class {entry['class']!r} in a cross-fit")
            members.append(member_cls.from_state(entry["meta"], arr))
        est = cls()
        est.members_ = members
        est.n_features_in_ = int(members[0].n_features_in_)
        est._set_calibration_state(meta["variance_map_"])
        return est


def cross_fit(make, X_fit, y_fit, X_check, y_check, level: float = 0.9, units=None):
    """(the cross-fitted fusion, its out-of-fold (β, variance) on the check rows).

    ``make()`` builds one unfitted member; member one is fitted on the fit rows, member
    two on the check rows; the recalibration is fitted on both halves' out-of-fold rows.
    ``units``: (fit, check) arrays of each row's scenario, for the recalibration's
    per-condition rule (:class:`~uahl.fusion.calibration.Recalibration`).
    """
    first = make().fit(X_fit, y_fit)
    second = make().fit(X_check, y_check)
    b_fit, v_fit = second._predict_mean_var(X_fit)  # out of fold: second never saw them
    b_check, v_check = first._predict_mean_var(X_check)
    est = CrossFitFusion()
    est.members_ = [first, second]
    est.n_features_in_ = int(np.asarray(X_fit).shape[1])
    errors = np.concatenate([y_fit - b_fit, y_check - b_check])
    g_fit, g_check = est.groups(X_fit), est.groups(X_check)
    groups = None if g_fit is None else np.concatenate([g_fit, g_check])
    if units is not None:  # the two halves' scenarios apart, whatever their labels
        units = np.concatenate([np.char.add("fit:", np.asarray(units[0]).astype(str)),
                                np.char.add("check:", np.asarray(units[1]).astype(str))])
    est.variance_map_ = Recalibration(level=level).fit(
        np.concatenate([v_fit, v_check]), errors, groups, units)
    return est, (b_check, est.variance_map_(v_check, g_check))


class _MeanModule(nn.Module):
    def __init__(self, modules: list[nn.Module]) -> None:
        super().__init__()
        self.parts = nn.ModuleList(modules)

    def forward(self, x):
        outs = [m(x) for m in self.parts]
        n = float(len(outs))
        beta = sum(o[0] for o in outs) / n
        var = sum(o[1] for o in outs) / n
        return beta, var


class _RowMean(VarianceMixin):
    def __init__(self, est: CrossFitFusion, rows: list) -> None:
        self.estimator, self.rows = est, rows

    @property
    def variance_map_(self):
        return self.estimator.variance_map_

    def _predict_mean_var(self, X):
        parts = [r._predict_mean_var(X) for r in self.rows]
        return (sum(p[0] for p in parts) / len(parts), sum(p[1] for p in parts) / len(parts))


class ComponentFusion(VarianceMixin, RegressorMixin, BaseEstimator):
    """One component as the output: β_c, variance v_c(δ_c) (a :class:`VarianceMap`
    fitted by Gaussian NLL of the component's error on the fit data). X: (β_c, δ_c, ...):
    further columns (v_s, |a_y|) serve the recalibration's conditions only."""

    _constraints: ClassVar[Constraints] = {"component": [Options(COMPONENTS)]}

    def __init__(self, component: str = "vm2", columns: tuple[str, ...] | None = None):
        self.component = component
        self.columns = columns

    def fit(self, X, y):
        validate_fields(self)
        X, y = validate_data(self, X, y, y_numeric=True, dtype=np.float64)
        if X.shape[1] < 2:
            raise DataError(f"ComponentFusion needs the columns (beta, delta, ...), got "
                            f"{X.shape[1]}")  # fmt: skip
        self.map_ = VarianceMap().fit(X[:, 1], y - X[:, 0])
        self.variance_map_ = None
        return self

    def _predict_mean_var(self, X):
        check_is_fitted(self, "map_")
        X = np.asarray(X, dtype=np.float64)
        return X[:, 0].copy(), self.map_(X[:, 1])

    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        check_is_fitted(self, "map_")
        params = params_to_state(self.get_params())
        return {"params": params, "n_features_in_": int(self.n_features_in_),
                "map_": self.map_.to_dict(), "variance_map_": self._calibration_state()}, {}

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> ComponentFusion:
        params = params_from_state(meta["params"])
        est = cls(**params)
        est.n_features_in_ = int(meta["n_features_in_"])
        est.map_ = VarianceMap.from_dict(meta["map_"])
        est._set_calibration_state(meta["variance_map_"])
        return est

