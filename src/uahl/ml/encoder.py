"""Informer encoder: ProbSparse self-attention layers with distilling between them.

Paper "Machine Learning Model": two sparse self-attention blocks A_s (Eq. 2) with ``H``
heads and one distilling operation between them that halves the temporal dimension, so
``F_enc`` is ⌈L/2⌉ × d. Layers are post-norm as in Informer.
"""

from __future__ import annotations

from torch import Tensor, nn

from uahl.ml.attention import AttentionKind, AttentionLayer
from uahl.ml.dropout import Dropout


class FeedForward(nn.Module):
    """Position-wise d → d_ff → d with GELU and dropout, (N, L, d) → (N, L, d)."""

    def __init__(self, d_model: int, d_ff: int, dropout: float) -> None:
        super().__init__()
        self.linear1 = nn.Linear(d_model, d_ff)
        self.linear2 = nn.Linear(d_ff, d_model)
        self.activation = nn.GELU()
        self.dropout = Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.dropout(self.linear2(self.dropout(self.activation(self.linear1(x)))))


class EncoderLayer(nn.Module):
    """x = LN(x + Drop(A_s(x))); x = LN(x + FFN(x)); (N, L, d) → (N, L, d).

    The decoder layer builds on this one: it sets ``causal`` (masked self-attention) and
    adds its blocks in :meth:`_add_blocks`.
    """

    causal: bool = False

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        d_ff: int,
        *,
        attention: AttentionKind,
        factor: int,
        dropout: float,
        max_len: int,
        sample_seed: int,
    ) -> None:
        super().__init__()
        self.attention = AttentionLayer(
            d_model,
            n_heads,
            kind=attention,
            causal=self.causal,
            factor=factor,
            dropout=dropout,
            max_len=max_len,
            sample_seed=sample_seed,
        )
        self.feed_forward = FeedForward(d_model, d_ff, dropout)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout = Dropout(dropout)
        self._add_blocks(d_model, n_heads, dropout)

    def _add_blocks(self, d_model: int, n_heads: int, dropout: float) -> None:
        """Extra blocks of a subclass (none here)."""

    def forward(self, x: Tensor) -> Tensor:
        x = self.norm1(x + self.dropout(self.attention(x, x)))
        return self.norm2(x + self.feed_forward(x))


class DistillingLayer(nn.Module):
    """Self-attention distilling: Conv1d(k=3, circular) → BatchNorm → ELU → MaxPool(3, 2, 1).

    (N, L, d) → (N, ⌈L/2⌉, d): the pool gives ⌊(L + 2·1 − 3)/2⌋ + 1 = ⌈L/2⌉ (padding 1;
    some re-implementations use 2 and get ⌈L/2⌉ + 1).
    """

    def __init__(self, d_model: int) -> None:
        super().__init__()
        # No conv bias: BatchNorm removes any per-channel constant, so a bias would only be
        # a parameter without gradient (Adam then moves it on round-off noise).
        self.conv = nn.Conv1d(
            d_model, d_model, kernel_size=3, padding=1, padding_mode="circular", bias=False
        )
        self.norm = nn.BatchNorm1d(d_model)
        self.activation = nn.ELU()
        self.pool = nn.MaxPool1d(kernel_size=3, stride=2, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        y = self.conv(x.transpose(1, 2))  # (N, d, L)
        y = self.pool(self.activation(self.norm(y)))  # (N, d, ⌈L/2⌉)
        return y.transpose(1, 2)  # (N, ⌈L/2⌉, d)


class Encoder(nn.Module):
    """``n_layers`` encoder layers, a distilling layer between consecutive ones, final LN."""

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        d_ff: int,
        *,
        n_layers: int,
        distil: bool,
        attention: AttentionKind,
        factor: int,
        dropout: float,
        max_len: int,
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            EncoderLayer(
                d_model,
                n_heads,
                d_ff,
                attention=attention,
                factor=factor,
                dropout=dropout,
                max_len=max_len,
                sample_seed=i,
            )
            for i in range(n_layers)
        )
        self.distilling = nn.ModuleList(
            DistillingLayer(d_model) for _ in range(n_layers - 1 if distil else 0)
        )
        for layer in self.layers[: len(self.distilling)]:
            # Conv → BatchNorm follows: a per-channel constant (this LayerNorm's bias) is
            # removed exactly, so the bias would get a round-off gradient that Adam turns
            # into ±lr steps. Same outputs without it.
            layer.norm2 = nn.LayerNorm(d_model, bias=False)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, x: Tensor) -> Tensor:
        """(N, L, d) → (N, ⌈L/2⌉, d) for two layers with distilling."""
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.distilling):
                x = self.distilling[i](x)
        return self.norm(x)
