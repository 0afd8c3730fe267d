"""Informer* (paper "Machine Learning Model") and the vanilla Informer baseline.

Informer*: embedding Φ + PE → encoder (2 ProbSparse layers, distilling between) →
decoder (masked ProbSparse self-attention, full cross-attention) → Student-t head for
t = L … L+F (Eq. 4, 5). β is never an input. Vanilla Informer (docs/ml.md, "Decisions"): the
same network and windows with a point output trained by MSE.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from uahl.config import Constraints, Interval, Options, positive
from uahl.errors import ConfigError
from uahl.ml.attention import AttentionKind, ProbAttention
from uahl.ml.decoder import Decoder
from uahl.ml.embedding import DataEmbedding
from uahl.ml.encoder import Encoder
from uahl.ml.interface import OUTPUT_KINDS, Horizon, OutputKind, SideslipModel, WindowSpec
from uahl.ml.novelty import N_NOVELTY_FEATURES, Novelty, novelty_features
from uahl.ml.student_t import StudentTHead


@dataclass(frozen=True)
class InformerConfig(WindowSpec):
    """Architecture and optimiser settings; defaults are the paper's ("Implementation
    details"): d = 512, H = 8, 2 encoder layers, 1 decoder layer, c = 5, Adam 1e-4,
    batch 128, 20 epochs. ``d_ff`` and dropout are Informer's defaults."""

    d_model: int = 512
    n_heads: int = 8
    d_ff: int = 2048
    encoder_layers: int = 2
    decoder_layers: int = 1
    factor: int = 5
    dropout: float = 0.05
    attention: AttentionKind = "prob"
    distil: bool = True
    output: OutputKind = "student_t"
    sigma_eps: float = 1e-3
    epistemic: str = "none"
    """``mahalanobis``: δ_ml adds the novelty of the window's features
    (:mod:`uahl.ml.novelty`, Student-t output only); ``none``: the head's variance only."""
    mirror: bool = False
    """Make the model left/right mirror-symmetric (:mod:`uahl.ml.symmetry`)."""
    learning_rate: float = 1e-4
    batch_size: int = 128
    epochs: int = 20

    _constraints: ClassVar[Constraints] = {
        **WindowSpec._constraints,
        "d_model": [Interval(int, 1, None)],
        "n_heads": [Interval(int, 1, None)],
        "d_ff": [Interval(int, 1, None)],
        "encoder_layers": [Interval(int, 1, None)],
        "decoder_layers": [Interval(int, 1, None)],
        "factor": [Interval(int, 1, None)],
        "dropout": [Interval(float, 0.0, 1.0, closed="left")],
        "attention": [Options(("prob", "full"))],
        "distil": [bool],
        "output": [Options(OUTPUT_KINDS)],
        "sigma_eps": [positive()],
        "epistemic": [Options(("none", "mahalanobis"))],
        "mirror": [bool],
        "learning_rate": [positive()],
        "batch_size": [Interval(int, 1, None)],
        "epochs": [Interval(int, 1, None)],
    }

    def _check(self) -> None:
        super()._check()
        if self.d_model % self.n_heads:
            raise ConfigError(
                f"InformerConfig.n_heads must divide d_model = {self.d_model}, got {self.n_heads}"
            )

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> InformerConfig:
        """``paper`` (the defaults) or ``compact`` (d = 64, H = 4, d_ff = 256 for CPU)."""
        presets: dict[str, dict[str, Any]] = {
            "paper": {},
            "compact": {"d_model": 64, "n_heads": 4, "d_ff": 256},
        }
        if name not in presets:
            raise ConfigError(f"unknown preset {name!r}; known: {', '.join(presets)}")
        return cls(**{**presets[name], **overrides})


class Informer(SideslipModel):
    """Informer encoder-decoder; ``config.output`` selects Informer* or the vanilla one."""

    def __init__(self, config: InformerConfig) -> None:
        super().__init__(config)
        self.config = config
        self.output = config.output  # instance attribute shadows the class default
        max_len = max(config.encoder_length, config.decoder_length)
        self.embedding = DataEmbedding(config.d_model, max_len=max_len, dropout=config.dropout)
        common = {
            "attention": config.attention,
            "factor": config.factor,
            "dropout": config.dropout,
            "max_len": max_len,
        }
        self.encoder = Encoder(
            config.d_model,
            config.n_heads,
            config.d_ff,
            n_layers=config.encoder_layers,
            distil=config.distil,
            **common,
        )
        self.decoder = Decoder(
            config.d_model, config.n_heads, config.d_ff, n_layers=config.decoder_layers, **common
        )
        if config.output == "student_t":
            self.head: nn.Module = StudentTHead(config.d_model, sigma_eps=config.sigma_eps)
        else:
            self.head = nn.Linear(config.d_model, 1)
        with_novelty = config.epistemic == "mahalanobis" and config.output == "student_t"
        self.novelty = Novelty(N_NOVELTY_FEATURES) if with_novelty else None

    def set_key_generator(self, generator: torch.Generator | None) -> None:
        """Generator of the training key samples of every ProbSparse layer (None: global)."""
        for module in self.modules():
            if isinstance(module, ProbAttention):
                module.generator = generator

    def features(self, batch: dict[str, Tensor], *, horizon: Horizon = "all") -> Tensor:
        """The head's input h (N, F+1 or 1, d): the decoder's output at t = L … L+F."""
        x_enc, x_dec = self.check_batch(batch)
        memory = self.encoder(self.embedding(x_enc))  # (N, ⌈L/2⌉, d)
        b = self.window.context_length  # decoder row of t = L
        keep = slice(b, b + self.output_steps(horizon))
        return self.decoder(self.embedding(x_dec), memory, keep=keep)

    def forward(self, batch: dict[str, Tensor], *, horizon: Horizon = "all") -> dict[str, Tensor]:
        """{"x_enc": (N, L, 9), "x_dec": (N, B+F+1, 9)} → outputs (N, F+1) (normalised);
        ``horizon="L"``: (N, 1), and the decoder computes only the row of t = L.
        With the novelty term, ``"epistemic"`` (N, F+1) is its added variance."""
        h = self.features(batch, horizon=horizon)
        if self.output != "student_t":
            return {"mu": self.head(h).squeeze(-1)}
        out = self.head(h)
        if self.novelty is not None:
            # One novelty per window, for every step (uahl.ml.novelty).
            score = self.novelty(novelty_features(batch["x_enc"]))
            out["epistemic"] = score[:, None].expand_as(out["mu"])
        return out
