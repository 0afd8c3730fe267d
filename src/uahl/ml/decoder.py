"""Informer decoder: masked ProbSparse self-attention, then FULL cross-attention.

Paper "Machine Learning Model": the decoder input X_dec = x_{L−B} … x_{L+F} (future rows
zero) is embedded with the same Φ and positional encoding; "a sparse self-attention
followed by a normal cross-attention block" gives the outputs for t = L … L+F, i.e. the
last F+1 positions. Post-norm layers and a final LayerNorm, as Informer.
"""

from __future__ import annotations

from torch import Tensor, nn

from uahl.ml.attention import AttentionKind, AttentionLayer
from uahl.ml.encoder import EncoderLayer


class DecoderLayer(EncoderLayer):
    """x = LN(x + Drop(masked A_s(x))); x = LN(x + Drop(A(x, F_enc))); x = LN(x + FFN(x)).

    The encoder layer with a causal self-attention (``attention``, ``norm1``), a full
    cross-attention (``cross_attention``, ``norm2``) and the feed-forward (``norm3``).
    """

    causal = True

    def _add_blocks(self, d_model: int, n_heads: int, dropout: float) -> None:
        self.cross_attention = AttentionLayer(
            d_model, n_heads, kind="full", causal=False, dropout=dropout
        )
        self.norm3 = nn.LayerNorm(d_model)

    def forward(
        self,
        x: Tensor,
        memory: Tensor,
        *,
        keep_last: int | None = None,
        keep: slice | None = None,
    ) -> Tensor:
        """x (N, L_dec, d), memory (N, L_enc, d) → (N, L_dec, d), or the rows kept.

        Everything after the self-attention is position-wise in the queries, so with
        ``keep_last`` (the last rows) or ``keep`` (a slice of rows) only the rows that are
        returned are computed (same values).
        """
        if keep_last is not None:
            keep = slice(x.shape[1] - keep_last, x.shape[1])
        attended = self.attention(x, x, keep=keep)
        if keep is not None:
            x = x[:, keep]
        x = self.norm1(x + self.dropout(attended))
        x = self.norm2(x + self.dropout(self.cross_attention(x, memory)))
        return self.norm3(x + self.feed_forward(x))


class Decoder(nn.Module):
    """Decoder layers and the final LayerNorm; returns the last ``keep_last`` rows."""

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        d_ff: int,
        *,
        n_layers: int,
        attention: AttentionKind,
        factor: int,
        dropout: float,
        max_len: int,
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            DecoderLayer(
                d_model,
                n_heads,
                d_ff,
                attention=attention,
                factor=factor,
                dropout=dropout,
                max_len=max_len,
                sample_seed=100 + i,
            )
            for i in range(n_layers)
        )
        self.norm = nn.LayerNorm(d_model)

    def forward(
        self, x: Tensor, memory: Tensor, *, keep_last: int | None = None, keep: slice | None = None
    ) -> Tensor:
        """(N, B+F+1, d), (N, ⌈L/2⌉, d) → (N, keep_last, d) or the rows ``keep``."""
        if keep_last is not None:
            keep = slice(x.shape[1] - keep_last, x.shape[1])
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x, memory, keep=keep if i == last else None)
        return self.norm(x)
