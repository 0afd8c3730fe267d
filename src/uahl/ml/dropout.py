"""Dropout with a cheaper random mask (CPU training spends 5–16 % of a step in dropout).

``torch.nn.Dropout`` draws one Bernoulli number per element from the CPU generator
(mt19937), which costs more than the layer it regularises at d = 64. Here one 64-bit
random integer gives four 16-bit uniforms, so the generator runs 4× less; the drop
probability is rounded to a multiple of 2⁻¹⁶ (0.05 → 0.0500030…). Eval: identity, no random op.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

_LEVELS = 1 << 16


def _keep_mask(shape: torch.Size, p: float, device: torch.device) -> tuple[Tensor, float]:
    n = 1
    for s in shape:
        n *= s
    drop_levels = round(p * _LEVELS)
    words = torch.randint(-(2**63), 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64, device=device)
    uniform16 = words.view(torch.int16)[:n].view(shape)  # uniform on [-32768, 32767]
    keep = uniform16 >= (drop_levels - _LEVELS // 2)
    return keep, _LEVELS / (_LEVELS - drop_levels)


class _DropoutFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: Tensor, p: float) -> Tensor:
        keep, scale = _keep_mask(x.shape, p, x.device)
        mask = keep.to(x.dtype).mul_(scale)
        ctx.save_for_backward(mask)
        return x * mask

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None]:
        (mask,) = ctx.saved_tensors
        return grad * mask, None


def dropout(x: Tensor, p: float, training: bool) -> Tensor:
    """Inverted dropout: zero with probability ≈ p, scale the rest by 1/(1 − p)."""
    if not training or p <= 0.0:
        return x
    if p >= 1.0:
        return torch.zeros_like(x)
    return _DropoutFn.apply(x, p)


class Dropout(nn.Module):
    """Drop-in for ``nn.Dropout`` using :func:`dropout`."""

    def __init__(self, p: float = 0.5) -> None:
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"dropout probability must be in [0, 1], got {p}")
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        return dropout(x, self.p, self.training)

    def extra_repr(self) -> str:
        return f"p={self.p}"
