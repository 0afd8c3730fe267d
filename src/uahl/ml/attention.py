"""Attention: ProbSparse self-attention (paper Eq. 2 and 3) and full attention, multi-head layer.

Shapes: ``N`` batch, ``H`` heads, ``L_Q``/``L_K`` query/key lengths, ``D`` head dim,
``d = H·D`` model dim.

ProbSparse (Zhou et al. 2021; docs/ml.md, "Decisions"): ``U = c·⌈ln L_K⌉`` keys are sampled per
query, the sparsity measure ``M(q_i, K) = max_j s_ij − mean_j s_ij`` (Eq. 3) is taken on that
sample, the top ``u = c·⌈ln L_Q⌉`` queries attend to all keys (Eq. 2) and the lazy ones
get ``mean(V)`` (unmasked) or the running MEAN of ``V`` (masked). Differences to the
official Informer2020 code, all deliberate (docs/ml.md, "Decisions"):

- the mean in ``M`` is the mean over the sampled keys (Eq. 3's estimator), not the sampled
  sum divided by ``L_K``;
- the masked lazy queries use the running mean, not the running sum;
- in eval the key sample is a fixed buffer (seeded at construction, saved with the
  weights), so eval is deterministic and has no random op (exportable);
- budgets are clamped to ``[1, L]`` so ``L = 1`` samples one key instead of none;
- attention dropout is applied (training only);
- when ``u ≥ L_Q`` every query is active and the layer is full attention exactly.

The scores ``Q·Kᵀ`` are computed once as one GEMM and the sampled entries are gathered from
them: for ``L_K < U·D`` (here 100 < 25·64) that matrix is smaller than the official
gathered key tensor (``N·H·L_Q·U·D`` floats) and GEMM-fast, and its rows are reused for the
active queries.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from uahl.ml.dropout import dropout

AttentionKind = Literal["prob", "full"]

_EVAL_SAMPLE_SEED = 20210202  # fixed seed of the eval key sample buffers (any constant works)


def sparse_budget(factor: int, length: int) -> int:
    """``c·⌈ln L⌉`` clamped to ``[1, L]`` (the official code gives 0 at ``L = 1``)."""
    if length < 1:
        raise ValueError(f"sequence length must be >= 1, got {length}")
    return max(1, min(length, factor * math.ceil(math.log(length))))


def prob_sparse_active(
    q: Tensor,
    k: Tensor,
    v: Tensor,
    *,
    n_top: int,
    key_sample: Tensor,
    causal: bool,
    dropout_p: float = 0.0,
    scale: float | None = None,
) -> tuple[Tensor, Tensor]:
    """The active queries of ProbSparse: ``(context (N, H, u, D), indices (N, H, u))``.

    The lazy rows are left to the caller (:func:`prob_sparse_attention` fills them in;
    :class:`AttentionLayer` projects their common value once instead of row by row).
    """
    n, h, l_q, d = q.shape
    l_k = k.shape[2]
    if causal and l_q != l_k:
        raise ValueError(f"causal attention needs L_Q == L_K, got {l_q} and {l_k}")
    scale = 1.0 / math.sqrt(d) if scale is None else scale
    scores = torch.matmul(q, k.transpose(-2, -1))  # (N, H, L_Q, L_K), unscaled
    u_keys = key_sample.shape[1]
    with torch.no_grad():  # the selection is discrete: no gradient flows through it
        # index_select on the flattened (query, key) axis instead of gather with an
        # expanded index: the same values, several times faster on CPU.
        flat_sample = (torch.arange(l_q, device=q.device).unsqueeze(-1) * l_k + key_sample).view(-1)
        sampled = (scores.detach().reshape(n, h, l_q * l_k).index_select(-1, flat_sample)).view(
            n, h, l_q, u_keys
        )  # (N, H, L_Q, U)
        sparsity = sampled.amax(-1) - sampled.mean(-1)  # (N, H, L_Q), Eq. 3 on the sample
        top = sparsity.topk(n_top, dim=-1, sorted=False).indices  # (N, H, u)
    # The active rows as whole rows of the (N·H·L_Q, L_K) matrix (indices are unique per
    # sample and head, so the backward pass adds each gradient once, as gather's does).
    row_index = top + torch.arange(n * h, device=q.device).view(n, h, 1) * l_q
    rows = scores.reshape(n * h * l_q, l_k).index_select(0, row_index.view(-1))
    rows = rows.view(n, h, n_top, l_k) * scale  # (N, H, u, L_K)
    if causal:
        key_pos = torch.arange(l_k, device=q.device)
        rows = rows.masked_fill(key_pos > top.unsqueeze(-1), float("-inf"))
    weights = torch.softmax(rows, dim=-1)
    if dropout_p > 0.0:
        weights = dropout(weights, dropout_p, training=True)
    return torch.matmul(weights, v), top  # (N, H, u, D), (N, H, u)


def prob_sparse_attention(
    q: Tensor,
    k: Tensor,
    v: Tensor,
    *,
    n_top: int,
    key_sample: Tensor,
    causal: bool,
    dropout_p: float = 0.0,
    scale: float | None = None,
) -> Tensor:
    """ProbSparse attention for given budgets; returns the context ``(N, H, L_Q, D)``.

    ``q``: (N, H, L_Q, D); ``k``, ``v``: (N, H, L_K, D); ``key_sample``: (L_Q, U) key indices
    (shared by batch and heads); ``n_top``: number ``u`` of active queries. ``causal``
    requires ``L_Q == L_K`` (decoder self-attention).
    """
    n, h, l_q, d = q.shape
    active, top = prob_sparse_active(
        q,
        k,
        v,
        n_top=n_top,
        key_sample=key_sample,
        causal=causal,
        dropout_p=dropout_p,
        scale=scale,
    )
    if causal:  # lazy query i gets mean(v_0..v_i): the running MEAN, not the running sum
        counts = torch.arange(1, l_q + 1, device=v.device, dtype=v.dtype).unsqueeze(-1)
        context = v.cumsum(dim=2) / counts  # (N, H, L_Q, D)
    else:
        context = v.mean(dim=2, keepdim=True).expand(n, h, l_q, d)  # (N, H, L_Q, D)
    return context.scatter(2, top.unsqueeze(-1).expand(n, h, n_top, d), active)


class ProbAttention(nn.Module):
    """ProbSparse attention with a random key sample in training and a fixed one in eval.

    ``max_len`` bounds the query length covered by the eval sample buffer; longer inputs
    reuse its rows cyclically (still deterministic).
    """

    def __init__(
        self,
        *,
        factor: int = 5,
        causal: bool = False,
        dropout: float = 0.0,
        max_len: int = 128,
        sample_seed: int = 0,
    ) -> None:
        super().__init__()
        self.factor = factor
        self.causal = causal
        self.dropout = dropout
        self.max_len = max_len
        u_max = sparse_budget(factor, max_len)
        g = torch.Generator().manual_seed(_EVAL_SAMPLE_SEED + sample_seed)
        # Uniform [0, 1) numbers; key index = floor(u · L_K): a sample with replacement for
        # any L_K, fixed for the life of the weights.
        self.register_buffer("eval_uniform", torch.rand(max_len, u_max, generator=g))
        self.generator: torch.Generator | None = None  # training sample; None: global RNG

    def key_sample(self, l_q: int, l_k: int, device: torch.device) -> Tensor:
        """(L_Q, U) key indices: random in training, the fixed buffer sample in eval."""
        u_keys = sparse_budget(self.factor, l_k)
        if self.training:
            idx = torch.randint(l_k, (l_q, u_keys), generator=self.generator)
            return idx.to(device)
        uniform = self.eval_uniform
        if u_keys > uniform.shape[1] or l_q > uniform.shape[0]:
            rows = torch.arange(l_q, device=uniform.device) % uniform.shape[0]
            cols = torch.arange(u_keys, device=uniform.device) % uniform.shape[1]
            uniform = uniform[rows][:, cols]
        idx = (uniform[:l_q, :u_keys] * l_k).long().clamp_(max=l_k - 1)
        return idx.to(device)

    def all_active(self, l_q: int) -> bool:
        """True when ``u ≥ L_Q``: every query is active and the layer is full attention."""
        return sparse_budget(self.factor, l_q) >= l_q

    def active(self, q: Tensor, k: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        """Context and indices of the active queries (see :func:`prob_sparse_active`)."""
        l_q, l_k = q.shape[2], k.shape[2]
        return prob_sparse_active(
            q,
            k,
            v,
            n_top=sparse_budget(self.factor, l_q),
            key_sample=self.key_sample(l_q, l_k, q.device),
            causal=self.causal,
            dropout_p=self.dropout if self.training else 0.0,
        )

    def forward(self, q: Tensor, k: Tensor, v: Tensor) -> Tensor:
        """q (N,H,L_Q,D), k/v (N,H,L_K,D) → context (N,H,L_Q,D)."""
        l_q, l_k = q.shape[2], k.shape[2]
        n_top = sparse_budget(self.factor, l_q)
        p = self.dropout if self.training else 0.0
        if n_top >= l_q:  # every query active: exactly full attention
            return full_attention(q, k, v, causal=self.causal, dropout_p=p)
        return prob_sparse_attention(
            q,
            k,
            v,
            n_top=n_top,
            key_sample=self.key_sample(l_q, l_k, q.device),
            causal=self.causal,
            dropout_p=p,
        )


def full_attention(
    q: Tensor, k: Tensor, v: Tensor, *, causal: bool, dropout_p: float = 0.0
) -> Tensor:
    """Canonical softmax attention (fused kernel); q (N,H,L_Q,D), k/v (N,H,L_K,D)."""
    return F.scaled_dot_product_attention(q, k, v, dropout_p=dropout_p, is_causal=causal)


class FullAttention(nn.Module):
    """Full (canonical) attention with the same interface as :class:`ProbAttention`."""

    def __init__(self, *, causal: bool = False, dropout: float = 0.0) -> None:
        super().__init__()
        self.causal = causal
        self.dropout = dropout

    def forward(self, q: Tensor, k: Tensor, v: Tensor) -> Tensor:
        return full_attention(
            q, k, v, causal=self.causal, dropout_p=self.dropout if self.training else 0.0
        )


class AttentionLayer(nn.Module):
    """Multi-head attention: project, split heads, attend, merge heads, project.

    No ``mix`` reshape (the official code's mix scrambles time steps across heads).
    """

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        *,
        kind: AttentionKind = "prob",
        causal: bool = False,
        factor: int = 5,
        dropout: float = 0.0,
        max_len: int = 128,
        sample_seed: int = 0,
    ) -> None:
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model={d_model} is not divisible by n_heads={n_heads}")
        self.n_heads = n_heads
        self.query = nn.Linear(d_model, d_model)
        self.key_value = nn.Linear(d_model, 2 * d_model)  # one GEMM for K and V
        self.out = nn.Linear(d_model, d_model)
        if kind == "prob":
            self.inner: nn.Module = ProbAttention(
                factor=factor,
                causal=causal,
                dropout=dropout,
                max_len=max_len,
                sample_seed=sample_seed,
            )
        elif kind == "full":
            self.inner = FullAttention(causal=causal, dropout=dropout)
        else:
            raise ValueError(f"unknown attention kind {kind!r}; use 'prob' or 'full'")

    def forward(
        self,
        x_q: Tensor,
        x_kv: Tensor,
        *,
        keep_last: int | None = None,
        keep: slice | None = None,
    ) -> Tensor:
        """x_q (N, L_Q, d), x_kv (N, L_K, d) → (N, L_Q, d), or only the rows ``keep``.

        ``keep_last`` (the last rows) or ``keep`` (a slice of rows) projects only those
        rows: all queries still take part in the ProbSparse selection, but the output
        projection (position-wise) skips the rest.

        Two re-associations give the same values with fewer FLOPs: unmasked ProbSparse
        projects the lazy rows' common mean(V) once (:meth:`_sparse_output`), and full
        attention with few queries folds the K/V projections into the queries
        (:meth:`_folded_attention`, the decoder's cross-attention: 6 queries, 50 keys).
        """
        n, l_q, d_model = x_q.shape
        l_k = x_kv.shape[1]
        h = self.n_heads
        if keep_last is not None:
            keep = slice(l_q - keep_last, l_q)
        q = self.query(x_q).view(n, l_q, h, -1).transpose(1, 2)  # (N, H, L_Q, D)
        if keep is None and self._folds(l_q, l_k, d_model):
            context = self._folded_attention(q, x_kv)
        else:
            k, v = self.key_value(x_kv).view(n, l_k, 2, h, -1).permute(2, 0, 3, 1, 4).unbind(0)
            inner = self.inner
            if (
                keep is None
                and isinstance(inner, ProbAttention)
                and not inner.causal
                and not inner.all_active(l_q)
            ):
                return self._sparse_output(*inner.active(q, k, v), v, l_q)
            context = inner(q, k, v)  # (N, H, L_Q, D)
        if keep is not None:
            context = context[:, :, keep]
        context = context.transpose(1, 2).reshape(n, context.shape[2], d_model)
        return self.out(context)

    def _folds(self, l_q: int, l_k: int, d_model: int) -> bool:
        """Fold K/V into the queries when it costs fewer FLOPs (unmasked full attention).

        Per sample and head-sum: unfolded ≈ 2·L_K·d² (K, V) + 2·L_Q·L_K·d; folded ≈
        2·L_Q·d² (q·W_k, pooled·W_vᵀ) + 2·H·L_Q·L_K·d (scores and pooling in model space).
        """
        inner = self.inner
        if not isinstance(inner, FullAttention) or inner.causal:
            return False
        return l_q * (d_model + self.n_heads * l_k) < l_k * (d_model + l_q)

    def _folded_attention(self, q: Tensor, x_kv: Tensor) -> Tensor:
        """Full attention with K = x W_kᵀ + b_k and V = x W_vᵀ + b_v never formed.

        q·k_j = (q W_k)·x_j + q·b_k, and the last term is the same for every key, so the
        softmax drops it; Σ_j w_j v_j = (Σ_j w_j x_j) W_vᵀ + (Σ_j w_j) b_v.
        Returns the context (N, H, L_Q, D).
        """
        n, h, l_q, dh = q.shape
        d_model = h * dh
        weight, bias = self.key_value.weight, self.key_value.bias
        w_k = weight[:d_model].view(h, dh, d_model)  # rows of K for head h
        w_v = weight[d_model:].view(h, dh, d_model)
        # Heads as the bmm batch (no copy of the weights per sample), then heads × queries
        # as the rows of one (N, H·L_Q, d) matrix against the shared memory.
        q_heads = q.transpose(0, 1).reshape(h, n * l_q, dh)
        q_model = torch.bmm(q_heads, w_k).view(h, n, l_q, d_model).transpose(0, 1)
        q_model = q_model.reshape(n, h * l_q, d_model)
        scores = torch.bmm(q_model, x_kv.transpose(1, 2)) / math.sqrt(dh)  # (N, H·L_Q, L_K)
        weights = torch.softmax(scores, dim=-1)
        if self.training and self.inner.dropout > 0.0:
            weights = dropout(weights, self.inner.dropout, training=True)
        pooled = torch.bmm(weights, x_kv)  # (N, H·L_Q, d)
        pooled = pooled.view(n, h, l_q, d_model).transpose(0, 1).reshape(h, n * l_q, d_model)
        context = torch.bmm(pooled, w_v.transpose(1, 2)).view(h, n, l_q, dh).transpose(0, 1)
        mass = weights.sum(-1).view(n, h, l_q, 1)  # 1 without dropout
        return context + mass * bias[d_model:].view(h, 1, dh)  # (N, H, L_Q, D)

    def _sparse_output(self, active: Tensor, top: Tensor, v: Tensor, l_q: int) -> Tensor:
        """Output projection of unmasked ProbSparse without projecting the lazy rows.

        Every lazy (row, head) holds mean(V), so every row's output is out(mean V) plus,
        for each head where it is active, (active − mean V)·W_outᵀ of that head.
        active (N, H, u, D), top (N, H, u), v (N, H, L_K, D) → (N, L_Q, d).
        """
        n, h, u, dh = active.shape
        d_model = h * dh
        mean_v = v.mean(dim=2)  # (N, H, D)
        base = self.out(mean_v.reshape(n, 1, d_model))  # (N, 1, d), with the bias
        w_out = self.out.weight.view(d_model, h, dh).permute(1, 2, 0)  # (H, D, d)
        # Heads as the bmm batch: (H, N·u, D) @ (H, D, d); no per-sample copy of W_out.
        delta = (active - mean_v.unsqueeze(2)).transpose(0, 1).reshape(h, n * u, dh)
        extra = torch.bmm(delta, w_out).reshape(h * n * u, d_model)
        sample = torch.arange(n, device=top.device).view(1, n, 1) * l_q
        rows = (top.transpose(0, 1) + sample).reshape(-1)  # flat (sample, row) of each extra
        flat = base.expand(n, l_q, d_model).reshape(n * l_q, d_model)
        # scatter_add, not index_add: the ONNX export of index_add drops repeated rows (a row
        # active in several heads); ScatterElements with reduction "add" sums them.
        index = rows.unsqueeze(1).expand(rows.shape[0], d_model)
        return flat.scatter_add(0, index, extra).view(n, l_q, d_model)
