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
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data
from torch import nn

from uahl.errors import ConfigError
from uahl.fusion.calibration import VarianceMixin
from uahl.fusion.scaling import ScalingMixin

LOSSES = {"l2": 1, "gaussian_nll": 2, "student_t_nll": 3}  # loss → outputs of the net
_EPS = 1e-6  # variance / scale floor in standardised units
_NU_MIN = 3.0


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


def _student_t_nll(y, mu, sigma, nu):
    z2 = ((y - mu) / sigma) ** 2
    return (
        torch.lgamma(nu / 2)
        - torch.lgamma((nu + 1) / 2)
        + torch.log(sigma)
        + 0.5 * torch.log(nu * math.pi)
        + (nu + 1) / 2 * torch.log1p(z2 / nu)
    )


def _heads(raw: torch.Tensor, loss: str) -> dict[str, torch.Tensor]:
    """Net outputs → mean and variance (standardised units)."""
    mu = raw[:, 0]
    if loss == "l2":
        return {"mu": mu}
    if loss == "gaussian_nll":
        return {"mu": mu, "var": F.softplus(raw[:, 1]) + _EPS}
    sigma = F.softplus(raw[:, 1]) + _EPS
    nu = _NU_MIN + F.softplus(raw[:, 2])
    return {"mu": mu, "sigma": sigma, "nu": nu, "var": nu / (nu - 2) * sigma**2}


def _loss(out: dict[str, torch.Tensor], y: torch.Tensor, loss: str) -> torch.Tensor:
    if loss == "l2":
        return torch.mean((out["mu"] - y) ** 2)  # Eq. 12a
    if loss == "gaussian_nll":
        return torch.mean(0.5 * (torch.log(out["var"]) + (y - out["mu"]) ** 2 / out["var"]))
    return torch.mean(_student_t_nll(y, out["mu"], out["sigma"], out["nu"]))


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
    random_state : int
        Seed of the initial weights and of the batch order.
    """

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
        self.random_state = random_state

    def _check_params(self) -> None:
        if self.loss not in LOSSES:
            raise ConfigError(f"DeepFusion.loss must be one of {sorted(LOSSES)}, got {self.loss!r}")
        for name in ("batch_size", "epochs"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or value < 1:
                raise ConfigError(f"DeepFusion.{name} must be a positive integer, got {value!r}")

    def _scaled(self, X: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(self._standardise(X))

    def fit(self, X, y):
        self._check_params()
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
        self.net_ = _build(X.shape[1], hidden, LOSSES[self.loss], seed)
        self.loss_curve_ = _train(
            self.net_,
            Xt,
            yt,
            lambda raw, t: _loss(_heads(raw, self.loss), t, self.loss),
            epochs=int(self.epochs),
            seed=seed,
            **common,
        )
        self.var_net_ = None
        if self.loss == "l2":
            with torch.no_grad():
                resid = yt - self.net_(Xt)[:, 0]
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
            out = _heads(self.net_(Xt), self.loss)
            var = out["var"] if self.var_net_ is None else _softplus_var(self.var_net_(Xt))
        beta = self.y_mean_ + self.y_scale_ * out["mu"].numpy()
        return beta, self.y_scale_**2 * var.numpy()

    # persistence -----------------------------------------------------------------------
    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        check_is_fitted(self)
        params = self.get_params()
        params["hidden"] = [int(h) for h in params["hidden"]]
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
        params = dict(meta["params"])
        params["hidden"] = tuple(params["hidden"])
        est = cls(**params)
        est.n_features_in_ = int(meta["n_features_in_"])
        est._set_scaling_state(meta, arrays)
        est.loss_curve_ = list(meta["loss_curve_"])
        if est.loss == "l2":
            est.variance_loss_curve_ = list(meta["variance_loss_curve_"])
        est.net_ = _load_net(arrays, "net_", est.n_features_in_, params["hidden"], LOSSES[est.loss])
        est.var_net_ = (
            _load_net(arrays, "var_net_", est.n_features_in_, params["hidden"], 1)
            if est.loss == "l2"
            else None
        )
        est._set_calibration_state(meta["variance_map_"])
        return est


def _softplus_var(raw: torch.Tensor) -> torch.Tensor:
    return F.softplus(raw[:, 0]) + _EPS


def _residual_nll(raw: torch.Tensor, resid: torch.Tensor) -> torch.Tensor:
    """Gaussian NLL of the L2 net's residuals with the mean held at 0 (the variance head)."""
    var = _softplus_var(raw)
    return torch.mean(0.5 * (torch.log(var) + resid**2 / var))


def _load_net(arrays, prefix, n_in, hidden, n_out) -> nn.Sequential:
    net = _mlp(n_in, tuple(int(h) for h in hidden), n_out)
    state = {
        k[len(prefix) + 1 :]: torch.from_numpy(np.array(v, np.float64))
        for k, v in arrays.items()
        if k.startswith(prefix + ".")
    }
    net.load_state_dict(state)
    net.eval()
    return net
