"""Attention written from the equations, independent of the fast layers in uahl.ml.

Used by the tests (cross-checks of the vectorised ProbSparse and of the layer's FLOP
cuts) and by bench/bench_informer.py (the before/after timing of those cuts).
"""

from __future__ import annotations

import math

import numpy as np
import torch


def reference_prob_sparse(q, k, v, n_top, key_sample, causal):
    """Loop-by-loop ProbSparse (Eq. 2–3) over samples, heads and queries."""
    n, h, l_q, d = q.shape
    out = torch.empty_like(q)
    for b in range(n):
        for hh in range(h):
            m = []
            for i in range(l_q):
                s = torch.stack([q[b, hh, i] @ k[b, hh, j] for j in key_sample[i]])
                m.append(float(s.max() - s.mean()))
            active = set(np.argsort(-np.asarray(m), kind="stable")[:n_top].tolist())
            for i in range(l_q):
                if i in active:
                    keys = range(i + 1) if causal else range(k.shape[2])
                    scores = torch.stack([q[b, hh, i] @ k[b, hh, j] for j in keys]) / math.sqrt(d)
                    w = torch.softmax(scores, 0)
                    out[b, hh, i] = sum(w[t] * v[b, hh, j] for t, j in enumerate(keys))
                else:
                    out[b, hh, i] = v[b, hh, : i + 1].mean(0) if causal else v[b, hh].mean(0)
    return out


def unfused_layer_forward(layer, x_q, x_kv, *, keep_last=None, keep=None):
    """``AttentionLayer.forward`` without its two FLOP cuts (lazy rows projected once, K/V
    folded into few queries): project Q, K, V for every row, attend, project every context
    row. Same signature as the layer's forward, so it can replace it (monkeypatch)."""
    n, l_q, d_model = x_q.shape
    h = layer.n_heads
    q = layer.query(x_q).view(n, l_q, h, -1).transpose(1, 2)
    k, v = layer.key_value(x_kv).view(n, x_kv.shape[1], 2, h, -1).permute(2, 0, 3, 1, 4).unbind(0)
    context = layer.inner(q, k, v)
    if keep_last is not None:
        keep = slice(l_q - keep_last, l_q)
    if keep is not None:
        context = context[:, :, keep]
    return layer.out(context.transpose(1, 2).reshape(n, context.shape[2], d_model))
