"""The interface every model of the ML branch implements (Informer*, Informer, baselines).

A model takes a batch ``{"x_enc": (N, L, 9), "x_dec": (N, B+F+1, 9)}`` of normalised
inputs (the measured β is never part of it, docs/ml.md "Decisions") and returns its outputs for
t = L … L+F, i.e. ``(N, F+1)`` tensors, in normalised target units:
``{"mu", "sigma", "nu"}`` for a Student-t model, ``{"mu"}`` for a point model.
:meth:`SideslipModel.predict` converts to SI (rad, rad²). The target scaling (mean/std of
β on the training split) lives in buffers, so it is saved with the weights.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import torch
from torch import Tensor, nn

from uahl.config import Config, Constraints, Interval
from uahl.errors import ConfigError
from uahl.ml.student_t import delta_ml, predictive_variance, student_t_nll
from uahl.signals import N_INPUTS

OutputKind = Literal["student_t", "point"]
OUTPUT_KINDS: tuple[str, ...] = ("student_t", "point")
Horizon = Literal["L", "all"]
"""Which outputs a forward pass returns: t = L only (N, 1) or t = L … L+F (N, F+1)."""


@dataclass(frozen=True)
class WindowSpec(Config):
    """Window lengths L, B, F in samples (100, 25, 5 at 50 Hz; docs/ml.md "Decisions")."""

    encoder_length: int = 100
    context_length: int = 25
    forecast_length: int = 5

    _constraints: ClassVar[Constraints] = {
        "encoder_length": [Interval(int, 1, None)],
        "context_length": [Interval(int, 0, None)],
        "forecast_length": [Interval(int, 0, None)],
    }

    def _check(self) -> None:
        if self.context_length >= self.encoder_length:
            raise ConfigError(
                f"{type(self).__name__}.context_length must be in [0, encoder_length = "
                f"{self.encoder_length}), got {self.context_length}"
            )

    @property
    def decoder_length(self) -> int:
        return self.context_length + self.forecast_length + 1

    @property
    def n_outputs(self) -> int:
        """F + 1 outputs, for t = L … L+F."""
        return self.forecast_length + 1


@dataclass
class Prediction:
    """SI predictions for t = L … L+F, each (N, F+1): β in rad, variances in rad²."""

    beta: Tensor
    variance: Tensor | None = None
    """Unclipped predictive variance ν/(ν−2)·σ² (Student-t models)."""
    delta: Tensor | None = None
    """δ_ml = min(variance, 1 deg²) (docs/ml.md "Decisions": min, not the printed max)."""
    sigma: Tensor | None = None
    nu: Tensor | None = None


class SideslipModel(nn.Module):
    """Base of all models: target scaling buffers, loss, SI prediction."""

    output: ClassVar[OutputKind] = "point"

    def __init__(self, window: WindowSpec) -> None:
        super().__init__()
        self.window = window
        self.sample_rate_hz: float | None = None
        """Rate of the training recordings (set by the trainer and by the checkpoint
        loader); predictions refuse recordings at another rate."""
        self.register_buffer("target_loc", torch.zeros(()))
        self.register_buffer("target_scale", torch.ones(()))

    def set_target_scaling(self, loc: float, scale: float) -> None:
        """β_norm = (β − loc)/scale; from the training split's statistics."""
        if not scale > 0:
            raise ValueError(f"target scale must be > 0, got {scale}")
        self.target_loc.fill_(float(loc))
        self.target_scale.fill_(float(scale))

    def check_batch(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        x_enc, x_dec = batch["x_enc"], batch["x_dec"]
        w = self.window
        for key, x, length in (
            ("x_enc", x_enc, w.encoder_length),
            ("x_dec", x_dec, w.decoder_length),
        ):
            if x.ndim != 3 or tuple(x.shape[1:]) != (length, N_INPUTS):
                raise ValueError(
                    f"{key} must have shape (N, {length}, {N_INPUTS}) (the onboard inputs "
                    f"only), got {tuple(x.shape)}"
                )
        return x_enc, x_dec

    def output_steps(self, horizon: Horizon) -> int:
        """1 for ``horizon="L"``, F+1 for ``"all"``."""
        if horizon == "L":
            return 1
        if horizon == "all":
            return self.window.n_outputs
        raise ConfigError(f"horizon must be 'L' or 'all', got {horizon!r}")

    def normalise_target(self, y: Tensor) -> Tensor:
        return (y - self.target_loc) / self.target_scale

    def sample_losses(self, out: dict[str, Tensor], y: Tensor, *, nll_beta: float = 0.0,
                      faithful: bool = False) -> Tensor:  # fmt: skip
        """Per-window loss (N,) for SI targets ``y`` (N, F+1), summed over t = L … L+F.

        Student-t: the NLL of Eq. 4; point models: the squared error. Computed in
        normalised target units (the SI NLL is this plus (F+1)·ln scale). ``nll_beta`` > 0
        (Student-t only) weights each step's NLL by its predictive variance to that power,
        held constant (β-NLL, Seitzer et al. 2022): μ's gradient then scales as
        1/Var^(1−β) instead of 1/Var, so the noisy windows (low speed, where the
        reference's noise is largest) do not learn μ slowest.

        ``faithful`` (Student-t only; Stirn et al., AISTATS 2023): μ learns by the squared
        error alone and σ, ν by the NLL with μ's gradient stopped, ``(μ − y)² +
        NLL(y | sg(μ), σ, ν)``. The mean is then the network trained for the mean, and the
        variance head cannot excuse its errors where it widens.
        """
        y_norm = self.normalise_target(y)
        if self.output != "student_t":
            return ((out["mu"] - y_norm) ** 2).sum(dim=-1)
        if faithful:
            # Every Student-t model offers σ, ν from trunk-stopped features in training
            # (Informer*'s head, the baselines' last layer), so the NLL stays out of the
            # trunk too.
            sigma = out.get("sigma_trunk_stopped", out["sigma"])
            nu = out.get("nu_trunk_stopped", out["nu"])
            nll = student_t_nll(y_norm, out["mu"].detach(), sigma, nu)
            return ((out["mu"] - y_norm) ** 2 + nll).sum(dim=-1)
        nll = student_t_nll(y_norm, out["mu"], out["sigma"], out["nu"])
        if nll_beta > 0:
            nll = nll * predictive_variance(out["sigma"], out["nu"]).detach() ** nll_beta
        return nll.sum(dim=-1)

    def point_losses(self, out: dict[str, Tensor], y: Tensor) -> Tensor:
        """Per-window squared error of μ (N,), normalised units (the point warm start)."""
        return ((out["mu"] - self.normalise_target(y)) ** 2).sum(dim=-1)

    def loss(self, out: dict[str, Tensor], y: Tensor) -> Tensor:
        """Training loss: :meth:`sample_losses` averaged over the batch."""
        return self.sample_losses(out, y).mean()

    def to_si(self, out: dict[str, Tensor]) -> Prediction:
        """Normalised outputs → SI :class:`Prediction`."""
        beta = out["mu"] * self.target_scale + self.target_loc
        if self.output != "student_t":
            return Prediction(beta=beta)
        sigma = out["sigma"] * self.target_scale
        variance = predictive_variance(sigma, out["nu"])
        if "epistemic" in out:
            # The novelty term adds to the variance; σ widens with it at the same ν, so
            # intervals and δ_ml agree: ν/(ν−2)·σ'² = aleatoric + epistemic.
            variance = variance + out["epistemic"] * self.target_scale**2
            sigma = torch.sqrt(variance * (out["nu"] - 2) / out["nu"])
        return Prediction(
            beta=beta, variance=variance, delta=delta_ml(variance), sigma=sigma, nu=out["nu"]
        )

    def predict(self, batch: dict[str, Tensor], *, horizon: Horizon = "all") -> Prediction:
        """Deterministic SI prediction (eval mode, no autograd)."""
        was_training = self.training
        self.eval()
        try:
            with torch.inference_mode():
                return self.to_si(self(batch, horizon=horizon))
        finally:
            self.train(was_training)
