"""Informer* (paper "Machine Learning Model") and the vanilla Informer baseline.

Informer*: embedding Φ + PE → encoder (2 ProbSparse layers, distilling between) →
decoder (masked ProbSparse self-attention, full cross-attention) → Student-t head for
t = L … L+F (Eq. 4, 5). β is never an input. Vanilla Informer (SPEC "Baselines"): the
same network and windows with a point output trained by MSE.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from uahl.ml.attention import AttentionKind, ProbAttention
from uahl.ml.decoder import Decoder
from uahl.ml.embedding import DataEmbedding
from uahl.ml.encoder import Encoder
from uahl.ml.interface import OutputKind, SideslipModel, WindowSpec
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
    learning_rate: float = 1e-4
    batch_size: int = 128
    epochs: int = 20

    def __post_init__(self) -> None:
        super().__post_init__()
        checks = {
            "d_model": self.d_model >= 1,
            "n_heads": self.n_heads >= 1 and self.d_model % self.n_heads == 0,
            "d_ff": self.d_ff >= 1,
            "encoder_layers": self.encoder_layers >= 1,
            "decoder_layers": self.decoder_layers >= 1,
            "factor": self.factor >= 1,
            "dropout": 0.0 <= self.dropout < 1.0,
            "attention": self.attention in ("prob", "full"),
            "output": self.output in ("student_t", "point"),
            "sigma_eps": self.sigma_eps > 0,
            "learning_rate": self.learning_rate > 0,
            "batch_size": self.batch_size >= 1,
            "epochs": self.epochs >= 1,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            values = ", ".join(f"{n}={getattr(self, n)!r}" for n in bad)
            raise ValueError(f"invalid InformerConfig: {values}")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> InformerConfig:
        """``paper`` (the defaults) or ``compact`` (d = 64, H = 4, d_ff = 256 for CPU)."""
        presets: dict[str, dict[str, Any]] = {
            "paper": {},
            "compact": {"d_model": 64, "n_heads": 4, "d_ff": 256},
        }
        if name not in presets:
            raise ValueError(f"unknown preset {name!r}; known: {', '.join(presets)}")
        return cls(**{**presets[name], **overrides})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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

    def set_key_generator(self, generator: torch.Generator | None) -> None:
        """Generator of the training key samples of every ProbSparse layer (None: global)."""
        for module in self.modules():
            if isinstance(module, ProbAttention):
                module.generator = generator

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """{"x_enc": (N, L, 9), "x_dec": (N, B+F+1, 9)} → outputs (N, F+1) (normalised)."""
        x_enc, x_dec = self.check_batch(batch)
        memory = self.encoder(self.embedding(x_enc))  # (N, ⌈L/2⌉, d)
        h = self.decoder(
            self.embedding(x_dec), memory, keep_last=self.window.n_outputs
        )  # (N, F+1, d)
        if self.output == "student_t":
            return self.head(h)
        return {"mu": self.head(h).squeeze(-1)}
