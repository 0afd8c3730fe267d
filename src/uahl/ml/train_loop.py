"""The trainer's epoch loop: the seeded order of each epoch (``fixed`` or ``fresh`` draws,
the rare-regime weights), the learning-rate schedule, one optimiser step with its checks
for non-finite losses and gradients, validation with the best epoch's checkpoint, the
per-epoch CSV log, and the graceful stop on SIGINT/SIGTERM. :func:`uahl.ml.trainer.train`
builds the run and calls :func:`_run_epochs`; the run's state is :mod:`uahl.ml.train_state`.
"""

from __future__ import annotations

import csv
import io
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

from uahl.atomic import write_text_atomic
from uahl.config import Config
from uahl.errors import ConfigError, UahlError
from uahl.ml import checkpoint as ckpt
from uahl.ml.distributed import DistInfo, all_reduce_sum, shard
from uahl.ml.interface import SideslipModel
from uahl.ml.train_state import _Run
from uahl.progress import progress_bar
from uahl.signals import DEG

LOG_FILE = "train_log.csv"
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


def scheduled_lr(config: Config, global_step: int, total_steps: int) -> float:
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
    # The faithful loss trains μ for the mean: its epoch is kept (and patience counted) by
    # the mean's own validation score, the MAE; every other loss by the validation loss.
    criterion = val_mae if run.config.student_t_loss == "faithful" else val_loss
    improved = criterion < state.best_val_loss
    if not improved:
        state.bad_epochs += 1
        return val_loss, val_mae, False
    state.best_val_loss, state.best_epoch, state.bad_epochs = criterion, state.epoch, 0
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
