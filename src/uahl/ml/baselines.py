"""Data-driven baselines (paper "Baselines"; reconstructions, as no code was published:
docs/ml.md, "Decisions"): Dynamic Neural Network, ANN-SSE and RANN.

All see the same windows as Informer* (only the encoder window ``x_enc``, i.e. the
onboard inputs up to and including t = L; β is never an input) and predict t = L … L+F.
``output="point"`` (the default, as the paper) gives a point estimate trained with MSE;
``output="student_t"`` widens the last layer to (μ, σ, ν) per step, trained by the
Student-t NLL of Eq. 4 like Informer*, so any baseline can supply (β_ml, δ_ml) to the
fusion. Sizes live in the typed configs below.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor, nn

from uahl.config import Constraints, Interval, Options, positive
from uahl.errors import ConfigError
from uahl.ml.dropout import Dropout
from uahl.ml.interface import OUTPUT_KINDS, Horizon, OutputKind, SideslipModel, WindowSpec
from uahl.ml.student_t import student_t_params
from uahl.signals import N_INPUTS

_UNIT_DROPOUT = [Interval(float, 0.0, 1.0, closed="left")]
_AT_LEAST_ONE = [Interval(int, 1, None)]


@dataclass(frozen=True)
class PointModelConfig(WindowSpec):
    """What the three baselines share: training defaults (lr 1e-3; their papers give
    none) and the output head (``point`` or ``student_t``)."""

    learning_rate: float = 1e-3
    batch_size: int = 128
    epochs: int = 20
    output: OutputKind = "point"
    sigma_eps: float = 1e-3
    mirror: bool = False
    """Make the model left/right mirror-symmetric (:mod:`uahl.ml.symmetry`)."""

    _constraints: ClassVar[Constraints] = {
        **WindowSpec._constraints,
        "mirror": [bool],
        "learning_rate": [positive()],
        "batch_size": _AT_LEAST_ONE,
        "epochs": _AT_LEAST_ONE,
        "output": [Options(OUTPUT_KINDS)],
        "sigma_eps": [positive()],
    }


@dataclass(frozen=True)
class DNNConfig(PointModelConfig):
    """Dynamic Neural Network: FFN on a tapped delay line of the last ``taps`` steps."""

    taps: int = 10
    hidden: tuple[int, ...] = (64, 64)
    dropout: float = 0.0

    _constraints: ClassVar[Constraints] = {
        **PointModelConfig._constraints,
        "taps": _AT_LEAST_ONE,
        "dropout": _UNIT_DROPOUT,
    }

    def __post_init__(self) -> None:
        try:
            hidden = tuple(int(h) for h in self.hidden)
        except (TypeError, ValueError):
            raise ConfigError(
                f"DNNConfig.hidden must be two layer sizes, got {self.hidden!r}"
            ) from None
        object.__setattr__(self, "hidden", hidden)
        super().__post_init__()

    def _check(self) -> None:
        super()._check()
        if self.taps > self.encoder_length:
            raise ConfigError(
                f"DNNConfig.taps must be <= encoder_length = {self.encoder_length}, got {self.taps}"
            )
        if len(self.hidden) != 2 or any(h < 1 for h in self.hidden):
            raise ConfigError(f"DNNConfig.hidden must be two sizes >= 1, got {self.hidden!r}")


@dataclass(frozen=True)
class ANNSSEConfig(PointModelConfig):
    """ANN-SSE: 2-layer LSTM over the window, last hidden state → β."""

    hidden: int = 64
    layers: int = 2
    dropout: float = 0.0

    _constraints: ClassVar[Constraints] = {
        **PointModelConfig._constraints,
        "hidden": _AT_LEAST_ONE,
        "layers": _AT_LEAST_ONE,
        "dropout": _UNIT_DROPOUT,
    }


@dataclass(frozen=True)
class RANNConfig(PointModelConfig):
    """RANN: input projection → GRU over the window → MLP head on the last state."""

    projection: int = 32
    hidden: int = 64
    head_hidden: int = 32
    layers: int = 1

    _constraints: ClassVar[Constraints] = {
        **PointModelConfig._constraints,
        "projection": _AT_LEAST_ONE,
        "hidden": _AT_LEAST_ONE,
        "head_hidden": _AT_LEAST_ONE,
        "layers": _AT_LEAST_ONE,
    }


class _Baseline(SideslipModel):
    """Output head of the baselines: the last layer gives F+1 values (point) or
    3·(F+1) raw values that become (μ, σ, ν) per step (Student-t)."""

    def __init__(self, config: PointModelConfig) -> None:
        super().__init__(config)
        self.config = config
        self.output = config.output  # instance attribute shadows the class default

    def head_width(self) -> int:
        n = self.config.n_outputs
        return 3 * n if self.output == "student_t" else n

    def last_layer_outputs(self, features: Tensor, last: nn.Linear, horizon: Horizon
                           ) -> dict[str, Tensor]:  # fmt: skip
        """The last layer on the penultimate ``features``; in training, a Student-t model
        also gives σ, ν from the features with their gradient stopped, so that the faithful
        loss trains them without the NLL reaching the trunk (as Informer*'s head does)."""
        out = self.outputs(last(features), horizon)
        if self.output == "student_t" and self.training and torch.is_grad_enabled():
            stopped = self.outputs(last(features.detach()), horizon)
            out["sigma_trunk_stopped"], out["nu_trunk_stopped"] = stopped["sigma"], stopped["nu"]
        return out

    def outputs(self, raw: Tensor, horizon: Horizon) -> dict[str, Tensor]:
        """Last layer's (N, F+1) or (N, 3·(F+1)) → the model outputs for ``horizon``."""
        steps = self.output_steps(horizon)
        if self.output != "student_t":
            return {"mu": raw[:, :steps]}
        raw = raw.view(raw.shape[0], self.config.n_outputs, 3)[:, :steps]
        return student_t_params(raw, sigma_eps=self.config.sigma_eps)


class DynamicNN(_Baseline):
    """x_{L−taps+1} … x_L flattened (N, taps·9) → FFN (two hidden tanh layers) → (N, F+1)."""

    def __init__(self, config: DNNConfig) -> None:
        super().__init__(config)
        h1, h2 = config.hidden
        self.net = nn.Sequential(
            nn.Linear(config.taps * N_INPUTS, h1),
            nn.Tanh(),
            Dropout(config.dropout),
            nn.Linear(h1, h2),
            nn.Tanh(),
            nn.Linear(h2, self.head_width()),
        )

    def forward(self, batch: dict[str, Tensor], *, horizon: Horizon = "all") -> dict[str, Tensor]:
        x_enc, _ = self.check_batch(batch)
        taps = x_enc[:, -self.config.taps :, :].flatten(1)  # (N, taps·9)
        return self.last_layer_outputs(self.net[:-1](taps), self.net[-1], horizon)


class ANNSSE(_Baseline):
    """LSTM (N, L, 9) → last hidden state of the top layer (N, h) → Linear → (N, F+1)."""

    def __init__(self, config: ANNSSEConfig) -> None:
        super().__init__(config)
        self.lstm = nn.LSTM(
            N_INPUTS,
            config.hidden,
            num_layers=config.layers,
            batch_first=True,
            dropout=config.dropout if config.layers > 1 else 0.0,
        )
        self.head = nn.Linear(config.hidden, self.head_width())

    def forward(self, batch: dict[str, Tensor], *, horizon: Horizon = "all") -> dict[str, Tensor]:
        x_enc, _ = self.check_batch(batch)
        _, (h_n, _) = self.lstm(x_enc)  # h_n (layers, N, h)
        return self.last_layer_outputs(h_n[-1], self.head, horizon)


class RANN(_Baseline):
    """tanh(Linear(9 → p)) → GRU (N, L, h) → MLP on the last state → (N, F+1)."""

    def __init__(self, config: RANNConfig) -> None:
        super().__init__(config)
        self.projection = nn.Sequential(nn.Linear(N_INPUTS, config.projection), nn.Tanh())
        self.gru = nn.GRU(
            config.projection, config.hidden, num_layers=config.layers, batch_first=True
        )
        self.head = nn.Sequential(
            nn.Linear(config.hidden, config.head_hidden),
            nn.ReLU(),
            nn.Linear(config.head_hidden, self.head_width()),
        )

    def forward(self, batch: dict[str, Tensor], *, horizon: Horizon = "all") -> dict[str, Tensor]:
        x_enc, _ = self.check_batch(batch)
        _, h_n = self.gru(self.projection(x_enc))  # h_n (layers, N, h)
        return self.last_layer_outputs(self.head[:-1](h_n[-1]), self.head[-1], horizon)
