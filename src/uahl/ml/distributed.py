"""Data-parallel training support: process-group setup, batch sharding, global BatchNorm.

Launched with ``torchrun --nproc_per_node N -m uahl.cli train …``: every process reads
``RANK``/``WORLD_SIZE`` from the environment and joins a process group (gloo on CPU, nccl
on GPU). Every rank draws the same global batch; rank ``r`` takes rows ``r::world`` (the
sharding a DistributedSampler would do per batch). The loss of a shard is scaled so that
DDP's gradient average equals the gradient of the global batch mean.

BatchNorm in the distilling layer must see global batch statistics, or N processes train
a different model than one process. ``nn.SyncBatchNorm`` refuses CPU tensors, so
:class:`GlobalBatchNorm1d` all-reduces the sums itself through the differentiable
``torch.distributed.nn.functional.all_reduce`` (its backward all-reduces the gradients,
like SyncBatchNorm's); it works on gloo and nccl alike and equals ``nn.BatchNorm1d`` in a
single process.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import Tensor, nn


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str | None = None) -> DistInfo:
    """Join the process group that torchrun describes; a single process otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    use_cuda = torch.cuda.is_available() if device is None else device.startswith("cuda")
    if world <= 1:
        return DistInfo(device=torch.device(device or ("cuda" if use_cuda else "cpu")))
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    rank = dist.get_rank()
    if use_cuda:
        local = int(os.environ.get("LOCAL_RANK", rank))
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
    else:
        dev = torch.device("cpu")
    return DistInfo(rank=rank, world_size=dist.get_world_size(), device=dev)


def shard(indices: Tensor, info: DistInfo) -> Tensor:
    """Rows of the global batch that this rank processes."""
    return indices[info.rank :: info.world_size] if info.active else indices


def all_reduce_sum(values: Tensor, info: DistInfo) -> Tensor:
    """Sum over ranks (no autograd), identity in a single process."""
    if info.active:
        values = values.clone()
        dist.all_reduce(values)
    return values


def _all_reduce_autograd(x: Tensor) -> Tensor:
    """Differentiable sum over ranks (backward: sum of the gradients over ranks)."""
    import warnings

    import torch.distributed.nn.functional as dist_fn

    with warnings.catch_warnings():  # deprecated in favour of a private API; still correct
        warnings.simplefilter("ignore", FutureWarning)
        return dist_fn.all_reduce(x)


class GlobalBatchNorm1d(nn.BatchNorm1d):
    """BatchNorm1d whose training statistics are those of the global batch over all ranks."""

    def forward(self, x: Tensor) -> Tensor:
        if not (self.training and dist.is_available() and dist.is_initialized()):
            return super().forward(x)
        if dist.get_world_size() == 1:
            return super().forward(x)
        dims = [0] + list(range(2, x.ndim))  # (N, C[, L]) → per channel
        count = torch.tensor([x.numel() / x.shape[1]], dtype=x.dtype, device=x.device)
        dist.all_reduce(count)
        mean = _all_reduce_autograd(x.sum(dims)) / count  # (C,)
        shape = [1, -1] + [1] * (x.ndim - 2)
        centred = x - mean.view(shape)
        var = _all_reduce_autograd((centred * centred).sum(dims)) / count  # biased, (C,)
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                m = (
                    1.0 / float(self.num_batches_tracked)
                    if self.momentum is None
                    else self.momentum
                )
                unbiased = var * (count / (count - 1).clamp(min=1))
                self.running_mean.mul_(1 - m).add_(mean.detach(), alpha=m)
                self.running_var.mul_(1 - m).add_(unbiased.detach(), alpha=m)
        y = centred * torch.rsqrt(var + self.eps).view(shape)
        if self.affine:
            y = y * self.weight.view(shape) + self.bias.view(shape)
        return y


def convert_global_batchnorm(module: nn.Module) -> nn.Module:
    """Replace every BatchNorm1d by a :class:`GlobalBatchNorm1d` sharing its state."""
    for name, child in module.named_children():
        if type(child) is nn.BatchNorm1d:
            new = GlobalBatchNorm1d(
                child.num_features,
                eps=child.eps,
                momentum=child.momentum,
                affine=child.affine,
                track_running_stats=child.track_running_stats,
            )
            new.load_state_dict(child.state_dict())
            if child.affine:
                new.weight, new.bias = child.weight, child.bias
            setattr(module, name, new)
        else:
            convert_global_batchnorm(child)
    return module


__all__ = [
    "DistInfo",
    "GlobalBatchNorm1d",
    "all_reduce_sum",
    "convert_global_batchnorm",
    "init_distributed",
    "shard",
]
