"""Dataset folder → split → normaliser → windows → trained model; checkpoint → predictions.

The functions behind ``uahl train`` and ``uahl predict`` (the CLI only parses options).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from uahl.atomic import atomic_path
from uahl.data.io import load_dataset
from uahl.data.recording import Recording, same_rate
from uahl.data.splits import SplitManifest, read_split, split_scenarios, write_split
from uahl.data.windows import Normalizer, WindowDataset
from uahl.errors import ConfigError, DataError
from uahl.ml.checkpoint import load_model
from uahl.ml.interface import Horizon, SideslipModel, WindowSpec
from uahl.ml.registry import make_config
from uahl.ml.trainer import TrainConfig, TrainResult, train
from uahl.signals import DEG, SAMPLE_RATE_HZ, TARGET

SPLIT_FILE = "split.json"


def checkpoint_rate(config_json: dict[str, Any]) -> float:
    """The training rate stored in a checkpoint's config.json (50 Hz for older ones)."""
    return float(config_json.get("sample_rate_hz", SAMPLE_RATE_HZ))


def check_sample_rate(recordings: list[Recording], rate_hz: float) -> None:
    """Refuse a recording whose measured rate is not the model's training rate.

    The models count samples (L = 100 is 2 s only at 50 Hz), so a window of another rate
    spans another time and the network was never trained on it. Refused, not resampled:
    resample with ``uahl.data`` first.
    """
    for rec in recordings:
        rate = rec.measured_rate
        if rate is not None and not same_rate(rate, rate_hz):
            raise DataError(
                f"measured sample rate {rate:.4g} Hz (median time step {1e3 / rate:.4g} ms) "
                f"differs from the {rate_hz:.4g} Hz the ML model was trained at; its windows "
                f"count samples, so resample the recording to {rate_hz:.4g} Hz first",
                file=rec.source or rec.name,
                column="time",
            )


def check_targets(recordings: list[Recording], scenario_ids: list[str], split: str) -> None:
    """Training and validation scenarios need β: refuse one without it (no NaN windows)."""
    wanted = set(scenario_ids)
    for rec in recordings:
        for sc in rec.scenarios:
            if sc.scenario_id not in wanted:
                continue
            if rec.target is None or not np.isfinite(rec.target[sc.start : sc.stop]).any():
                what = "has no β column" if rec.target is None else "has β = NaN throughout"
                raise DataError(
                    f"{split} scenario {sc.scenario_id!r} {what} ({TARGET.key!r}); ML training "
                    f"and validation need the reference β (leave the recording out, or use it "
                    f"for prediction only)",
                    file=rec.source or rec.name,
                    column=TARGET.key,
                )


@dataclass
class PreparedData:
    recordings: list[Recording]
    split: SplitManifest
    normalizer: Normalizer
    train: WindowDataset
    validation: WindowDataset


def prepare_data(
    recordings: list[Recording],
    window: WindowSpec,
    *,
    split: SplitManifest | None = None,
    seed: int = 0,
    train_stride: int = 1,
    val_stride: int = 1,
) -> PreparedData:
    """Scenario split (seeded, 70/10/20 by duration), train-only normaliser, window datasets.

    Every training and validation scenario must carry β (:func:`check_targets`).
    """
    split = split or split_scenarios(recordings, seed=seed)
    if not split.train or not split.validation:
        raise DataError(
            f"need training and validation scenarios, got {len(split.train)} and "
            f"{len(split.validation)} (more or shorter scenarios are needed)"
        )
    check_targets(recordings, list(split.train), "training")
    check_targets(recordings, list(split.validation), "validation")
    normalizer = Normalizer.fit(recordings, split.train)
    kw = {
        "encoder_length": window.encoder_length,
        "context_length": window.context_length,
        "forecast_length": window.forecast_length,
        "normalizer": normalizer,
    }
    train_ds = WindowDataset(recordings, scenario_ids=split.train, stride=train_stride, **kw)
    val_ds = WindowDataset(recordings, scenario_ids=split.validation, stride=val_stride, **kw)
    return PreparedData(recordings, split, normalizer, train_ds, val_ds)


def train_on_folder(
    data_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    model: str,
    preset: str = "compact",
    split_file: str | os.PathLike | None = None,
    model_overrides: dict[str, Any] | None = None,
    train_overrides: dict[str, Any] | None = None,
    resume: bool = False,
    device: str | None = None,
    echo: Callable[[str], None] | None = None,
) -> TrainResult:
    """Train ``model`` on a dataset folder; the split is written to ``out_dir/split.json``.

    ``split_file``: a split.json, a method (``time-continuous``, ``scenario``) or None for
    the data's default (:func:`uahl.data.continuous.choose`); ``echo`` gets its name.
    """
    out_dir = Path(out_dir)
    model_config = make_config(model, preset, **(model_overrides or {}))
    config = TrainConfig.preset(preset, model_config, **(train_overrides or {}))
    from uahl.data.continuous import prepare as prepare_split

    if split_file is None and resume and (out_dir / SPLIT_FILE).is_file():
        split_file = out_dir / SPLIT_FILE
    chosen = prepare_split(data_dir, split_file, load_scenario_data=load_dataset)
    if echo is not None:
        echo(chosen.choice.describe())
    recordings, split = chosen.recordings, chosen.split
    data = prepare_data(
        recordings,
        model_config,
        split=split,
        seed=config.seed,
        train_stride=config.train_stride,
        val_stride=config.val_stride,
    )
    if int(os.environ.get("RANK", "0")) == 0:
        write_split(out_dir / SPLIT_FILE, data.split)
    return train(
        model,
        model_config,
        data.train,
        data.validation,
        normalizer=data.normalizer,
        out_dir=out_dir,
        config=config,
        resume=resume,
        device=device,
    )


def _check_dataset_rate(model: SideslipModel, dataset: WindowDataset) -> None:
    """A WindowDataset's recordings must be at the model's training rate (where known)."""
    rate = getattr(model, "sample_rate_hz", None)
    recordings = getattr(dataset, "recordings", None)
    if rate is None or recordings is None or len(dataset) == 0:
        return
    used = np.unique(dataset.recording_index)
    check_sample_rate([recordings[int(i)] for i in used], rate)


PREDICTION_KEYS = ("beta", "variance", "delta", "sigma", "nu")
PREDICT_BATCH_SIZE = 512
"""Windows per forward pass. With two threads 512 was faster than 256 (the parallel
regions of a smaller batch wait more on a shared machine; bench/bench_predict.py)."""


def predict_windows(
    model: SideslipModel,
    dataset: WindowDataset,
    *,
    batch_size: int = PREDICT_BATCH_SIZE,
    horizon: Horizon = "L",
    num_threads: int | None = None,
    on_batch: Callable[[int, int], None] | None = None,
) -> dict[str, np.ndarray]:
    """SI predictions for every window: beta (rad), variance/delta (rad²), sigma, nu.

    ``horizon="L"``: arrays (N,) at t = L (the decoder computes only that row);
    ``"all"``: arrays (N, F+1) for t = L … L+F. ``variance`` is the unclipped ν/(ν−2)·σ²,
    ``delta`` = min(variance, 1 deg²); the last four only for Student-t models. Runs in
    eval mode without autograd and restores the model's mode. A model that knows its
    training rate (trained or loaded here) refuses recordings at another rate.
    ``num_threads``: torch threads for this call only (restored after; None: unchanged).
    On a machine shared with other jobs one thread used a third of the CPU time per
    window of two (docs/ml.md, "Measured batch-prediction speed"). ``on_batch(k, n)``
    is called after each batch of k of the n windows (a progress bar's update).
    """
    if batch_size < 1:
        raise ConfigError(f"batch_size must be >= 1, got {batch_size}")
    steps = model.output_steps(horizon)
    _check_dataset_rate(model, dataset)
    n = len(dataset)
    device = next(model.parameters()).device
    out: dict[str, np.ndarray] = {}
    was_training, threads = model.training, torch.get_num_threads()
    model.eval()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        with torch.inference_mode():
            for start in range(0, n, batch_size):
                stop = min(start + batch_size, n)
                batch = dataset.get_batch(np.arange(start, stop))
                inputs = {k: batch[k].to(device) for k in ("x_enc", "x_dec")}
                pred = model.to_si(model(inputs, horizon=horizon))
                for key in PREDICTION_KEYS:
                    value = getattr(pred, key)
                    if value is not None:
                        if key not in out:
                            out[key] = np.empty((n, steps), dtype=np.float64)
                        out[key][start:stop] = value.double().cpu().numpy()
                if on_batch is not None:
                    on_batch(stop - start, n)
    finally:
        model.train(was_training)
        torch.set_num_threads(threads)
    if not out:  # no windows: empty arrays of the model's outputs
        keys = PREDICTION_KEYS if model.output == "student_t" else ("beta",)
        out = {k: np.empty((0, steps)) for k in keys}
    return {k: v[:, 0] if horizon == "L" else v for k, v in out.items()}


def predict_folder(
    checkpoint: str | os.PathLike,
    data_dir: str | os.PathLike,
    out_file: str | os.PathLike,
    *,
    scenarios: str = "all",
    batch_size: int = PREDICT_BATCH_SIZE,
) -> pd.DataFrame:
    """Write β (deg) and δ (deg²) at t = L for every window of ``data_dir`` to a CSV.

    ``scenarios``: ``all`` or a split name (``train``, ``validation``, ``test``,
    ``fusion_fit``, ``fusion_check``) of the checkpoint's ``split.json``.
    """
    from uahl.data.continuous import load_for_split

    model, normalizer, config_json = load_model(checkpoint)
    split_path = Path(checkpoint) / SPLIT_FILE
    split = read_split(split_path) if split_path.is_file() else None
    recordings = load_for_split(data_dir, split, load_scenario_data=load_dataset)
    check_sample_rate(recordings, checkpoint_rate(config_json))
    ids = None
    if scenarios != "all":
        if split is None:
            raise DataError("no split.json beside the checkpoint", file=str(split_path))
        ids = getattr(split, scenarios)
    w = model.window
    dataset = WindowDataset(
        recordings,
        scenario_ids=ids,
        encoder_length=w.encoder_length,
        context_length=w.context_length,
        forecast_length=w.forecast_length,
        normalizer=normalizer,
    )
    if len(dataset) == 0:
        raise DataError(
            f"no window of {w.encoder_length + w.forecast_length} rows fits in any scenario",
            file=str(data_dir),
        )
    pred = predict_windows(model, dataset, batch_size=batch_size)
    table = dataset.window_table()
    frame = pd.DataFrame(
        {
            "recording": table["recording"],
            "scenario_id": table["scenario_id"],
            "row": table["row_t"],
            "time": table["time_t"],
            "beta_ml_deg": pred["beta"] / DEG,
        }
    )
    if "delta" in pred:
        frame["delta_ml_deg2"] = pred["delta"] / DEG**2
        frame["variance_ml_deg2"] = pred["variance"] / DEG**2
        frame["sigma_ml_deg"] = pred["sigma"] / DEG
        frame["nu_ml"] = pred["nu"]
    # β at t = L straight from the dataset's arrays (no copy of every window's inputs).
    target = dataset.target[dataset.starts + (w.encoder_length - 1)].astype(np.float64)
    if not np.all(np.isnan(target)):
        frame["beta_true_deg"] = target / DEG
    # Unix times need more digits than the predictions: format them apart.
    written = frame.assign(time=frame["time"].map(lambda t: f"{t:.4f}"))
    with atomic_path(out_file) as tmp:
        written.to_csv(tmp, index=False, float_format="%.7g")
    return frame


__all__ = [
    "check_sample_rate",
    "check_targets",
    "checkpoint_rate",
    "PREDICTION_KEYS",
    "PreparedData",
    "predict_folder",
    "predict_windows",
    "prepare_data",
    "train_on_folder",
]
