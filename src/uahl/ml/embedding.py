"""Input embedding: up-projection Φ of the 9 onboard channels plus positional encoding.

Paper "Machine Learning Model": each ``x_t`` is mapped to ``d`` dimensions by the
up-projection Φ and added to the sinusoidal positional encoding (Vaswani et al. 2017),
giving ``U_enc`` (L × d) and ``U_dec`` ((B+F+1) × d). The paper names one Φ for both, so
encoder and decoder share it. No calendar (time-feature) embedding: the windows are a few
seconds of driving, where time of day carries no information about β.

Φ is a linear map (the official Informer uses a circular Conv1d k=3, whose wrap-around
mixes the newest and oldest samples of a window, and the zeroed future rows of the
decoder into its first token).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from uahl import signals
from uahl.ml.dropout import Dropout


def sinusoidal_encoding(length: int, d_model: int) -> Tensor:
    """(length, d_model): PE[p, 2i] = sin(p / 10000^(2i/d)), PE[p, 2i+1] = cos(…)."""
    position = torch.arange(length, dtype=torch.float64).unsqueeze(1)  # (length, 1)
    freq = torch.exp(
        torch.arange(0, d_model, 2, dtype=torch.float64) * (-math.log(10000.0) / d_model)
    )  # (ceil(d/2),)
    pe = torch.zeros(length, d_model, dtype=torch.float64)
    pe[:, 0::2] = torch.sin(position * freq)
    pe[:, 1::2] = torch.cos(position * freq[: d_model // 2])
    return pe.float()


class DataEmbedding(nn.Module):
    """x (N, L, 9) → Φ(x) + PE[:L] with dropout, (N, L, d)."""

    def __init__(self, d_model: int, *, max_len: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.n_inputs = signals.N_INPUTS
        self.max_len = max_len
        self.projection = nn.Linear(signals.N_INPUTS, d_model)  # Φ
        # Not persistent: recomputed from (max_len, d), so checkpoints hold only weights.
        self.register_buffer("pe", sinusoidal_encoding(max_len, d_model), persistent=False)
        self.dropout = Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        if x.ndim != 3 or x.shape[-1] != self.n_inputs:
            raise ValueError(
                f"expected inputs of shape (N, L, {self.n_inputs}) (the onboard channels "
                f"{', '.join(signals.INPUT_KEYS)}), got {tuple(x.shape)}"
            )
        length = x.shape[1]
        if length > self.max_len:
            raise ValueError(f"sequence length {length} exceeds max_len={self.max_len}")
        return self.dropout(self.projection(x) + self.pe[:length])  # (N, L, d)
