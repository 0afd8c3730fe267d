"""Dataset folder → split → normaliser → windows → trained model; checkpoint → predictions.

The functions behind ``uahl train`` and ``uahl predict`` (the CLI only parses options).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from uahl.atomic import atomic_path
from uahl.data.io import load_dataset
from uahl.data.recording import Recording
from uahl.data.splits import SplitManifest, read_split, split_scenarios, write_split
from uahl.data.windows import Normalizer, WindowDataset
from uahl.errors import DataError
from uahl.ml.checkpoint import load_model
from uahl.ml.interface import SideslipModel, WindowSpec
from uahl.ml.registry import make_config
from uahl.ml.trainer import TrainConfig, TrainResult, train
from uahl.signals import DEG

SPLIT_FILE = "split.json"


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
    """Scenario split (seeded, SPEC "Splits"), train-only normaliser, window datasets."""
    split = split or split_scenarios(recordings, seed=seed)
    if not split.train or not split.validation:
        raise DataError(
            f"need training and validation scenarios, got {len(split.train)} and "
            f"{len(split.validation)} (more or shorter scenarios are needed)"
        )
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
) -> TrainResult:
    """Train ``model`` on a dataset folder; the split is written to ``out_dir/split.json``."""
    out_dir = Path(out_dir)
    model_config = make_config(model, preset, **(model_overrides or {}))
    config = TrainConfig.preset(preset, model_config, **(train_overrides or {}))
    recordings = load_dataset(data_dir)
    split = None
    if split_file is not None:
        split = read_split(split_file)
    elif resume and (out_dir / SPLIT_FILE).is_file():
        split = read_split(out_dir / SPLIT_FILE)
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


def predict_windows(
    model: SideslipModel, dataset: WindowDataset, *, batch_size: int = 512
) -> dict[str, np.ndarray]:
    """SI predictions at t = L for every window: beta (rad), variance/delta (rad²), sigma, nu."""
    parts: dict[str, list[np.ndarray]] = {}
    device = next(model.parameters()).device
    for start in range(0, len(dataset), batch_size):
        idx = np.arange(start, min(start + batch_size, len(dataset)))
        batch = {k: v.to(device) for k, v in dataset.get_batch(idx).items()}
        pred = model.predict(batch)
        for key in ("beta", "variance", "delta", "sigma", "nu"):
            value = getattr(pred, key)
            if value is not None:
                parts.setdefault(key, []).append(value[:, 0].double().cpu().numpy())
    return {k: np.concatenate(v) for k, v in parts.items()}


def predict_folder(
    checkpoint: str | os.PathLike,
    data_dir: str | os.PathLike,
    out_file: str | os.PathLike,
    *,
    scenarios: str = "all",
    batch_size: int = 512,
) -> pd.DataFrame:
    """Write β (deg) and δ (deg²) at t = L for every window of ``data_dir`` to a CSV.

    ``scenarios``: ``all`` or a split name (``train``, ``validation``, ``test``,
    ``fusion_fit``, ``fusion_check``) of the checkpoint's ``split.json``.
    """
    model, normalizer, _ = load_model(checkpoint)
    recordings = load_dataset(data_dir)
    ids = None
    if scenarios != "all":
        split_path = Path(checkpoint) / SPLIT_FILE
        if not split_path.is_file():
            raise DataError("no split.json beside the checkpoint", file=str(split_path))
        ids = getattr(read_split(split_path), scenarios)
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
    with torch.inference_mode():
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
    target = dataset.get_batch(np.arange(len(dataset)))["y"][:, 0].double().numpy()
    if not np.all(np.isnan(target)):
        frame["beta_true_deg"] = target / DEG
    # Unix times need more digits than the predictions: format them apart.
    written = frame.assign(time=frame["time"].map(lambda t: f"{t:.4f}"))
    with atomic_path(out_file) as tmp:
        written.to_csv(tmp, index=False, float_format="%.7g")
    return frame


__all__ = [
    "PreparedData",
    "predict_folder",
    "predict_windows",
    "prepare_data",
    "train_on_folder",
]
