"""Gaussian-mixture regression fusion (GF), paper Eq. 13: β_GF = argmax_y p(y | h).

A Gaussian mixture on the joint z = (h, y) is fitted by EM (scikit-learn's
``GaussianMixture``, full covariances) on standardised data (each column of h and y
centred and scaled by its fit-data mean and standard deviation, so that ``reg_covar``
means the same for β in rad and δ in rad²). Conditioning (vectorised numpy) gives again
a mixture, with

    w_k(h) ∝ π_k N(h; μ_h,k, Σ_hh,k),   m_k(h) = μ_y,k + Σ_yh,k Σ_hh,k⁻¹ (h − μ_h,k),
    s_k²   = Σ_yy,k − Σ_yh,k Σ_hh,k⁻¹ Σ_hy,k,

conditional mean Σ w_k m_k and variance Σ w_k (s_k² + m_k²) − mean². The MAP (Eq. 13)
is a mode of this 1-D mixture: every mode lies in [min m_k, max m_k]; the mean-shift
fixed point y ← Σ r_k m_k/s_k² ÷ Σ r_k/s_k² (r_k the responsibilities at y) climbs to a
mode from each start m_k (Carreira-Perpiñán 2000); Newton steps on ln p replace it where
they climb faster, and the start with the highest density wins.

Variance returned with the MAP (beyond the paper): the conditional second moment about
the MAP, E[(y − β_GF)² | h] = variance + (mean − β_GF)², the expected squared error of
the estimate under the model (equal to the conditional variance where mean = MAP).

Number of components: ``n_components`` an int, or "auto": chosen among ``candidates``
on fusion_check data when ``fit(X, y, X_check=, y_check=)`` gets it (see
:func:`select_components`), else by BIC of the joint on the fit data. The check score is
``selection``: ``"log_likelihood"``, the mean conditional ln p(y | h) (the first rule;
noisy: on the default benchmark it ranked K = 1, 2, 3, 4, 6, 8 as −5.03, 0.007, −0.047,
−2.75, −0.48, 0.28 with one EM start each), or ``"crps"``, the CRPS of the estimate with
its variance recalibrated on the check data (a point-and-interval score; lower is
better, stored negated so that the highest score wins). ``n_init`` EM starts per size.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from scipy.special import logsumexp
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.mixture import GaussianMixture
from sklearn.utils.validation import check_is_fitted, validate_data

from uahl.config import Constraints, Interval, Options, Predicate, validate_fields
from uahl.errors import DataError
from uahl.fusion.calibration import Recalibration, VarianceMixin, prediction_matrix
from uahl.fusion.scaling import ScalingMixin
from uahl.fusion.state import params_from_state, params_to_state
from uahl.metrics import gaussian_crps

_LOG_2PI = math.log(2.0 * math.pi)
_CHUNK = 8192
_MODE_ITERS = 100
_MODE_BLOCK = 512  # rows per block of the mode search (its own component count)


class ConditionalParams:
    """Per-component quantities of p(y | h) that do not depend on h (standardised units)."""

    def __init__(self, weights: np.ndarray, means: np.ndarray, covariances: np.ndarray):
        d = means.shape[1] - 1
        s_hh = covariances[:, :d, :d]
        s_yh = covariances[:, d, :d]
        chol = np.linalg.cholesky(s_hh)  # (K, d, d)
        eye = np.broadcast_to(np.eye(d), s_hh.shape)
        self.chol_inv = np.linalg.solve(chol, eye)  # L⁻¹, so Σ_hh⁻¹ = L⁻ᵀ L⁻¹
        self.log_det = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
        self.gain = np.linalg.solve(s_hh, s_yh[:, :, None])[:, :, 0]  # Σ_hh⁻¹ Σ_hy, (K, d)
        self.var = covariances[:, d, d] - np.einsum("kd,kd->k", s_yh, self.gain)
        self.log_weights = np.log(weights)
        self.mu_h, self.mu_y, self.d = means[:, :d], means[:, d], d

    def condition(self, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, d) standardised h → log weights (N, K) and means (N, K) of p(y | h)."""
        diff = H[:, None, :] - self.mu_h[None]  # (N, K, d)
        z = np.einsum("kij,nkj->nki", self.chol_inv, diff)
        log_w = self.log_weights - 0.5 * (np.sum(z**2, axis=2) + self.log_det + self.d * _LOG_2PI)
        log_w -= logsumexp(log_w, axis=1, keepdims=True)
        means = self.mu_y + np.einsum("kd,nkd->nk", self.gain, diff)
        return log_w, means


def _lse(a: np.ndarray, axis: int) -> np.ndarray:
    """log Σ exp along ``axis`` (numpy; scipy's logsumexp costs more per call here)."""
    top = np.max(a, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    return np.log(np.sum(np.exp(a - top), axis=axis)) + np.squeeze(top, axis=axis)


def _log_components(y: np.ndarray, log_w, means, var) -> np.ndarray:
    """ln(w_k N(y; m_k, s_k²)) for y (N, S) and log_w, means, var (N, K) → (N, S, K)."""
    r = y[:, :, None] - means[:, None, :]
    v = var[:, None, :]
    return log_w[:, None, :] - 0.5 * (r**2 / v + np.log(v) + _LOG_2PI)


def _mode_step(y, log_w, means, var):
    """One safeguarded ascent step on ln p from every start y (N, S); returns new y, ln p.

    Newton where ln p is concave and Newton climbs (quadratic convergence near a mode),
    else the mean-shift fixed point, which never descends (Carreira-Perpiñán 2000).
    """
    prec = 1.0 / var  # (N, K)
    lc = _log_components(y, log_w, means, var)
    logp = _lse(lc, axis=2)
    r = np.exp(lc - logp[:, :, None])  # responsibilities (N, S, K)
    shift = np.einsum("nsk,nk->ns", r, prec * means) / np.einsum("nsk,nk->ns", r, prec)
    g_k = (means[:, None, :] - y[:, :, None]) * prec[:, None, :]
    g = np.sum(r * g_k, axis=2)  # d ln p / dy
    h = np.sum(r * (g_k**2 - prec[:, None, :]), axis=2) - g**2  # d² ln p / dy²
    newton = np.where(h < 0, y - g / np.where(h < 0, h, -1.0), shift)
    logp_newton = _lse(_log_components(newton, log_w, means, var), axis=2)
    logp_shift = _lse(_log_components(shift, log_w, means, var), axis=2)
    take_newton = logp_newton >= logp_shift
    return np.where(take_newton, newton, shift), np.where(take_newton, logp_newton, logp_shift)


def _heaviest(log_w, means, var, mass: float = 1e-12):
    """Per row, the fewest heaviest components that hold all but ``mass`` of the weight
    (the same count for every row of the block). The dropped density is below
    mass / (√(2π)·min s_k) everywhere, so the mode does not move measurably, and the
    search costs O(M²) instead of O(K²) per row."""
    order = np.argsort(-log_w, axis=1)
    log_w, means, var = (np.take_along_axis(a, order, axis=1) for a in (log_w, means, var))
    cum = np.cumsum(np.exp(log_w), axis=1)
    m = min(int(np.max(np.sum(cum < 1.0 - mass, axis=1))) + 1, log_w.shape[1])
    return log_w[:, :m], means[:, :m], var[:, :m]


def _mode_block(log_w, means, var) -> np.ndarray:
    log_w, means, var = _heaviest(log_w, means, var)
    y = means.copy()  # one start per kept component, (N, S)
    logp = _lse(_log_components(y, log_w, means, var), axis=2)
    active = np.arange(y.shape[0])
    for _ in range(_MODE_ITERS):
        a = active
        y_new, lp = _mode_step(y[a], log_w[a], means[a], var[a])
        moved = np.max(np.abs(y_new - y[a]) / (1.0 + np.abs(y[a])), axis=1)
        y[a], logp[a] = y_new, lp
        active = a[moved >= 1e-12]
        if active.size == 0:
            break
    return y[np.arange(y.shape[0]), np.argmax(logp, axis=1)]


def mixture_mode(log_w: np.ndarray, means: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Global mode of each row's 1-D mixture Σ_k w_k N(y; m_k, s_k²), vectorised.

    log_w and means are (N, K), var is (K,) or (N, K). Starts at every m_k (every mode
    lies in [min m_k, max m_k]) of the components that carry weight, climbs with
    :func:`_mode_step` until no start of a row moves by more than 1e-12·(1 + |y|) (rows
    that have converged drop out), and returns the end point of highest density.
    """
    var = np.broadcast_to(var, means.shape)
    out = np.empty(means.shape[0])
    for start in range(0, means.shape[0], _MODE_BLOCK):
        sl = slice(start, start + _MODE_BLOCK)
        out[sl] = _mode_block(log_w[sl], means[sl], var[sl])
    return out


class GaussianMixtureFusion(ScalingMixin, VarianceMixin, RegressorMixin, BaseEstimator):
    """GMR fusion on any subset of the H columns (all columns of X are used).

    Parameters
    ----------
    n_components : int or "auto"
        Mixture size, or chosen among ``candidates`` (see the module docstring).
    candidates : tuple of int
        Sizes tried by "auto".
    reg_covar : float
        Added to the covariance diagonals in EM (standardised units).
    max_iter, n_init, tol : EM settings of ``GaussianMixture``.
    clip_inputs : bool
        Clip X to the fit data's per-column range first (see :mod:`uahl.fusion.scaling`).
    clip_estimates, log_uncertainty, columns :
        As :class:`uahl.fusion.DeepFusion` (:mod:`uahl.fusion.scaling`).
    selection : {"log_likelihood", "crps"}
        The check score that chooses the size (module docstring).
    random_state : int or None
        Seed of EM's initialisation.
    """

    _constraints: ClassVar[Constraints] = {
        "n_components": [Options(("auto",)), Interval(int, 1, None)],
        "candidates": [Predicate(lambda c: len(c) > 0 and all(
            isinstance(k, int | np.integer) and not isinstance(k, bool) and k >= 1 for k in c),
            "a non-empty sequence of positive integers")],  # fmt: skip
        "reg_covar": [Interval(float, 0, None)],
        "max_iter": [Interval(int, 1, None)],
        "n_init": [Interval(int, 1, None)],
        "tol": [Interval(float, 0, None)],
        "clip_inputs": [bool],
        "clip_estimates": [bool],
        "log_uncertainty": [bool],
        "columns": [None, Predicate(lambda c: all(isinstance(n, str) for n in c),
                                    "a sequence of column names")],  # fmt: skip
        "selection": [Options(("log_likelihood", "crps"))],
        "random_state": [None, Interval(int, 0, None)],
    }

    def __init__(
        self,
        n_components: int | str = "auto",
        candidates: tuple[int, ...] = (1, 2, 3, 4, 6, 8, 12, 16),
        reg_covar: float = 1e-6,
        max_iter: int = 200,
        n_init: int = 1,
        tol: float = 1e-4,
        clip_inputs: bool = True,
        clip_estimates: bool = True,
        log_uncertainty: bool = False,
        columns: tuple[str, ...] | None = None,
        selection: str = "log_likelihood",
        random_state: int = 0,
    ):
        self.clip_estimates = clip_estimates
        self.log_uncertainty = log_uncertainty
        self.columns = columns
        self.selection = selection
        self.n_components = n_components
        self.candidates = candidates
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_init = n_init
        self.tol = tol
        self.clip_inputs = clip_inputs
        self.random_state = random_state

    # fitting ---------------------------------------------------------------------------
    def _mixture(self, k: int) -> GaussianMixture:
        return GaussianMixture(
            n_components=k,
            covariance_type="full",
            reg_covar=self.reg_covar,
            max_iter=self.max_iter,
            n_init=self.n_init,
            tol=self.tol,
            random_state=self.random_state,
        )

    def _joint(self, X: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.column_stack([self._standardise(X), (y - self.y_mean_) / self.y_scale_])

    def _fit_k(self, Z: np.ndarray, k: int) -> None:
        gm = self._mixture(k).fit(Z)
        self.weights_, self.means_, self.covariances_ = gm.weights_, gm.means_, gm.covariances_
        self.converged_, self.n_iter_ = bool(gm.converged_), int(gm.n_iter_)
        self.n_components_ = k
        self._cond = ConditionalParams(self.weights_, self.means_, self.covariances_)

    def fit(self, X, y, X_check=None, y_check=None):
        validate_fields(self)
        X, y = validate_data(self, X, y, y_numeric=True, dtype=np.float64)
        self._fit_scaling(X, y)
        Z = self._joint(X, y)
        if self.n_components != "auto":
            self._fit_k(Z, int(self.n_components))
            self.selection_scores_ = {}
        else:
            candidates = [int(k) for k in self.candidates if k <= X.shape[0]]
            if not candidates:
                raise DataError(f"GaussianMixtureFusion: {X.shape[0]} samples, too few to fit")
            self.selection_scores_ = {}
            best = None
            for k in candidates:
                self._fit_k(Z, k)
                if X_check is not None and self.selection == "crps":
                    score = -self._check_crps(X_check, y_check)
                elif X_check is not None:
                    score = float(np.mean(self.conditional_log_likelihood(X_check, y_check)))
                else:  # BIC of the joint: lower is better, so store its negative
                    score = -float(self._mixture_from_params().bic(Z))
                self.selection_scores_[k] = score
                if best is None or score > best[0]:
                    best = (score, k, self.weights_, self.means_, self.covariances_)
                    best_em = (self.converged_, self.n_iter_)
            _, k, w, m, c = best
            self.weights_, self.means_, self.covariances_ = w, m, c
            self.converged_, self.n_iter_ = best_em
            self.n_components_ = k
            self._cond = ConditionalParams(w, m, c)
        self.variance_map_ = None
        return self

    def _check_crps(self, X_check, y_check) -> float:
        """CRPS (rad) on the check rows of the estimate with its variance recalibrated there."""
        beta, var = self._predict_mean_var(X_check)
        y = np.asarray(y_check, float).reshape(-1)
        return gaussian_crps(beta, Recalibration(tails=False).fit(var, y - beta)(var), y)

    def _mixture_from_params(self) -> GaussianMixture:
        gm = self._mixture(len(self.weights_))
        gm.weights_, gm.means_, gm.covariances_ = self.weights_, self.means_, self.covariances_
        chol = np.linalg.cholesky(self.covariances_)
        eye = np.broadcast_to(np.eye(chol.shape[1]), chol.shape)
        gm.precisions_cholesky_ = np.transpose(np.linalg.solve(chol, eye), (0, 2, 1))
        gm.precisions_ = np.einsum("kij,klj->kil", gm.precisions_cholesky_, gm.precisions_cholesky_)
        return gm

    # conditioning ----------------------------------------------------------------------
    def conditional(self, X) -> dict[str, np.ndarray]:
        """p(y | h) per row, in rad: ``map`` (Eq. 13), ``mean``, ``variance`` of the mixture,
        and its ``weights``, ``means`` (N, K) and ``variances`` (K,)."""
        check_is_fitted(self)
        X = prediction_matrix(self, X)
        H = self._standardise(X)
        c = self._cond
        parts = {"map": [], "mean": [], "variance": [], "weights": [], "means": []}
        for start in range(0, H.shape[0], _CHUNK):
            log_w, means = c.condition(H[start : start + _CHUNK])
            w = np.exp(log_w)
            mean = np.sum(w * means, axis=1)
            parts["mean"].append(mean)
            parts["variance"].append(
                np.maximum(np.sum(w * (c.var + means**2), axis=1) - mean**2, 0)
            )
            parts["map"].append(mixture_mode(log_w, means, c.var))
            parts["weights"].append(w)
            parts["means"].append(means)
        s, m = self.y_scale_, self.y_mean_
        out = {k: np.concatenate(v) if v else np.empty((0,)) for k, v in parts.items()}
        return {
            "map": m + s * out["map"],
            "mean": m + s * out["mean"],
            "variance": s**2 * out["variance"],
            "weights": out["weights"],
            "means": m + s * out["means"],
            "variances": s**2 * c.var,
        }

    def conditional_log_likelihood(self, X, y) -> np.ndarray:
        """ln p(y | h) per row (y in rad; the density is per rad)."""
        check_is_fitted(self)
        X = prediction_matrix(self, X)
        y = np.asarray(y, float).reshape(-1)
        if y.size != X.shape[0]:
            raise DataError(f"{X.shape[0]} rows in X but {y.size} in y")
        H = self._standardise(X)
        log_w, means = self._cond.condition(H)
        yz = ((y - self.y_mean_) / self.y_scale_)[:, None]
        lp = logsumexp(
            _log_components(yz, log_w, means, np.broadcast_to(self._cond.var, means.shape))[
                :, 0, :
            ],
            axis=1,
        )
        return lp - math.log(self.y_scale_)

    def _predict_mean_var(self, X):
        c = self.conditional(X)
        return c["map"], c["variance"] + (c["mean"] - c["map"]) ** 2

    # persistence -----------------------------------------------------------------------
    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        check_is_fitted(self)
        params = params_to_state(self.get_params())
        meta = {
            "params": params,
            "n_features_in_": int(self.n_features_in_),
            "n_components_": int(self.n_components_),
            **self._scaling_state()[0],
            "converged_": self.converged_,
            "n_iter_": self.n_iter_,
            "selection_scores_": {str(k): v for k, v in self.selection_scores_.items()},
            "variance_map_": self._calibration_state(),
        }
        arrays = {
            **self._scaling_state()[1],
            "weights_": self.weights_,
            "means_": self.means_,
            "covariances_": self.covariances_,
        }
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> GaussianMixtureFusion:
        params = params_from_state(meta["params"])
        est = cls(**params)
        est.n_features_in_ = int(meta["n_features_in_"])
        est.n_components_ = int(meta["n_components_"])
        est._set_scaling_state(meta, arrays)
        est.converged_, est.n_iter_ = bool(meta["converged_"]), int(meta["n_iter_"])
        est.selection_scores_ = {int(k): float(v) for k, v in meta["selection_scores_"].items()}
        for name in ("weights_", "means_", "covariances_"):
            setattr(est, name, np.asarray(arrays[name], np.float64))
        est._cond = ConditionalParams(est.weights_, est.means_, est.covariances_)
        est._set_calibration_state(meta["variance_map_"])
        return est


def select_components(
    X_fit, y_fit, X_check, y_check, candidates=(1, 2, 3, 4, 6, 8, 12, 16), **params
) -> tuple[int, dict[int, float]]:
    """The mixture size with the highest mean ln p(y | h) on the check data, and all scores."""
    est = GaussianMixtureFusion(n_components="auto", candidates=tuple(candidates), **params)
    est.fit(X_fit, y_fit, X_check=X_check, y_check=y_check)
    return est.n_components_, dict(est.selection_scores_)
