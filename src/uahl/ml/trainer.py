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

This module holds the settings (:class:`TrainConfig` and its presets) and :func:`train`,
which builds a run; the epoch loop is :mod:`uahl.ml.train_loop`, the run's state, its
checkpoints and the resume :mod:`uahl.ml.train_state`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import Tensor

from uahl.config import Config, Constraints, Interval, Options, positive
from uahl.data.recording import common_rate
from uahl.data.windows import Normalizer
from uahl.errors import ConfigError, DataError
from uahl.ml import checkpoint as ckpt
from uahl.ml.distributed import DistInfo, convert_global_batchnorm, init_distributed
from uahl.ml.interface import SideslipModel, WindowSpec
from uahl.ml.registry import build_model
from uahl.ml.train_loop import BatchSource, _run_epochs, _set_pool
from uahl.ml.train_state import LAST_DIR as LAST_DIR  # re-exported: the resume folder's name
from uahl.ml.train_state import _restore, _Run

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
    good as the network trained for the mean alone; its kept epoch is the one of the lowest
    validation MAE (``TrainResult.best_val_loss`` then holds that MAE, deg). Point models
    ignore it."""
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
        compact preset trains a Student-t head by the faithful loss (the paper's NLL lets
        the variance excuse the mean's errors at a short budget); the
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
                # Measured on the demo's benchmark (docs/ml.md, "Training strategies"):
                # Informer*'s test MAE against the exact β 0.168° by the paper's NLL,
                # 0.105° faithful, 0.095° for the same network trained for the mean.
                "student_t_loss": "faithful",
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
    stops training with :class:`~uahl.ml.train_loop.NonFiniteLossError`. Under torchrun
    each process calls this with the same arguments.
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
