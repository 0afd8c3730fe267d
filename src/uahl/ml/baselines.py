"""Data-driven baselines (paper "Baselines"; SPEC "Baselines": reconstructions, no code
was published): Dynamic Neural Network, ANN-SSE and RANN.

All see the same windows as Informer* (only the encoder window ``x_enc``, i.e. the
onboard inputs up to and including t = L; β is never an input), predict a point estimate
for t = L … L+F and train with MSE. Sizes live in the typed configs below.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from torch import Tensor, nn

from uahl.ml.dropout import Dropout
from uahl.ml.interface import SideslipModel, WindowSpec
from uahl.signals import N_INPUTS


@dataclass(frozen=True)
class PointModelConfig(WindowSpec):
    """What the three baselines share: training defaults (lr 1e-3; their papers give
    none) and the validation of their size fields."""

    learning_rate: float = 1e-3
    batch_size: int = 128
    epochs: int = 20

    def _check(self, checks: dict[str, bool]) -> None:
        """Raise one ValueError naming every field whose check is False."""
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            fields = ", ".join(f"{k}={getattr(self, k)!r}" for k in bad)
            raise ValueError(f"invalid {type(self).__name__}: {fields}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class DNNConfig(PointModelConfig):
    """Dynamic Neural Network: FFN on a tapped delay line of the last ``taps`` steps."""

    taps: int = 10
    hidden: tuple[int, ...] = (64, 64)
    dropout: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        self._check(
            {
                "taps": 1 <= self.taps <= self.encoder_length,
                "hidden": len(self.hidden) == 2 and all(h >= 1 for h in self.hidden),
                "dropout": 0.0 <= self.dropout < 1.0,
            }
        )


@dataclass(frozen=True)
class ANNSSEConfig(PointModelConfig):
    """ANN-SSE: 2-layer LSTM over the window, last hidden state → β."""

    hidden: int = 64
    layers: int = 2
    dropout: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check(
            {
                "hidden": self.hidden >= 1,
                "layers": self.layers >= 1,
                "dropout": 0.0 <= self.dropout < 1.0,
            }
        )


@dataclass(frozen=True)
class RANNConfig(PointModelConfig):
    """RANN: input projection → GRU over the window → MLP head on the last state."""

    projection: int = 32
    hidden: int = 64
    head_hidden: int = 32
    layers: int = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check(
            {
                "projection": self.projection >= 1,
                "hidden": self.hidden >= 1,
                "head_hidden": self.head_hidden >= 1,
                "layers": self.layers >= 1,
            }
        )


class DynamicNN(SideslipModel):
    """x_{L−taps+1} … x_L flattened (N, taps·9) → FFN (two hidden tanh layers) → (N, F+1)."""

    def __init__(self, config: DNNConfig) -> None:
        super().__init__(config)
        self.config = config
        h1, h2 = config.hidden
        self.net = nn.Sequential(
            nn.Linear(config.taps * N_INPUTS, h1),
            nn.Tanh(),
            Dropout(config.dropout),
            nn.Linear(h1, h2),
            nn.Tanh(),
            nn.Linear(h2, config.n_outputs),
        )

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        x_enc, _ = self.check_batch(batch)
        taps = x_enc[:, -self.config.taps :, :].flatten(1)  # (N, taps·9)
        return {"mu": self.net(taps)}


class ANNSSE(SideslipModel):
    """LSTM (N, L, 9) → last hidden state of the top layer (N, h) → Linear → (N, F+1)."""

    def __init__(self, config: ANNSSEConfig) -> None:
        super().__init__(config)
        self.config = config
        self.lstm = nn.LSTM(
            N_INPUTS,
            config.hidden,
            num_layers=config.layers,
            batch_first=True,
            dropout=config.dropout if config.layers > 1 else 0.0,
        )
        self.head = nn.Linear(config.hidden, config.n_outputs)

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        x_enc, _ = self.check_batch(batch)
        _, (h_n, _) = self.lstm(x_enc)  # h_n (layers, N, h)
        return {"mu": self.head(h_n[-1])}


class RANN(SideslipModel):
    """tanh(Linear(9 → p)) → GRU (N, L, h) → MLP on the last state → (N, F+1)."""

    def __init__(self, config: RANNConfig) -> None:
        super().__init__(config)
        self.config = config
        self.projection = nn.Sequential(nn.Linear(N_INPUTS, config.projection), nn.Tanh())
        self.gru = nn.GRU(
            config.projection, config.hidden, num_layers=config.layers, batch_first=True
        )
        self.head = nn.Sequential(
            nn.Linear(config.hidden, config.head_hidden),
            nn.ReLU(),
            nn.Linear(config.head_hidden, config.n_outputs),
        )

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        x_enc, _ = self.check_batch(batch)
        _, h_n = self.gru(self.projection(x_enc))  # h_n (layers, N, h)
        return {"mu": self.head(h_n[-1])}
