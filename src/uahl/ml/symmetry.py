"""Left/right mirror symmetry of any ML model: β(x) = (f(x) − f(Sx)) / 2.

S mirrors a window at the vehicle's x–z plane (ISO 8855): the odd signals (steering
wheel angle, yaw rate, lateral acceleration) change sign, the left and right wheel
speeds swap, the even ones (speed, brake pressure) stay. A left turn mirrored is the
same right turn, so the true β(Sx) = −β(x); the wrapped model is odd by construction and
its scale head even: σ = (σ(x) + σ(Sx)) / 2, ν and the epistemic term alike.

The inputs arrive normalised (z = (x − m)/s per channel, training-split statistics), and
m is not zero (the wheel speeds' means differ left and right, the steering mean is a
small bias): S acts on the physical values, z' = (S(z·s + m) − m)/s, with the
statistics held in buffers (saved with the weights). The decoder's future rows are
zero placeholders (the normalised mean) and stay zero. Both passes run as one batch of
2N windows, so the cost is one forward pass of twice the size; tracing, TorchScript
and the ONNX export see plain tensor operations.
"""

from __future__ import annotations

import torch
from torch import Tensor

from uahl.ml.interface import Horizon, SideslipModel
from uahl.signals import (
    I_LAT_ACC,
    I_STEERING,
    I_WHEEL_FL,
    I_WHEEL_FR,
    I_WHEEL_RL,
    I_WHEEL_RR,
    I_YAW_RATE,
    N_INPUTS,
)

ODD_CHANNELS = (I_STEERING, I_YAW_RATE, I_LAT_ACC)
"""Signals that change sign under the mirror (ISO 8855 y and z components)."""
SWAPPED_CHANNELS = ((I_WHEEL_FL, I_WHEEL_FR), (I_WHEEL_RL, I_WHEEL_RR))
"""Left/right pairs that trade places under the mirror."""


def mirror_permutation() -> tuple[Tensor, Tensor]:
    """(index, sign) with S(x)[..., k] = sign[k] · x[..., index[k]] on physical values."""
    index = torch.arange(N_INPUTS)
    for left, right in SWAPPED_CHANNELS:
        index[left], index[right] = right, left
    sign = torch.ones(N_INPUTS)
    sign[list(ODD_CHANNELS)] = -1.0
    return index, sign


def mirror_physical(x: Tensor) -> Tensor:
    """S on physical (SI) inputs (..., 9)."""
    index, sign = mirror_permutation()
    return x[..., index] * sign.to(x.dtype)


class MirrorSymmetric(SideslipModel):
    """``inner`` made odd in β and even in its uncertainty under the mirror S."""

    def __init__(self, inner: SideslipModel) -> None:
        super().__init__(inner.window)
        self.inner = inner
        self.config = inner.config
        self.output = inner.output
        index, sign = mirror_permutation()
        self.register_buffer("mirror_index", index, persistent=False)
        self.register_buffer("mirror_sign", sign, persistent=False)
        self.register_buffer("input_loc", torch.zeros(N_INPUTS))
        self.register_buffer("input_scale", torch.ones(N_INPUTS))

    def set_input_scaling(self, loc, scale) -> None:
        """The normaliser's input mean and std (S acts on physical values)."""
        self.input_loc.copy_(torch.as_tensor(loc, dtype=torch.float32))
        self.input_scale.copy_(torch.as_tensor(scale, dtype=torch.float32))

    def set_target_scaling(self, loc: float, scale: float) -> None:
        super().set_target_scaling(loc, scale)
        self.inner.set_target_scaling(loc, scale)

    def set_key_generator(self, generator: torch.Generator | None) -> None:
        if hasattr(self.inner, "set_key_generator"):
            self.inner.set_key_generator(generator)

    def mirror_normalised(self, z: Tensor) -> Tensor:
        """z' = (S(z·s + m) − m)/s on normalised inputs (..., 9)."""
        x = z * self.input_scale + self.input_loc
        return (x[..., self.mirror_index] * self.mirror_sign - self.input_loc) / self.input_scale

    def mirror_batch(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """S on a normalised batch; the decoder's zero placeholder rows stay zero."""
        x_enc, x_dec = batch["x_enc"], batch["x_dec"]
        known = self.window.context_length + 1  # decoder rows up to t = L carry inputs
        dec_known = self.mirror_normalised(x_dec[:, :known])
        x_dec_m = torch.cat([dec_known, torch.zeros_like(x_dec[:, known:])], dim=1)
        return {"x_enc": self.mirror_normalised(x_enc), "x_dec": x_dec_m}

    def forward(self, batch: dict[str, Tensor], *, horizon: Horizon = "all") -> dict[str, Tensor]:
        x_enc, x_dec = self.check_batch(batch)
        mirrored = self.mirror_batch(batch)
        n = x_enc.shape[0]
        both = {
            "x_enc": torch.cat([x_enc, mirrored["x_enc"]]),
            "x_dec": torch.cat([x_dec, mirrored["x_dec"]]),
        }
        out = self.inner(both, horizon=horizon)
        # β_norm = (β − loc)/scale: the odd part of β in SI is scale·(μ₁ − μ₂)/2.
        mu = (out["mu"][:n] - out["mu"][n:]) / 2 - self.target_loc / self.target_scale
        combined = {"mu": mu}
        for key, value in out.items():
            if key != "mu":
                combined[key] = (value[:n] + value[n:]) / 2
        return combined

    def epistemic_core(self) -> SideslipModel:
        """The model whose features the novelty score reads (:mod:`uahl.ml.novelty`)."""
        return self.inner
