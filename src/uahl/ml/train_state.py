"""A training run's state and its checkpointing: what :func:`uahl.ml.trainer.train` holds
while it runs (:class:`_Run`), its progress (:class:`TrainState`, saved as
``last/state.json``), every RNG state, and the exact resume from ``last/`` (weights,
optimiser, RNGs, progress; a cosine schedule only with the same plan).

The run's config is a :class:`uahl.ml.trainer.TrainConfig`, typed here by its base
:class:`uahl.config.Config` (the trainer imports this module, not the other way round).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor

from uahl.config import Config
from uahl.data.windows import Normalizer
from uahl.errors import ConfigError, DataError
from uahl.ml import checkpoint as ckpt
from uahl.ml.distributed import DistInfo
from uahl.ml.interface import SideslipModel

LAST_DIR = "last"


def _rng_state(key_gen: torch.Generator, info: DistInfo) -> dict[str, Tensor]:
    """Every RNG state needed to resume, all ranks' dropout RNGs included."""
    local = torch.get_rng_state()
    states = {"key_sampling": key_gen.get_state()}
    if info.active:
        gathered: list[Any] = [None] * info.world_size
        dist.all_gather_object(gathered, local)
        for r, s in enumerate(gathered):
            states[f"torch.rank{r}"] = s
    else:
        states["torch.rank0"] = local
    if torch.cuda.is_available() and info.device.type == "cuda":
        states[f"cuda.rank{info.rank}"] = torch.cuda.get_rng_state(info.device)
    return states


@dataclass
class TrainState:
    """Progress of a run; saved as ``last/state.json`` and restored on resume."""

    epoch: int = 0
    """Epochs finished."""
    step: int = 0
    """Optimiser steps finished in the current epoch."""
    global_step: int = 0
    loss_sum: float = 0.0
    """Sum of the training losses of the current epoch's windows so far."""
    loss_count: int = 0
    best_val_loss: float = math.inf
    best_epoch: int = -1
    """0-based epoch of the best validation loss (−1: none yet)."""
    bad_epochs: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    done: bool = False
    """Early stopping has fired."""
    elapsed: float = 0.0
    """Training seconds so far, over all resumed runs."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_saved(cls, saved: dict[str, Any]) -> TrainState:
        """The fields of a saved state.json (its other keys are the run's identity)."""
        return cls(**{f.name: saved[f.name] for f in dataclasses.fields(cls) if f.name in saved})


@dataclass
class _Run:
    """What one call of :func:`train` holds while it runs."""

    name: str
    config: Config
    model: SideslipModel
    ddp_model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    key_gen: torch.Generator
    info: DistInfo
    normalizer: Normalizer
    out_dir: Path
    sample_rate_hz: float | None
    state: TrainState = field(default_factory=TrainState)
    start_time: float = 0.0
    pool: Any = None
    """The windows the batches index (the training data, or all its windows: ``fresh``)."""
    pool_weights: Tensor | None = None
    """Draw weights over :attr:`pool` (``fresh`` sampling), else None."""

    @property
    def last(self) -> Path:
        return self.out_dir / LAST_DIR

    def note_elapsed(self) -> None:
        self.state.elapsed = time.perf_counter() - self.start_time

    def save_resume_state(self) -> None:
        rng = _rng_state(self.key_gen, self.info)  # collective: every rank takes part
        if self.info.is_main:
            ckpt.save_training_state(
                self.last,
                model=self.model,
                name=self.name,
                normalizer=self.normalizer,
                optimizer=self.optimizer,
                rng=rng,
                state={
                    **self.state.to_dict(),
                    "model": self.name,
                    "train_config": self.config.to_dict(),
                },
            )


def _restore(run: _Run) -> None:
    """Weights, optimiser, every RNG and the progress from ``last/``."""
    found = ckpt.find_training_state(run.last)
    if found is None:
        raise FileNotFoundError(f"no resume state in {run.last}")
    weights, opt_tensors, rng, saved = ckpt.load_training_state(found)
    if saved.get("model") != run.name:
        raise DataError(
            f"resume state is for model {saved.get('model')!r}, not {run.name!r}", file=str(found)
        )
    _check_same_lr_plan(saved.get("train_config", {}), run.config, found)
    run.model.load_state_dict(weights)
    ckpt.optimizer_from_tensors(run.optimizer, opt_tensors, saved.pop("optimizer"))
    run.key_gen.set_state(rng["key_sampling"])
    info = run.info
    if f"torch.rank{info.rank}" in rng:
        torch.set_rng_state(rng[f"torch.rank{info.rank}"])
    if f"cuda.rank{info.rank}" in rng:
        torch.cuda.set_rng_state(rng[f"cuda.rank{info.rank}"], info.device)
    run.state = TrainState.from_saved(saved)


def _check_same_lr_plan(saved: dict[str, Any], config: Config, where: Path) -> None:
    """A cosine schedule is planned over ``epochs``: resuming it with another budget (or
    schedule) would restart the rate mid-decay, so it is refused rather than changed."""
    keys = ("lr_schedule", "epochs", "learning_rate")
    if saved.get("lr_schedule", "constant") == "constant" and config.lr_schedule == "constant":
        return
    theirs = {k: saved.get(k, "constant" if k == "lr_schedule" else None) for k in keys}
    ours = {k: getattr(config, k) for k in keys}
    if theirs != ours:
        raise ConfigError(
            f"{where}: the run was planned with {theirs}; resuming it with {ours} would "
            "change its learning-rate schedule (start a new run, or resume with the same)"
        )
