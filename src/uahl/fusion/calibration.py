"""Fitted maps from an uncertainty to a calibrated β variance (rad²).

Two maps, both fitted on data, never hand-set:

* :class:`VarianceMap` — v(u) = a + b·(u / u_ref)^p with a, b > 0 and p ∈ [p_min, p_max],
  fitted by minimising the Gaussian NLL ½·mean(ln v + e²/v) of the errors e. It turns
  an uncertainty of any unit (δ_ml, δ_vm2 in rad², δ_vm1 in rad/s, or an estimator's
  own variance) into a β variance. u_ref = median(u) (fixed at fit) only conditions the
  optimisation; a keeps v > 0 where u = 0 (δ_vm1 = |ψ̇_vm1 − ψ̇_obd| can be 0).
* :class:`Recalibration` — the recalibration an estimator's ``recalibrate`` fits on
  fusion_check: first a :class:`VarianceMap` of the raw variance (shape, by NLL), then
  one scale s so that the ``level`` normalised split-conformal quantile of |e|/√v on
  the check data equals the Gaussian z of that level:
  s = (q / z_{(1+level)/2})², q the ⌈(n+1)·level⌉-th smallest |e|/√v. The interval
  β ± z·√(s·v) then covers ``level`` of the check errors (and of any held-out errors
  exchangeable with them). The variance returned is s·v(u).

  **Tails.** Between the shape and the scale, ν of a Student-t is fitted by maximum
  likelihood to the standardised check errors e/√v(u) (:func:`fit_tail`; ν ∈ [3, 100],
  100 or more: Gaussian, ν = ∞); z above is then the 95 % quantile of a unit-variance
  Student-t with ν (:func:`uahl.metrics.unit_quantile`), so the interval is the same
  conformal one and the variance the Student-t's. The fused errors are heavy-tailed
  where one component fails: on the seed-study caches 1 % of PF's test rows lie 3–33
  standard deviations out and carry 0.37 nats of its Gaussian NLL; as a Student-t its NLL
  drops below the ML head's (docs/fusion.md).

Per Table 2 condition the scale is group-conditional (below). What is exchangeable there
is a scenario, not a row: a scenario's rows share its manoeuvre and its errors. With
``units`` (the scenario of each check row), a condition seen in fewer scenarios than a
split-conformal quantile at ``level`` needs (⌈(n+1)·level⌉ ≤ n: 9 at 90 %,
:func:`min_units`) may widen its interval beyond the pooled one but never narrow it:
s_g = max(s_g, s). Measured on the default benchmark's three seeds (docs/fusion.md): a
condition held in one to three check scenarios had scales of 0.18–0.43, and its test
interval covered 0.62–0.68 of the errors; with the rule every condition covers ≥ 0.86.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, special

from uahl.errors import DataError
from uahl.metrics import table2_condition, unit_quantile

P_MIN, P_MAX = 0.1, 4.0


def _check_pairs(u: np.ndarray, e: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    u, e = np.asarray(u, float).reshape(-1), np.asarray(e, float).reshape(-1)
    if u.shape != e.shape:
        raise DataError(f"{what}: {u.size} uncertainties but {e.size} errors")
    if u.size < 3:
        raise DataError(f"{what}: needs at least 3 samples, got {u.size}")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(e))):
        raise DataError(f"{what}: non-finite uncertainty or error")
    if np.any(u < 0):
        raise DataError(f"{what}: negative uncertainty (row {int(np.argmin(u))})")
    return u, e


@dataclass
class VarianceMap:
    """v(u) = a + b·(u/u_ref)^p (rad²), fitted by Gaussian NLL; see the module docstring."""

    a: float = math.nan
    b: float = math.nan
    p: float = 1.0
    u_ref: float = 1.0

    def fit(self, u: np.ndarray, e: np.ndarray) -> VarianceMap:
        u, e = _check_pairs(u, e, "VarianceMap.fit")
        positive = u[u > 0]
        self.u_ref = float(np.median(positive)) if positive.size else 1.0
        un = u / self.u_ref
        e2 = e**2
        m2 = max(float(np.mean(e2)), np.finfo(float).tiny)
        floor = math.log(m2 * 1e-8)

        def nll(theta: np.ndarray) -> float:
            v = np.exp(theta[0]) + np.exp(theta[1]) * un ** theta[2]
            return float(0.5 * np.mean(np.log(v) + e2 / v))

        start = np.array([math.log(0.1 * m2), math.log(0.9 * m2 / max(np.mean(un), 1e-12)), 1.0])
        bounds = [(floor, math.log(m2) + 10), (floor - 10, math.log(m2) + 10), (P_MIN, P_MAX)]
        res = optimize.minimize(nll, start, method="L-BFGS-B", bounds=bounds)
        # Keep the start if the optimiser ended worse (it cannot, but a flat NLL can stall).
        theta = res.x if res.fun <= nll(start) else start
        self.a, self.b, self.p = float(np.exp(theta[0])), float(np.exp(theta[1])), float(theta[2])
        return self

    def __call__(self, u: np.ndarray) -> np.ndarray:
        un = np.maximum(np.asarray(u, float), 0.0) / self.u_ref
        return self.a + self.b * un**self.p

    def to_dict(self) -> dict[str, float]:
        return {"a": self.a, "b": self.b, "p": self.p, "u_ref": self.u_ref}

    @classmethod
    def from_dict(cls, d: dict) -> VarianceMap:
        return cls(a=float(d["a"]), b=float(d["b"]), p=float(d["p"]), u_ref=float(d["u_ref"]))


def conformal_quantile(scores: np.ndarray, level: float) -> float:
    """The ⌈(n+1)·level⌉-th smallest score (split-conformal), the largest if that exceeds n."""
    s = np.sort(np.asarray(scores, float))
    k = min(math.ceil((s.size + 1) * level), s.size)
    return float(s[k - 1])


MIN_GROUP_ROWS = 200
"""Check rows a Table 2 condition needs for a scale of its own (else the pooled scale)."""


def condition_groups(X: np.ndarray, columns) -> np.ndarray | None:
    """Table 2's condition per row (0: v ≤ 20 km/h, |a_y| ≤ 3; 1: slow, |a_y| > 3; 2: fast,
    calm; 3: fast, |a_y| > 3) from X's ``speed`` and ``abs_lat_acc`` columns; None when
    the columns lack one of them."""
    if columns is None:
        return None
    names = [str(c) for c in columns]
    if "speed" not in names or "abs_lat_acc" not in names:
        return None
    X = np.asarray(X, float)
    return table2_condition(X[:, names.index("speed")], X[:, names.index("abs_lat_acc")])


NU_MIN, NU_MAX = 3.0, 100.0
"""ν of the fitted tails: at least 3 (a finite variance with room, as the ML head's), and
∞ (Gaussian) from 100 on, where a Student-t no longer differs from it."""


def fit_tail(z: np.ndarray) -> float:
    """ν of a zero-mean Student-t (with a free scale) fitted by maximum likelihood to z;
    ``math.inf`` where the fit reaches ``NU_MAX``. Hand-written: ``scipy.stats.t.fit``
    cannot bound ν, and a two-parameter L-BFGS-B on (ln ν, ln c) is a few lines."""
    z = np.asarray(z, float).reshape(-1)
    z2 = z**2

    def nll(theta: np.ndarray) -> float:
        nu, c = math.exp(theta[0]), math.exp(theta[1])
        # ln of the Student-t density of z/c over c (scipy's logpdf costs ~3× this)
        log_norm = (special.gammaln((nu + 1) / 2) - special.gammaln(nu / 2)
                    - 0.5 * math.log(nu * math.pi) - math.log(c))  # fmt: skip
        return -float(log_norm - (nu + 1) / 2 * np.mean(np.log1p(z2 / (nu * c * c))))

    c0 = max(float(np.sqrt(np.mean(z2))), 1e-12)
    start = np.array([math.log(10.0), math.log(c0)])
    bounds = [(math.log(NU_MIN), math.log(NU_MAX)), (math.log(c0) - 10, math.log(c0) + 10)]
    res = optimize.minimize(nll, start, method="L-BFGS-B", bounds=bounds)
    nu = math.exp(res.x[0]) if res.fun <= nll(start) else 10.0
    return math.inf if nu >= NU_MAX * (1 - 1e-6) else float(nu)


def min_units(level: float) -> int:
    """The fewest exchangeable units n whose split-conformal quantile at ``level`` is a
    finite one: ⌈(n+1)·level⌉ ≤ n (9 at 0.9)."""
    n = 1
    while math.ceil((n + 1) * level - 1e-9) > n:  # 1e-9: (n+1)·0.9 in binary floats
        n += 1
    return n


def _scale(variance, error, shape, level: float, nu: float = math.inf) -> float:
    z = unit_quantile(0.5 + level / 2.0, nu)
    q = conformal_quantile(np.abs(error) / np.sqrt(shape(variance)), level)
    return float((q / z) ** 2) if q > 0 else 1.0


@dataclass
class Recalibration:
    """s·v(u): a NLL-fitted :class:`VarianceMap` v and a coverage-matching scale s; with
    ``groups`` (Table 2's condition per row, :func:`condition_groups`) one scale per
    condition that has ``MIN_GROUP_ROWS`` check rows (group-conditional, "Mondrian",
    conformal: each condition's interval covers ``level`` of its own check errors), the
    pooled scale for the others; with ``units`` (the scenario per row) a condition in
    fewer than :func:`min_units` scenarios keeps at least the pooled scale."""

    shape: VarianceMap | None = None
    scale: float = 1.0
    level: float = 0.9
    group_scales: dict[int, float] = field(default_factory=dict)
    nu: float = math.inf
    """The predictive's tails: Student-t ν, or ∞ (Gaussian)."""
    tails: bool = True
    """Fit ν (the module docstring); False: Gaussian."""

    def fit(self, variance: np.ndarray, error: np.ndarray, groups=None,
            units=None) -> Recalibration:  # fmt: skip
        variance, error = _check_pairs(variance, error, "Recalibration.fit")
        self.shape = VarianceMap().fit(variance, error)
        self.nu = fit_tail(error / np.sqrt(self.shape(variance))) if self.tails else math.inf
        self.scale = _scale(variance, error, self.shape, self.level, self.nu)
        self.group_scales = {}
        if groups is None:
            return self
        groups = np.asarray(groups).reshape(-1)
        if units is not None:
            units = np.asarray(units).reshape(-1)
            if units.size != groups.size:
                raise DataError(f"Recalibration.fit: {groups.size} rows but {units.size} units")
        for g in np.unique(groups):
            sel = groups == g
            if sel.sum() < MIN_GROUP_ROWS:
                continue
            own = _scale(variance[sel], error[sel], self.shape, self.level, self.nu)
            if units is not None and np.unique(units[sel]).size < min_units(self.level):
                own = max(own, self.scale)  # too few scenarios to narrow the interval
            self.group_scales[int(g)] = own
        return self

    def __call__(self, variance: np.ndarray, groups=None) -> np.ndarray:
        scale = self.scale
        if groups is not None and self.group_scales:
            lookup = np.array([self.group_scales.get(g, self.scale) for g in range(4)])
            scale = lookup[np.asarray(groups, int)]
        return scale * self.shape(variance)

    def to_dict(self) -> dict:
        return {"shape": self.shape.to_dict(), "scale": self.scale, "level": self.level,
                "group_scales": {str(k): v for k, v in self.group_scales.items()},
                "nu": None if math.isinf(self.nu) else self.nu}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> Recalibration:
        """From :meth:`to_dict`; a map saved without ``nu`` is Gaussian."""
        groups = {int(k): float(v) for k, v in d.get("group_scales", {}).items()}
        nu = d.get("nu")
        nu = math.inf if nu is None else float(nu)
        if not nu > 2:
            raise DataError(f"Recalibration: nu must exceed 2 (or be null), got {nu!r}")
        return cls(VarianceMap.from_dict(d["shape"]), float(d["scale"]), float(d["level"]),
                   groups, nu)  # fmt: skip


def prediction_matrix(est, X) -> np.ndarray:
    """X for a fitted estimator's prediction: a finite float64 (n, n_features_in_) array
    passes as it is; anything else goes through scikit-learn's ``validate_data`` (which
    converts it or raises its error). Why: ``validate_data`` costs about 0.2 ms a call,
    and the streaming sensor predicts one row per 20 ms tick, with its inputs already
    checked (measured: EF's per-tick fusion 448 → 60 µs)."""
    from sklearn.utils.validation import validate_data

    if (isinstance(X, np.ndarray) and X.dtype == np.float64 and X.ndim == 2
            and X.shape[1] == getattr(est, "n_features_in_", -1) and np.isfinite(X).all()):
        return X
    return validate_data(est, X, reset=False, dtype=np.float64)


class VarianceMixin:
    """``predict(X, return_var=)`` and ``recalibrate`` on top of ``_predict_mean_var``.

    A subclass implements ``_predict_mean_var(X) -> (beta, raw_variance)``; the raw
    variance goes through ``variance_map_`` (a :class:`Recalibration`) once
    :meth:`recalibrate` has fitted one.
    """

    def predict(self, X, return_var: bool = False):
        beta, var = self._predict_mean_var(X)
        if not return_var:
            return beta
        mapping = getattr(self, "variance_map_", None)
        return beta, (mapping(var, self.groups(X)) if mapping is not None else var)

    def predictive_nu(self) -> float:
        """ν of the predictive (Student-t), ``math.inf`` for a Gaussian one."""
        mapping = getattr(self, "variance_map_", None)
        return math.inf if mapping is None else mapping.nu

    def groups(self, X) -> np.ndarray | None:
        """Table 2's condition per row of X, where the fusion reads v_s and |a_y|."""
        est = getattr(self, "estimator", self)  # a per-row or exported form: its estimator
        return condition_groups(X, getattr(est, "columns", None))

    def recalibrate(self, X_check, y_check, level: float = 0.9, units=None):
        """Fit the documented variance map (:class:`Recalibration`) on fusion_check data;
        ``units``: the scenario of each check row (optional)."""
        beta, var = self._predict_mean_var(X_check)
        y = np.asarray(y_check, float).reshape(-1)
        if y.size != beta.size:
            raise DataError(f"recalibrate: {beta.size} rows in X_check but {y.size} in y_check")
        self.variance_map_ = Recalibration(level=level).fit(var, y - beta, self.groups(X_check),
                                                            units)  # fmt: skip
        return self

    def _calibration_state(self) -> dict | None:
        mapping = getattr(self, "variance_map_", None)
        return None if mapping is None else mapping.to_dict()

    def _set_calibration_state(self, d: dict | None) -> None:
        self.variance_map_ = None if d is None else Recalibration.from_dict(d)
