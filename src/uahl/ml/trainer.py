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
from typing import Any, Protocol

import torch
import torch.distributed as dist
from torch import Tensor
from tqdm.auto import tqdm

from uahl.atomic import write_text_atomic
from uahl.data.windows import Normalizer
from uahl.ml import checkpoint as ckpt
from uahl.ml.distributed import (
    DistInfo,
    all_reduce_sum,
    convert_global_batchnorm,
    init_distributed,
    shard,
)
from uahl.ml.informer import Informer
from uahl.ml.interface import SideslipModel, WindowSpec
from uahl.ml.registry import build_model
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


@dataclass(frozen=True)
class TrainConfig:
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

    def __post_init__(self) -> None:
        checks = {
            "epochs": self.epochs >= 1,
            "batch_size": self.batch_size >= 1,
            "learning_rate": self.learning_rate > 0,
            "patience": self.patience >= 1,
            "train_stride": self.train_stride >= 1,
            "val_stride": self.val_stride >= 1,
            "checkpoint_every": self.checkpoint_every >= 0,
            "eval_batch_size": self.eval_batch_size >= 1,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(
                "invalid TrainConfig: " + ", ".join(f"{k}={getattr(self, k)!r}" for k in bad)
            )

    @classmethod
    def preset(cls, name: str, model_config: WindowSpec, **overrides: Any) -> TrainConfig:
        """``paper``: the model config's lr/batch/epochs on every window. ``compact``:
        every 50th training window (20th validation window), at most 5 epochs, patience 2
        — a few minutes per model on one CPU core for the 5 h default benchmark."""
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
                "patience": 2,
                "train_stride": 50,
                "val_stride": 20,
            }
        else:
            raise ValueError(f"unknown preset {name!r}; known: paper, compact")
        return cls(**{**base, **extra, **overrides})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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
) -> TrainResult:
    """Train model ``name`` and write its checkpoint to ``out_dir``.

    ``out_dir`` receives the best epoch's model (``model.safetensors``, ``config.json``,
    ``normalizer.json``), ``train_log.csv`` and the resume state ``last/``. With
    ``resume=True`` training continues from ``last/`` (same data and config expected).
    ``on_step(global_step)`` is called after each optimiser step (progress hooks, tests).
    Under torchrun each process calls this with the same arguments.
    """
    config = config or TrainConfig()
    out_dir = Path(out_dir)
    info = init_distributed(device)
    if len(train_data) == 0 or len(val_data) == 0:
        raise ValueError(
            f"need training and validation windows, got {len(train_data)} and {len(val_data)}"
            f" (a window needs L + F = {model_config.encoder_length + model_config.forecast_length}"
            " consecutive rows inside one scenario)"
        )

    torch.manual_seed(config.seed)  # identical initial weights on every rank
    model = build_model(name, model_config)
    model.set_target_scaling(normalizer.target_mean, normalizer.target_std)
    key_gen = torch.Generator().manual_seed(config.seed + 1)
    if isinstance(model, Informer):
        model.set_key_generator(key_gen)
    if info.active:
        model = convert_global_batchnorm(model)
    model.to(info.device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate, foreach=True)
    torch.manual_seed(config.seed + 7919 * (info.rank + 1))  # dropout stream of this rank

    state: dict[str, Any] = {
        "epoch": 0,
        "step": 0,
        "global_step": 0,
        "loss_sum": 0.0,
        "loss_count": 0,
        "best_val_loss": math.inf,
        "best_epoch": -1,
        "bad_epochs": 0,
        "history": [],
        "done": False,
        "elapsed": 0.0,
    }
    last = out_dir / LAST_DIR
    if resume:
        found = ckpt.find_training_state(last)
        if found is None:
            raise FileNotFoundError(f"no resume state in {last}")
        weights, opt_tensors, rng, saved = ckpt.load_training_state(found)
        if saved.get("model") != name:
            raise ValueError(f"resume state is for model {saved.get('model')!r}, not {name!r}")
        model.load_state_dict(weights)
        ckpt.optimizer_from_tensors(optimizer, opt_tensors, saved.pop("optimizer"))
        key_gen.set_state(rng["key_sampling"])
        rank_key = f"torch.rank{info.rank}"
        if rank_key in rng:
            torch.set_rng_state(rng[rank_key])
        if f"cuda.rank{info.rank}" in rng:
            torch.cuda.set_rng_state(rng[f"cuda.rank{info.rank}"], info.device)
        state.update({k: saved[k] for k in state if k in saved})

    ddp_model: torch.nn.Module = model
    if info.active:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[info.device.index] if info.device.type == "cuda" else None
        )

    def save_resume_state() -> None:
        rng = _rng_state(key_gen, info)  # collective: every rank takes part
        if info.is_main:
            ckpt.save_training_state(
                last,
                model=model,
                name=name,
                normalizer=normalizer,
                optimizer=optimizer,
                rng=rng,
                state={**state, "model": name, "train_config": config.to_dict()},
            )

    n_train = len(train_data)
    start_time = time.perf_counter() - float(state["elapsed"])
    stopped_early = False
    stop = _GracefulStop()
    try:
        while not state["done"] and state["epoch"] < config.epochs:
            epoch = state["epoch"]
            order_gen = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch)
            order = torch.randperm(n_train, generator=order_gen)
            batches = order.split(config.batch_size)
            if info.active and len(batches[-1]) < info.world_size:
                batches = batches[:-1]  # a rank would get no rows
            model.train()
            epoch_start = time.perf_counter()
            bar = tqdm(
                total=len(batches),
                initial=state["step"],
                desc=f"{name} epoch {epoch + 1}/{config.epochs}",
                disable=not (config.progress and info.is_main),
                leave=False,
            )
            for step in range(state["step"], len(batches)):
                global_idx = batches[step]
                batch = _to_device(train_data.get_batch(shard(global_idx, info)), info.device)
                losses = model.sample_losses(ddp_model(batch), batch["y"])
                # Scaled so that DDP's average over ranks is the global batch mean.
                loss = losses.sum() * (info.world_size / len(global_idx))
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                batch_sum = all_reduce_sum(losses.detach().sum().double().cpu(), info)
                state["loss_sum"] += float(batch_sum)
                state["loss_count"] += len(global_idx)
                state["step"] = step + 1
                state["global_step"] += 1
                bar.update(1)
                bar.set_postfix(loss=f"{state['loss_sum'] / state['loss_count']:.4f}")
                if config.checkpoint_every and state["global_step"] % config.checkpoint_every == 0:
                    state["elapsed"] = time.perf_counter() - start_time
                    save_resume_state()
                if on_step is not None:
                    on_step(state["global_step"])
                if stop.requested:
                    raise KeyboardInterrupt(f"signal {stop.requested}")
            bar.close()
            val_loss, val_mae = evaluate_loss(
                model, val_data, batch_size=config.eval_batch_size, info=info
            )
            improved = val_loss < state["best_val_loss"]
            if improved:
                state["best_val_loss"], state["best_epoch"], state["bad_epochs"] = (
                    val_loss,
                    epoch,
                    0,
                )
                if info.is_main:
                    ckpt.save_model(
                        out_dir,
                        model,
                        name=name,
                        normalizer=normalizer,
                        metadata={
                            "epoch": epoch + 1,
                            "val_loss": val_loss,
                            "val_mae_deg": val_mae,
                            "train_config": config.to_dict(),
                            "world_size": info.world_size,
                        },
                    )
            else:
                state["bad_epochs"] += 1
            state["history"].append(
                {
                    "epoch": epoch + 1,
                    "train_loss": state["loss_sum"] / max(state["loss_count"], 1),
                    "val_loss": val_loss,
                    "val_mae_deg": val_mae,
                    "best": int(improved),
                    "epoch_seconds": round(time.perf_counter() - epoch_start, 3),
                    "steps": len(batches),
                }
            )
            state.update({"epoch": epoch + 1, "step": 0, "loss_sum": 0.0, "loss_count": 0})
            if state["bad_epochs"] >= config.patience:
                state["done"] = stopped_early = True
            state["elapsed"] = time.perf_counter() - start_time
            if info.is_main:
                _write_log(out_dir, state["history"])
            save_resume_state()
    except KeyboardInterrupt:
        # Keep everything up to the last finished step, then let the interrupt through.
        state["elapsed"] = time.perf_counter() - start_time
        save_resume_state()
        raise
    finally:
        stop.restore()
    return TrainResult(
        out_dir=out_dir,
        history=list(state["history"]),
        best_epoch=int(state["best_epoch"]) + 1,
        best_val_loss=float(state["best_val_loss"]),
        stopped_early=stopped_early or bool(state["done"]),
        train_seconds=float(state["elapsed"]),
        final_state={k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
    )
