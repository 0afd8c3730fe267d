"""Deep fusion (DF), paper Eq. 12: β_DF = f_DF(h), an MLP 6 → 20 → 10 → 1 with ReLU.

Training as docs/conventions.md, "Fusion": L2 loss (Eq. 12a), Adam lr 1e-3, batch 1000,
100 epochs, inputs standardised on the fit data. The target is standardised too (an affine
change of unit that leaves the L2 minimiser unchanged and keeps Adam's steps well scaled
for β in rad).

torch rather than scikit-learn's MLPRegressor: one training loop serves the paper's L2
net and the NLL variants (``loss="gaussian_nll"`` / ``"student_t_nll"``, whose last layer
has 2 or 3 outputs), which MLPRegressor cannot train. float64, a seeded generator for
the initial weights and a seeded permutation per epoch make a fit repeatable bit for bit.

Variance (beyond the paper):

* ``loss="l2"``: after the point net, a second net of the same shape (the variance head)
  is trained by Gaussian NLL on the point net's residuals r = y − f_DF(h) with the mean
  held fixed: minimise ½(ln v(h) + r²/v(h)), v = softplus(·) + ε. So v(h) is a fitted map
  from h to the expected squared residual.
* ``loss="gaussian_nll"``: outputs (μ, v), v = softplus(·) + ε, loss ½(ln v + (y−μ)²/v).
* ``loss="student_t_nll"``: outputs (μ, σ, ν), σ = softplus(·) + ε, ν = 3 + softplus(·)
  (as the ML head), variance ν/(ν−2)·σ².

The point estimate is μ in every case.

The heads (:func:`head_outputs`, :func:`mean_variance`) and the output scaling
(:func:`to_si`) are written once for torch tensors and numpy arrays: training and
``predict`` run them on torch, :class:`RowDeepFusion` (the streaming sensor's per-row
form, :func:`row_predictor`) on numpy, and :meth:`DeepFusion.torch_module` (the ONNX
graph) on torch with a softplus that onnxruntime can run in float64. Only softplus
differs between them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data
from torch import nn

from uahl.config import Constraints, Interval, Options, Predicate, positive, validate_fields
from uahl.errors import ConfigError, DataError
from uahl.fusion.calibration import VarianceMixin
from uahl.fusion.columns import ESTIMATE_COLUMNS
from uahl.fusion.scaling import ScalingMixin, is_estimate
from uahl.fusion.state import params_from_state, params_to_state
from uahl.ml.student_t import predictive_variance, student_t_nll, student_t_params

LOSSES = {"l2": 1, "l1": 1, "gaussian_nll": 2, "student_t_nll": 3}  # loss → outputs of the net
POINT_LOSSES = ("l2", "l1")  # losses with a separate variance head
EPS = 1e-6  # variance / scale floor in standardised units
Softplus = Callable  # an array library's softplus: torch's F.softplus or numpy_softplus


def numpy_softplus(x: np.ndarray) -> np.ndarray:
    """log(1 + eˣ) in numpy without overflow (torch's F.softplus to rounding)."""
    return np.logaddexp(0.0, x)


# ----------------------------------------------------------------------------- the heads
def head_outputs(raw, loss: str, softplus: Softplus = F.softplus) -> dict:
    """Net outputs (N, LOSSES[loss]) → μ and, for the NLL losses, the variance (and σ, ν
    of the Student-t head), standardised units; torch tensors or numpy arrays."""
    mu = raw[:, 0]
    if loss in POINT_LOSSES:
        return {"mu": mu}
    if loss == "gaussian_nll":
        return {"mu": mu, "var": softplus(raw[:, 1]) + EPS}
    out = student_t_params(raw, sigma_eps=EPS, softplus=softplus)  # σ, ν as the ML head
    return {**out, "var": predictive_variance(out["sigma"], out["nu"])}


def numpy_softmax(x: np.ndarray) -> np.ndarray:
    """Row-wise softmax in numpy (torch.softmax(x, dim=1) to rounding)."""
    e = np.exp(x - np.max(x, axis=1, keepdims=True))
    return e / np.sum(e, axis=1, keepdims=True)


def torch_softmax(x):
    return torch.softmax(x, dim=1)


def gate_mean(raw, beta_y, bound: float, softmax=torch_softmax, tanh=torch.tanh):
    """The gated DF's estimate, standardised units: a convex combination of the component
    estimates ``beta_y`` (N, C) with weights w = softmax of the first C net outputs, plus,
    when ``bound`` > 0, a correction bound·tanh(g) from output C + 1 (|correction| < bound):

        β_GDF = Σ_c w_c(h) β_c + b·tanh(g(h)),   w = softmax(z(h)).          (gated DF)

    The combination cannot leave [min_c β_c − b, max_c β_c + b], however far h lies
    outside the fit data. torch tensors or numpy arrays (with their softmax and tanh)."""
    n = beta_y.shape[1]
    mu = (softmax(raw[:, :n]) * beta_y).sum(1)
    if bound > 0:
        mu = mu + bound * tanh(raw[:, n])
    return mu


def variance_head(raw, softplus: Softplus = F.softplus):
    """The L2 net's variance head: v = softplus(·) + ε from its one output (N, 1)."""
    return softplus(raw[:, 0]) + EPS


def mean_variance(raw, var_raw, loss: str, softplus: Softplus = F.softplus, gate=None) -> tuple:
    """(μ, variance) in standardised units from the point net's and (L2 / L1) the variance
    head's outputs; ``gate`` = (β_y, bound, softmax, tanh) for the gated DF."""
    if gate is not None:
        return gate_mean(raw, *gate), variance_head(var_raw, softplus)
    out = head_outputs(raw, loss, softplus)
    return out["mu"], (out["var"] if var_raw is None else variance_head(var_raw, softplus))


def to_si(mu, var, y_mean: float, y_scale: float) -> tuple:
    """Standardised μ and variance → β (rad) and variance (rad²) of the fit data's unit."""
    return y_mean + y_scale * mu, y_scale**2 * var


def _mlp(n_in: int, hidden: tuple[int, ...], n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width, dtype=torch.float64), nn.ReLU()]
        n_in = width
    layers.append(nn.Linear(n_in, n_out, dtype=torch.float64))
    return nn.Sequential(*layers)


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """Run torch on one intra-op thread: a 20-10 MLP gains nothing from a thread pool, and
    on a loaded machine the pool's synchronisation made a fit ~70x slower (measured)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _build(n_in: int, hidden: tuple[int, ...], n_out: int, seed: int) -> nn.Sequential:
    """The MLP with weights from ``seed``; the global torch RNG is left as it was."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return _mlp(n_in, hidden, n_out)


def _loss(out: dict[str, torch.Tensor], y: torch.Tensor, loss: str) -> torch.Tensor:
    if loss == "l2":
        return torch.mean((out["mu"] - y) ** 2)  # Eq. 12a
    if loss == "l1":
        return torch.mean(torch.abs(out["mu"] - y))
    if loss == "gaussian_nll":
        return torch.mean(0.5 * (torch.log(out["var"]) + (y - out["mu"]) ** 2 / out["var"]))
    return torch.mean(student_t_nll(y, out["mu"], out["sigma"], out["nu"]))


def _train(net, X, y, loss_fn, *, lr, batch_size, epochs, weight_decay, seed) -> list[float]:
    """Adam on shuffled mini-batches; returns the mean loss of every epoch."""
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    rng = np.random.default_rng(seed)
    n = X.shape[0]
    history = []
    net.train()
    for _ in range(epochs):
        order = torch.from_numpy(rng.permutation(n))
        total = 0.0
        for start in range(0, n, batch_size):
            idx = order[start : start + batch_size]
            opt.zero_grad()
            value = loss_fn(net(X[idx]), y[idx])
            value.backward()
            opt.step()
            total += float(value.detach()) * idx.numel()
        history.append(total / n)
    net.eval()
    return history


class DeepFusion(ScalingMixin, VarianceMixin, RegressorMixin, BaseEstimator):
    """MLP fusion on any subset of the H columns (all columns of X are used).

    Parameters
    ----------
    hidden : tuple of int
        Hidden widths (paper: (20, 10)).
    loss : {"l2", "gaussian_nll", "student_t_nll"}
        "l2" is the paper's net; the NLL variants predict their own variance.
    lr, batch_size, epochs : Adam learning rate, mini-batch size, passes over the data.
    weight_decay : float
        Adam's L2 weight penalty (0: none, as the paper).
    variance_epochs : int or None
        Epochs of the variance head of the L2 net (None: ``epochs``).
    clip_inputs : bool
        Clip X to the fit data's per-column range first (see :mod:`uahl.fusion.scaling`).
    clip_estimates : bool
        With ``clip_inputs``, clip the β columns too (the paper's DF as first shipped);
        False lets them pass unclipped (needs ``columns``).
    log_uncertainty : bool
        The uncertainty columns enter as logs (:mod:`uahl.fusion.scaling`; needs ``columns``).
    columns : tuple of str or None
        Names of X's columns (the H columns and context, :mod:`uahl.fusion.columns`).
    gate : bool
        The gated DF: the net's outputs are the softmax logits of a convex combination of
        the β columns (:func:`gate_mean`); needs ``columns`` and an L2 or L1 loss.
    correction : float
        The gated DF's bounded correction b (rad; 0: none).
    random_state : int
        Seed of the initial weights and of the batch order.
    """

    _constraints: ClassVar[Constraints] = {
        "hidden": [Predicate(lambda h: len(h) > 0 and all(
            isinstance(w, int | np.integer) and not isinstance(w, bool) and w >= 1 for w in h),
            "a non-empty sequence of positive integers")],  # fmt: skip
        "loss": [Options(LOSSES)],
        "lr": [positive(float)],
        "batch_size": [Interval(int, 1, None)],
        "epochs": [Interval(int, 1, None)],
        "weight_decay": [Interval(float, 0, None)],
        "variance_epochs": [None, Interval(int, 1, None)],
        "clip_inputs": [bool],
        "clip_estimates": [bool],
        "log_uncertainty": [bool],
        "columns": [None, Predicate(lambda c: all(isinstance(n, str) for n in c),
                                    "a sequence of column names")],  # fmt: skip
        "gate": [bool],
        "correction": [Interval(float, 0, None)],
        "random_state": [Interval(int, 0, None)],
    }

    def __init__(
        self,
        hidden: tuple[int, ...] = (20, 10),
        loss: str = "l2",
        lr: float = 1e-3,
        batch_size: int = 1000,
        epochs: int = 100,
        weight_decay: float = 0.0,
        variance_epochs: int | None = None,
        clip_inputs: bool = True,
        clip_estimates: bool = True,
        log_uncertainty: bool = False,
        columns: tuple[str, ...] | None = None,
        gate: bool = False,
        correction: float = 0.0,
        random_state: int = 0,
    ):
        self.hidden = hidden
        self.loss = loss
        self.lr = lr
        self.batch_size = batch_size
        self.epochs = epochs
        self.weight_decay = weight_decay
        self.variance_epochs = variance_epochs
        self.clip_inputs = clip_inputs
        self.clip_estimates = clip_estimates
        self.log_uncertainty = log_uncertainty
        self.columns = columns
        self.gate = gate
        self.correction = correction
        self.random_state = random_state

    def _scaled(self, X: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(self._standardise(X))

    def estimate_indices(self) -> list[int]:
        """Positions of the β columns the gated DF combines."""
        if self.columns is None:
            raise ConfigError("DeepFusion(gate=True) needs the column names (columns=...)")
        idx = [j for j, c in enumerate(self.columns) if is_estimate(str(c))]
        if len(idx) < 2:
            raise ConfigError(f"DeepFusion(gate=True) needs two or more component estimates "
                              f"{ESTIMATE_COLUMNS}, got "
                              f"{list(self.columns)}")  # fmt: skip
        return idx

    def _n_out(self) -> int:
        if not self.gate:
            return LOSSES[self.loss]
        if self.loss not in POINT_LOSSES:
            raise ConfigError(f"DeepFusion(gate=True) takes loss in {POINT_LOSSES}, got "
                              f"{self.loss!r}")  # fmt: skip
        return len(self.estimate_indices()) + (1 if self.correction > 0 else 0)

    def _gate_inputs(self, X: np.ndarray, softmax=torch_softmax, tanh=torch.tanh):
        """(β_y, bound, softmax, tanh) of the gate on X's rows (β_y unclipped, standardised
        by y's scaling), or None for the plain DF."""
        if not self.gate:
            return None
        beta_y = (X[:, self.estimate_indices()] - self.y_mean_) / self.y_scale_
        if softmax is torch_softmax:
            beta_y = torch.from_numpy(np.ascontiguousarray(beta_y))
        return beta_y, float(self.correction) / self.y_scale_, softmax, tanh

    def fit(self, X, y):
        validate_fields(self)
        with _one_thread():
            return self._fit(X, y)

    def _fit(self, X, y):
        X, y = validate_data(self, X, y, y_numeric=True, dtype=np.float64)
        self._fit_scaling(X, y)
        Xt = self._scaled(X)
        yt = torch.from_numpy((y - self.y_mean_) / self.y_scale_)
        seed = int(self.random_state)
        hidden = tuple(int(h) for h in self.hidden)
        common = {
            "lr": self.lr,
            "batch_size": int(self.batch_size),
            "weight_decay": self.weight_decay,
        }
        self.net_ = _build(X.shape[1], hidden, self._n_out(), seed)
        gate = self._gate_inputs(X)
        if gate is None:
            target = yt
            loss_fn = lambda raw, t: _loss(head_outputs(raw, self.loss), t, self.loss)  # noqa: E731
        else:  # the batch's component estimates travel with its target
            target = torch.column_stack([yt, gate[0]])
            loss_fn = lambda raw, t: _loss(  # noqa: E731
                {"mu": gate_mean(raw, t[:, 1:], gate[1])}, t[:, 0], self.loss)
        self.loss_curve_ = _train(
            self.net_, Xt, target, loss_fn, epochs=int(self.epochs), seed=seed, **common
        )
        self.var_net_ = None
        if self.loss in POINT_LOSSES:
            with torch.no_grad():
                raw = self.net_(Xt)
                mu = raw[:, 0] if gate is None else gate_mean(raw, gate[0], gate[1])
                resid = yt - mu
            self.var_net_ = _build(X.shape[1], hidden, 1, seed + 1)
            epochs = self.epochs if self.variance_epochs is None else self.variance_epochs
            self.variance_loss_curve_ = _train(
                self.var_net_,
                Xt,
                resid,
                _residual_nll,
                epochs=int(epochs),
                seed=seed + 1,
                **common,
            )
        self.variance_map_ = None
        return self

    def _predict_mean_var(self, X):
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64)
        Xt = self._scaled(X)
        with torch.no_grad(), _one_thread():
            var_raw = None if self.var_net_ is None else self.var_net_(Xt)
            mu, var = mean_variance(self.net_(Xt), var_raw, self.loss,
                                    gate=self._gate_inputs(X))  # fmt: skip
        return to_si(mu.numpy(), var.numpy(), self.y_mean_, self.y_scale_)

    def torch_module(self, softplus: Softplus = F.softplus) -> nn.Module:
        """The prediction before the variance map as one float64 torch module,
        X (N, k) → (β, raw variance): for tracing into ONNX with an exportable softplus."""
        check_is_fitted(self)
        return _DeepFusionModule(self, softplus).eval()

    # persistence -----------------------------------------------------------------------
    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        check_is_fitted(self)
        params = params_to_state(self.get_params())
        meta = {
            "params": params,
            "n_features_in_": int(self.n_features_in_),
            **self._scaling_state()[0],
            "loss_curve_": list(self.loss_curve_),
            "variance_loss_curve_": list(getattr(self, "variance_loss_curve_", [])),
            "variance_map_": self._calibration_state(),
        }
        arrays = dict(self._scaling_state()[1])
        for prefix, net in (("net_", self.net_), ("var_net_", self.var_net_)):
            if net is not None:
                arrays.update({f"{prefix}.{k}": v.numpy() for k, v in net.state_dict().items()})
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict, arrays: dict[str, np.ndarray]) -> DeepFusion:
        params = params_from_state(meta["params"])
        est = cls(**params)
        est.n_features_in_ = int(meta["n_features_in_"])
        est._set_scaling_state(meta, arrays)
        est.loss_curve_ = list(meta["loss_curve_"])
        point = est.loss in POINT_LOSSES
        if point:
            est.variance_loss_curve_ = list(meta["variance_loss_curve_"])
        est.net_ = _load_net(arrays, "net_", est.n_features_in_, params["hidden"], est._n_out())
        est.var_net_ = (
            _load_net(arrays, "var_net_", est.n_features_in_, params["hidden"], 1)
            if point
            else None
        )
        est._set_calibration_state(meta["variance_map_"])
        return est


def _residual_nll(raw: torch.Tensor, resid: torch.Tensor) -> torch.Tensor:
    """Gaussian NLL of the L2 net's residuals with the mean held at 0 (the variance head)."""
    var = variance_head(raw)
    return torch.mean(0.5 * (torch.log(var) + resid**2 / var))


def _load_net(arrays, prefix, n_in, hidden, n_out) -> nn.Sequential:
    net = _mlp(n_in, tuple(int(h) for h in hidden), n_out)
    state = {
        k[len(prefix) + 1 :]: torch.from_numpy(np.array(v, np.float64))
        for k, v in arrays.items()
        if k.startswith(prefix + ".")
    }
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:  # a saved net of another shape
        raise DataError(f"DeepFusion: the saved {prefix.rstrip('_')} does not have the "
                        f"{n_in} inputs and {n_out} outputs this version builds (a sensor "
                        "fitted by an earlier version, whose gated DF also combined "
                        "beta_gap: fit it again)") from exc
    net.eval()
    return net


# ----------------------------------------------------------------------------- other forms
def _buffer(values) -> torch.Tensor:
    return torch.from_numpy(np.asarray(values, dtype=np.float64))


class _DeepFusionModule(nn.Module):
    """:meth:`DeepFusion._predict_mean_var` as a torch module (clip, scaling, nets, heads)."""

    def __init__(self, est: DeepFusion, softplus: Softplus) -> None:
        super().__init__()
        self.net, self.var_net = est.net_, est.var_net_
        self.loss, self.softplus = est.loss, softplus
        self.y = (float(est.y_mean_), float(est.y_scale_))
        self.clip = bool(est.clip_inputs)
        self.register_buffer("x_mean", _buffer(est.x_mean_))
        self.register_buffer("x_scale", _buffer(est.x_scale_))
        mask = est._log_mask()
        self.log = bool(mask.any())
        if self.log:  # as ScalingMixin._transform: ln(max(u, 0) + u0) of the δ columns
            self.register_buffer("log_mask", torch.from_numpy(mask))
            self.register_buffer("log_floor", _buffer(np.where(mask, est.x_log_floor_, 1.0)))
        if self.clip:  # as ScalingMixin._standardise: X clipped to the fit data's range first
            self.register_buffer("x_min", _buffer(est.x_min_))
            self.register_buffer("x_max", _buffer(est.x_max_))
        self.gate = bool(est.gate)
        if self.gate:
            self.estimates = est.estimate_indices()
            self.bound = float(est.correction) / self.y[1]

    def forward(self, x):
        raw_x = x
        if self.log:
            logged = torch.log(torch.clamp(x, min=0.0) + self.log_floor)
            x = torch.where(self.log_mask, logged, x)
        if self.clip:
            x = torch.minimum(torch.maximum(x, self.x_min), self.x_max)
        xs = (x - self.x_mean) / self.x_scale
        var_raw = None if self.var_net is None else self.var_net(xs)
        gate = None
        if self.gate:
            beta_y = (raw_x[:, self.estimates] - self.y[0]) / self.y[1]
            gate = (beta_y, self.bound, torch_softmax, torch.tanh)
        mu, var = mean_variance(self.net(xs), var_raw, self.loss, self.softplus, gate=gate)
        return to_si(mu, var, *self.y)


class RowDeepFusion(VarianceMixin):
    """:class:`DeepFusion`'s prediction in numpy (float64), for one row at a time.

    The same scaling, heads and variance map as ``DeepFusion.predict`` (the functions
    above, on numpy), with the nets as numpy weights and without ``predict``'s per-call
    input validation and torch dispatch, which cost ~10× the arithmetic of a 20-10 MLP
    on one row. Equal to ``predict`` to rounding (tests/test_fusion_deep.py).
    """

    def __init__(self, est: DeepFusion) -> None:
        check_is_fitted(est)
        self.estimator, self.loss = est, est.loss
        self._y = (float(est.y_mean_), float(est.y_scale_))
        self._net = _numpy_layers(est.net_)
        self._var_net = None if est.var_net_ is None else _numpy_layers(est.var_net_)

    @property
    def variance_map_(self):
        return self.estimator.variance_map_

    def _predict_mean_var(self, X):
        X = np.asarray(X, dtype=np.float64)
        xs = self.estimator._standardise(X)
        var_raw = None if self._var_net is None else _numpy_forward(self._var_net, xs)
        gate = self.estimator._gate_inputs(X, numpy_softmax, np.tanh)
        mu, var = mean_variance(_numpy_forward(self._net, xs), var_raw, self.loss,
                                numpy_softplus, gate=gate)  # fmt: skip
        return to_si(mu, var, *self._y)


def row_predictor(est):
    """The per-row form of a fitted fusion: :class:`RowDeepFusion` for DF, a cross-fit's
    ``row_form()``, else itself."""
    if hasattr(est, "row_form"):
        return est.row_form()
    return RowDeepFusion(est) if isinstance(est, DeepFusion) else est


def _numpy_layers(net: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    """(Wᵀ, b) of each Linear of a Linear/ReLU stack (what :func:`_mlp` builds)."""
    layers = [m for m in net if isinstance(m, nn.Linear)]
    if len(layers) * 2 - 1 != len(net) or not all(
        isinstance(m, nn.ReLU) for m in net if not isinstance(m, nn.Linear)
    ):
        raise ConfigError("DeepFusion net is not the Linear/ReLU stack of _mlp")
    return [(m.weight.detach().double().numpy().T.copy(),
             m.bias.detach().double().numpy().copy()) for m in layers]  # fmt: skip


def _numpy_forward(layers, x: np.ndarray) -> np.ndarray:
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)  # ReLU
    return x
