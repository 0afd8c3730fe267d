"""One trainer for every model of the ML branch (Informer*, Informer, DNN, ANN-SSE, RANN).

Adam, the paper's settings as the ``paper`` preset (lr 1e-4, batch 128, 20 epochs), a
``compact`` preset for CPUs (every ``stride``-th window, fewer epochs), early stopping on
the validation loss, one seed for everything, a tqdm bar, a CSV log per epoch,
checkpoints as safetensors + JSON, exact resume (also in the middle of an epoch), and
data-parallel training under ``torchrun`` (:mod:`uahl.ml.distributed`).

Reproducibility: the weights come from ``torch.manual_seed(seed)``; the order of epoch
``e`` is a permutation drawn from a generator seeded with ``(seed, e)``; the ProbSparse
training key samples come from their own generator (identical on every rank); dropout
uses the global RNG, seeded per rank. The resume folder stores all of these states, so an
interrupted run continues exactly where it stopped.

A dataset is anything with ``len()`` and ``get_batch(indices) -> {"x_enc", "x_dec", "y"}``
(:class:`uahl.data.windows.WindowDataset`).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor

from uahl.atomic import write_text_atomic
from uahl.config import Config, Constraints, Interval, Options, positive
from uahl.data.recording import common_rate
from uahl.data.windows import Normalizer
from uahl.errors import ConfigError, DataError, UahlError
from uahl.ml import checkpoint as ckpt
from uahl.ml.distributed import (
    DistInfo,
    all_reduce_sum,
    convert_global_batchnorm,
    init_distributed,
    shard,
)
from uahl.ml.interface import SideslipModel, WindowSpec
from uahl.ml.registry import build_model
from uahl.progress import progress_bar
from uahl.signals import DEG

LOG_FILE = "train_log.csv"
LAST_DIR = "last"
LOG_COLUMNS = (
    "epoch",
    "train_loss",
    "val_loss",
    "val_mae_deg",
    "best",
    "epoch_seconds",
    "steps",
)


class BatchSource(Protocol):
    def __len__(self) -> int: ...

    def get_batch(self, indices: Any) -> dict[str, Tensor]: ...


COMPACT_MIN_LR = 1e-3
"""The compact preset's smallest learning rate (see TrainConfig.preset)."""
STUDENT_T_RECIPE: dict[str, Any] = {
    "window_sampling": "fresh", "rare_weight": 1.0, "lr_schedule": "cosine",
    "point_warmup_epochs": 1,
}
"""Opt-in TrainConfig overrides for a Student-t model at a short budget (with ≥ 2 epochs):
fresh draws weighted to every speed × |β| bin alike, a cosine decay, one epoch of squared
error first. For the demo's Informer*: test MAE / MaxE 0.196 / 6.50° → 0.164 / 1.98°
(docs/ml.md, "Training strategies"). Not the compact default: the fused output of a sensor
built on it did not improve on the simulated test scenarios and got worse on the real
ReV-StED sample (docs/ml.md, "The recipe in the sensor")."""


@dataclass(frozen=True)
class TrainConfig(Config):
    """Optimisation settings; defaults are the paper's ("Implementation details")."""

    epochs: int = 20
    batch_size: int = 128
    learning_rate: float = 1e-4
    patience: int = 5
    """Stop after this many epochs without a better validation loss."""
    train_stride: int = 1
    """Use every ``train_stride``-th training window (the data loader's ``stride``)."""
    val_stride: int = 1
    seed: int = 0
    checkpoint_every: int = 0
    """Also save the resume state every this many steps (0: at epoch ends only)."""
    eval_batch_size: int = 1024
    progress: bool = True
    window_sampling: str = "fixed"
    """``fixed``: every epoch goes through the same every-``train_stride``-th windows.
    ``fresh``: every epoch draws as many windows as those, without replacement, from all
    the training windows (seeded by seed and epoch), so that three epochs see three
    times as many distinct windows at the same cost (docs/ml.md, "Training strategies")."""
    rare_weight: float = 0.0
    """With ``fresh`` sampling: draw window w with probability ∝ (1/n_bin(w))^rare_weight,
    n_bin the training windows in w's (speed, |β|) bin (0: uniform). Oversamples the
    rare regimes (low speed, large |β|) without extra steps."""
    point_warmup_epochs: int = 0
    """Epochs trained on the squared error of μ before the Student-t NLL (warm start)."""
    nll_beta: float = 0.0
    """β-NLL: each step's Student-t NLL weighted by its predictive variance^nll_beta (held
    constant); 0 is the paper's NLL. The validation loss stays the plain NLL."""
    student_t_loss: str = "nll"
    """How a Student-t model learns: ``nll``, the paper's NLL (Eq. 4) for μ, σ and ν
    together; ``faithful``, μ by the squared error and σ, ν by the NLL with μ's gradient
    stopped (:meth:`uahl.ml.interface.SideslipModel.sample_losses`), so that the mean is as
    good as the network trained for the mean alone. Point models ignore it."""
    lr_schedule: str = "constant"
    """``constant``: ``learning_rate`` for every step (the paper's). ``cosine``: from
    ``learning_rate`` down to 0 along half a cosine over the planned steps (epochs × steps
    per epoch), so that a short budget ends on small steps instead of a noisy one
    (docs/ml.md, "Training strategies")."""

    _constraints: ClassVar[Constraints] = {
        "window_sampling": [Options(("fixed", "fresh"))],
        "rare_weight": [Interval(float, 0.0, 2.0)],
        "point_warmup_epochs": [Interval(int, 0, None)],
        "lr_schedule": [Options(("constant", "cosine"))],
        "nll_beta": [Interval(float, 0.0, 1.0)],
        "student_t_loss": [Options(("nll", "faithful"))],
        "epochs": [Interval(int, 1, None)],
        "batch_size": [Interval(int, 1, None)],
        "learning_rate": [positive()],
        "patience": [Interval(int, 1, None)],
        "train_stride": [Interval(int, 1, None)],
        "val_stride": [Interval(int, 1, None)],
        "seed": [Interval(int, 0, None)],
        "checkpoint_every": [Interval(int, 0, None)],
        "eval_batch_size": [Interval(int, 1, None)],
        "progress": [bool],
    }

    def _check(self) -> None:
        if self.student_t_loss == "faithful" and self.nll_beta > 0:
            raise ConfigError("TrainConfig: nll_beta weights the NLL of μ, which the faithful "
                              "loss does not train by the NLL; set one of the two")

    @classmethod
    def preset(cls, name: str, model_config: WindowSpec, **overrides: Any) -> TrainConfig:
        """``paper``: the model config's lr/batch/epochs on every window. ``compact``:
        every 50th training window (20th validation window), at most 5 epochs, patience 2,
        lr at least 1e-3 — a few minutes per model on one CPU core for the 5 h default
        benchmark. The paper's lr 1e-4 is for its 20 epochs on every window; within a CPU
        budget it barely moves Informer* (docs/ml.md, "Training budget and loss"). The
        fixed windows and the constant rate stay the compact default;
        :data:`STUDENT_T_RECIPE` is the measured alternative for a Student-t model."""
        base = {
            "learning_rate": getattr(model_config, "learning_rate", 1e-4),
            "batch_size": getattr(model_config, "batch_size", 128),
            "epochs": getattr(model_config, "epochs", 20),
        }
        if name == "paper":
            extra: dict[str, Any] = {}
        elif name == "compact":
            extra = {
                "epochs": min(base["epochs"], 5),
                "learning_rate": max(base["learning_rate"], COMPACT_MIN_LR),
                "patience": 2,
                "train_stride": 50,
                "val_stride": 20,
            }
        else:
            raise ConfigError(f"unknown preset {name!r}; known: paper, compact")
        return cls(**{**base, **extra, **overrides})


@dataclass
class TrainResult:
    out_dir: Path
    history: list[dict[str, Any]]
    best_epoch: int
    best_val_loss: float
    stopped_early: bool
    train_seconds: float
    final_state: dict[str, Tensor] = field(repr=False, default_factory=dict)
    """Weights after the last step (the saved model is the best epoch's)."""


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


class _GracefulStop:
    """SIGINT/SIGTERM during a step only set a flag; the loop saves after the step."""

    def __init__(self) -> None:
        self.requested: int | None = None
        self._previous: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: Any) -> None:
        self.requested = signum

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _write_log(out_dir: Path, history: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=LOG_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in history:
        writer.writerow({k: row[k] for k in LOG_COLUMNS})
    write_text_atomic(out_dir / LOG_FILE, buf.getvalue())


def _to_device(batch: dict[str, Tensor], device: torch.device) -> dict[str, Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def evaluate_loss(
    model: SideslipModel, data: BatchSource, *, batch_size: int, info: DistInfo
) -> tuple[float, float]:
    """(mean loss per window, MAE at t = L in deg) over ``data`` in eval mode, all ranks."""
    model.eval()
    n = len(data)
    mine = shard(torch.arange(n), info)
    sums = torch.zeros(3, dtype=torch.float64)
    with torch.no_grad():
        for chunk in mine.split(batch_size):
            batch = _to_device(data.get_batch(chunk), info.device)
            out = model(batch)
            losses = model.sample_losses(out, batch["y"])
            beta = model.to_si(out).beta[:, 0]
            sums += torch.stack(
                [
                    losses.double().sum().cpu(),
                    (beta - batch["y"][:, 0]).abs().double().sum().cpu(),
                    torch.tensor(float(len(chunk)), dtype=torch.float64),
                ]
            )
    sums = all_reduce_sum(sums.to(info.device), info).cpu()
    count = max(float(sums[2]), 1.0)
    return float(sums[0]) / count, float(sums[1]) / count / DEG


class NonFiniteLossError(UahlError):
    """Training produced a non-finite loss or gradient; names where it happened."""

    def __init__(self, what: str, *, epoch: int, step: int, global_step: int) -> None:
        self.epoch, self.step, self.global_step = epoch, step, global_step
        super().__init__(
            f"non-finite {what} at epoch {epoch}, step {step} (global step {global_step}); "
            f"training stopped before the optimiser step (check the data for NaN/inf, or "
            f"lower the learning rate); the checkpoint holds the last good best epoch"
        )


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
    config: TrainConfig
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


def _check_data(train_data: BatchSource, val_data: BatchSource, window: WindowSpec) -> None:
    if len(train_data) == 0 or len(val_data) == 0:
        raise DataError(
            f"need training and validation windows, got {len(train_data)} and {len(val_data)}"
            f" (a window needs L + F = {window.encoder_length + window.forecast_length}"
            " consecutive rows inside one scenario)"
        )


def _data_rate(data: BatchSource) -> float | None:
    """Sample rate of a WindowDataset's recordings (None for other batch sources)."""
    recordings = getattr(data, "recordings", None)
    if not recordings:
        return None
    return common_rate(recordings)


def _build(
    name: str,
    model_config: WindowSpec,
    normalizer: Normalizer,
    config: TrainConfig,
    info: DistInfo,
) -> tuple[SideslipModel, torch.optim.Optimizer, torch.Generator]:
    """Seeded model, optimiser and key-sample generator (this order fixes the weights)."""
    torch.manual_seed(config.seed)  # identical initial weights on every rank
    model = build_model(name, model_config)
    model.set_target_scaling(normalizer.target_mean, normalizer.target_std)
    if hasattr(model, "set_input_scaling"):  # the mirror acts on physical inputs
        model.set_input_scaling(normalizer.input_mean, normalizer.input_std)
    key_gen = torch.Generator().manual_seed(config.seed + 1)
    if hasattr(model, "set_key_generator"):
        model.set_key_generator(key_gen)
    if info.active:
        model = convert_global_batchnorm(model)
    model.to(info.device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate, foreach=True)
    torch.manual_seed(config.seed + 7919 * (info.rank + 1))  # dropout stream of this rank
    return model, optimizer, key_gen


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


def _check_same_lr_plan(saved: dict[str, Any], config: TrainConfig, where: Path) -> None:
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


RARE_SPEED_EDGES_MS = (2.0, 5.0, 10.0, 20.0, 30.0)
"""Speed bins of the rare-regime weights (m/s): standstill, manoeuvring, urban, rural."""
RARE_BETA_EDGES_DEG = (1.0, 2.0, 4.0, 8.0)


def regime_weights(pool: Any, exponent: float) -> Tensor:
    """(1/n_bin)^exponent per window of ``pool``, bins of speed × |β| at t = L (SI from
    the normalised inputs), normalised to mean 1; uniform where exponent is 0."""
    if exponent == 0.0:
        return torch.ones(len(pool.starts), dtype=torch.float64)
    from uahl.signals import I_SPEEDOMETER

    at_l = pool.starts + (pool.encoder_length - 1)
    norm = pool.normalizer
    speed = pool.inputs[at_l, I_SPEEDOMETER] * norm.input_std[I_SPEEDOMETER]
    speed = speed + norm.input_mean[I_SPEEDOMETER]
    beta = np.abs(np.nan_to_num(pool.target[at_l].astype(np.float64))) / DEG
    bins = np.digitize(speed, RARE_SPEED_EDGES_MS) * (len(RARE_BETA_EDGES_DEG) + 1)
    bins = bins + np.digitize(beta, RARE_BETA_EDGES_DEG)
    counts = np.bincount(bins)
    w = counts[bins].astype(np.float64) ** -exponent
    return torch.from_numpy(w / w.mean())


def full_window_pool(train_data: Any) -> Any:
    """Every training window (stride 1) of a strided WindowDataset, for ``fresh`` draws."""
    from uahl.data.windows import WindowDataset

    if not isinstance(train_data, WindowDataset):
        raise ConfigError("window_sampling='fresh' needs a WindowDataset as training data")
    if train_data.stride == 1:
        return train_data
    return WindowDataset(
        train_data.recordings,
        scenario_ids=train_data.scenario_ids,
        encoder_length=train_data.encoder_length,
        context_length=train_data.context_length,
        forecast_length=train_data.forecast_length,
        normalizer=train_data.normalizer,
    )


def epoch_order(n_train: int, seed: int, epoch: int, weights: Tensor | None = None) -> Tensor:
    """Window indices of epoch ``epoch``: a seeded permutation of ``range(n_train)``, or
    (``weights`` over a pool) ``n_train`` pool indices drawn without replacement."""
    order_gen = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    if weights is None:
        return torch.randperm(n_train, generator=order_gen)
    n_draw = min(n_train, len(weights))
    return torch.multinomial(weights, n_draw, replacement=False, generator=order_gen)


def _epoch_batches(n_train: int, run: _Run) -> tuple[Tensor, ...]:
    """The seeded order of epoch ``state.epoch``, cut into global batches.

    ``fresh`` sampling: ``n_train`` windows drawn without replacement from the pool (with
    the rare-regime weights), indices into :attr:`_Run.pool`."""
    order = epoch_order(n_train, run.config.seed, run.state.epoch, run.pool_weights)
    batches = order.split(run.config.batch_size)
    if run.info.active and len(batches[-1]) < run.info.world_size:
        batches = batches[:-1]  # a rank would get no rows
    return batches


def _set_pool(run: _Run, train_data: BatchSource) -> None:
    if run.config.window_sampling == "fresh":
        run.pool = full_window_pool(train_data)
        run.pool_weights = regime_weights(run.pool, run.config.rare_weight)
    else:
        run.pool = train_data


def _gradients_finite(model: SideslipModel) -> bool:
    norms = [p.grad.detach().abs().amax() for p in model.parameters() if p.grad is not None]
    return not norms or bool(torch.isfinite(torch.stack(norms)).all())


def scheduled_lr(config: TrainConfig, global_step: int, total_steps: int) -> float:
    """The learning rate of 0-based step ``global_step`` of ``total_steps`` planned ones.

    A pure function of the step, so a resumed run takes the same steps as a straight one.
    ``cosine``: lr · (1 + cos(π g / G)) / 2 (SGDR's annealing without restarts)."""
    if config.lr_schedule == "constant":
        return config.learning_rate
    progress = min(global_step / max(total_steps, 1), 1.0)
    return config.learning_rate * 0.5 * (1.0 + math.cos(math.pi * progress))


def _set_lr(run: _Run, steps_per_epoch: int) -> None:
    lr = scheduled_lr(run.config, run.state.global_step, run.config.epochs * steps_per_epoch)
    for group in run.optimizer.param_groups:
        group["lr"] = lr


def _training_step(run: _Run, train_data: BatchSource, global_idx: Tensor) -> None:
    """One optimiser step on a global batch; stops at a non-finite loss or gradient."""
    info, state = run.info, run.state
    batch = _to_device(run.pool.get_batch(shard(global_idx, info)), info.device)
    out = run.ddp_model(batch)
    if state.epoch < run.config.point_warmup_epochs:
        losses = run.model.point_losses(out, batch["y"])
    else:
        losses = run.model.sample_losses(out, batch["y"], nll_beta=run.config.nll_beta,
                                         faithful=run.config.student_t_loss == "faithful")
    # Scaled so that DDP's average over ranks is the global batch mean.
    loss = losses.sum() * (info.world_size / len(global_idx))
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    batch_sum = float(all_reduce_sum(losses.detach().sum().double().cpu(), info))
    where = {"epoch": state.epoch + 1, "step": state.step + 1, "global_step": state.global_step + 1}
    if not math.isfinite(batch_sum):
        raise NonFiniteLossError("training loss", **where)
    if not _gradients_finite(run.model):
        raise NonFiniteLossError("gradient", **where)
    run.optimizer.step()
    state.loss_sum += batch_sum
    state.loss_count += len(global_idx)
    state.step += 1
    state.global_step += 1


def _train_epoch(
    run: _Run,
    train_data: BatchSource,
    stop: _GracefulStop,
    on_step: Callable[[int], None] | None,
) -> int:
    """The remaining steps of the current epoch; returns its number of steps."""
    config, state = run.config, run.state
    batches = _epoch_batches(len(train_data), run)
    run.model.train()
    bar = progress_bar(  # a tqdm bar on a terminal, lines in a log file
        total=len(batches),
        initial=state.step,
        desc=f"{run.name} epoch {state.epoch + 1}/{config.epochs}",
        disable=not (config.progress and run.info.is_main),
        leave=False,
    )
    for step in range(state.step, len(batches)):
        _set_lr(run, len(batches))
        _training_step(run, train_data, batches[step])
        bar.update(1)
        bar.set_postfix(loss=f"{state.loss_sum / state.loss_count:.4f}")
        if config.checkpoint_every and state.global_step % config.checkpoint_every == 0:
            run.note_elapsed()
            run.save_resume_state()
        if on_step is not None:
            on_step(state.global_step)
        if stop.requested:
            raise KeyboardInterrupt(f"signal {stop.requested}")
    bar.close()
    return len(batches)


def _validate_and_keep_best(run: _Run, val_data: BatchSource) -> tuple[float, float, bool]:
    """(validation loss, MAE in deg, improved); saves the model when it improved."""
    state, info = run.state, run.info
    val_loss, val_mae = evaluate_loss(
        run.model, val_data, batch_size=run.config.eval_batch_size, info=info
    )
    if not math.isfinite(val_loss):
        raise NonFiniteLossError(
            "validation loss", epoch=state.epoch + 1, step=state.step, global_step=state.global_step
        )
    improved = val_loss < state.best_val_loss
    if not improved:
        state.bad_epochs += 1
        return val_loss, val_mae, False
    state.best_val_loss, state.best_epoch, state.bad_epochs = val_loss, state.epoch, 0
    if info.is_main:
        ckpt.save_model(
            run.out_dir,
            run.model,
            name=run.name,
            normalizer=run.normalizer,
            metadata={
                "epoch": state.epoch + 1,
                "val_loss": val_loss,
                "val_mae_deg": val_mae,
                "train_config": run.config.to_dict(),
                "world_size": info.world_size,
            },
            sample_rate_hz=run.sample_rate_hz,
        )
    return val_loss, val_mae, True


def _end_epoch(run: _Run, row: dict[str, Any]) -> None:
    """Log the epoch, move on, apply early stopping, save the resume state."""
    state = run.state
    state.history.append(row)
    state.epoch, state.step, state.loss_sum, state.loss_count = state.epoch + 1, 0, 0.0, 0
    if state.bad_epochs >= run.config.patience:
        state.done = True
    run.note_elapsed()
    if run.info.is_main:
        _write_log(run.out_dir, state.history)
    run.save_resume_state()


def _run_epochs(
    run: _Run,
    train_data: BatchSource,
    val_data: BatchSource,
    on_step: Callable[[int], None] | None,
) -> None:
    """Epochs until the budget or early stopping; an interrupt saves the last step."""
    state = run.state
    stop = _GracefulStop()
    try:
        while not state.done and state.epoch < run.config.epochs:
            epoch_start = time.perf_counter()
            n_steps = _train_epoch(run, train_data, stop, on_step)
            train_loss = state.loss_sum / max(state.loss_count, 1)
            val_loss, val_mae, improved = _validate_and_keep_best(run, val_data)
            row = {
                "epoch": state.epoch + 1,
                "train_loss": train_loss,
                "val_loss": val_loss,
                "val_mae_deg": val_mae,
                "best": int(improved),
                "epoch_seconds": round(time.perf_counter() - epoch_start, 3),
                "steps": n_steps,
            }
            _end_epoch(run, row)
    except KeyboardInterrupt:
        # Keep everything up to the last finished step, then let the interrupt through.
        run.note_elapsed()
        run.save_resume_state()
        raise
    finally:
        stop.restore()


def _has_novelty(model: SideslipModel) -> bool:
    core = model.epistemic_core() if hasattr(model, "epistemic_core") else model
    return getattr(core, "novelty", None) is not None


def state_has_best(run: _Run) -> bool:
    return run.state.best_epoch >= 0 and (run.out_dir / ckpt.MODEL_FILE).is_file()


def _calibrate_best(run: _Run, train_data: BatchSource, val_data: BatchSource) -> None:
    """Fit the novelty term of the saved best model (uahl.ml.novelty) and save it again;
    the training weights stay as they are (a resumed run continues from them)."""
    from uahl.ml import novelty

    best, _, _ = ckpt.load_model(run.out_dir, map_location=run.info.device)
    summary = novelty.calibrate(best, train_data, val_data, batch_size=run.config.eval_batch_size)
    ckpt.update_model(run.out_dir, best, metadata={"epistemic": summary})


def train(
    name: str,
    model_config: WindowSpec,
    train_data: BatchSource,
    val_data: BatchSource,
    *,
    normalizer: Normalizer,
    out_dir: str | Path,
    config: TrainConfig | None = None,
    resume: bool = False,
    device: str | None = None,
    on_step: Callable[[int], None] | None = None,
    sample_rate_hz: float | None = None,
) -> TrainResult:
    """Train model ``name`` and write its checkpoint to ``out_dir``.

    ``out_dir`` receives the best epoch's model (``model.safetensors``, ``config.json``,
    ``normalizer.json``), ``train_log.csv`` and the resume state ``last/``. With
    ``resume=True`` training continues from ``last/`` (same data and config expected).
    ``on_step(global_step)`` is called after each optimiser step (progress hooks, tests).
    ``sample_rate_hz`` (default: measured from ``train_data.recordings`` where it has
    them) is stored in config.json as the model's rate. A non-finite loss or gradient
    stops training with :class:`NonFiniteLossError`. Under torchrun each process calls
    this with the same arguments.
    """
    config = config or TrainConfig()
    info = init_distributed(device)
    _check_data(train_data, val_data, model_config)
    model, optimizer, key_gen = _build(name, model_config, normalizer, config, info)
    ddp_model: torch.nn.Module = model
    run = _Run(
        name=name,
        config=config,
        model=model,
        ddp_model=model,
        optimizer=optimizer,
        key_gen=key_gen,
        info=info,
        normalizer=normalizer,
        out_dir=Path(out_dir),
        sample_rate_hz=sample_rate_hz if sample_rate_hz is not None else _data_rate(train_data),
    )
    model.sample_rate_hz = run.sample_rate_hz
    if resume:
        _restore(run)
    if info.active:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[info.device.index] if info.device.type == "cuda" else None
        )
        run.ddp_model = ddp_model
    _set_pool(run, train_data)
    run.start_time = time.perf_counter() - run.state.elapsed
    _run_epochs(run, train_data, val_data, on_step)
    if info.is_main and _has_novelty(model) and state_has_best(run):
        _calibrate_best(run, train_data, val_data)
    state = run.state
    return TrainResult(
        out_dir=run.out_dir,
        history=list(state.history),
        best_epoch=int(state.best_epoch) + 1,
        best_val_loss=float(state.best_val_loss),
        stopped_early=bool(state.done),
        train_seconds=float(state.elapsed),
        final_state={k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
    )
