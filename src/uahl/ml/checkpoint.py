"""Checkpoints: safetensors weights + JSON config + normalisation statistics; never pickle.

A model folder holds ``model.safetensors`` (state dict, including the target scaling and
the fixed ProbSparse eval key samples), ``config.json`` (format, model name, config) and
``normalizer.json`` (the training split's statistics, :class:`uahl.data.windows.Normalizer`).
The resume state (``last/``) adds ``optimizer.safetensors`` (Adam moments as tensors, the
rest as JSON), ``rng.safetensors`` (every RNG state as uint8 tensors) and ``state.json``.
Loading reads tensors with :func:`safetensors.torch.load_file` and JSON only.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from uahl.atomic import atomic_path, write_text_atomic
from uahl.data.windows import Normalizer
from uahl.errors import DataError
from uahl.ml.interface import SideslipModel
from uahl.ml.registry import build_model, config_from_dict
from uahl.signals import SAMPLE_RATE_HZ

CHECKPOINT_FORMAT = "uahl-ml-checkpoint/1"
MODEL_FILE, CONFIG_FILE, NORMALIZER_FILE = "model.safetensors", "config.json", "normalizer.json"
OPTIMIZER_FILE, RNG_FILE, STATE_FILE = "optimizer.safetensors", "rng.safetensors", "state.json"


def _save_tensors(path: Path, tensors: dict[str, torch.Tensor], meta: dict[str, str]) -> None:
    with atomic_path(path) as tmp:
        save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, tmp, meta)


def _read_tensors(path: Path, device: str = "cpu") -> dict[str, torch.Tensor]:
    """safetensors file → tensors; a missing or corrupt file is a DataError naming it."""
    if not path.is_file():
        raise DataError("missing checkpoint file", file=str(path))
    try:
        return load_file(path, device=device)
    except (SafetensorError, OSError) as exc:
        raise DataError(f"not a readable safetensors file: {exc}", file=str(path)) from exc


def save_model(
    directory: str | os.PathLike,
    model: SideslipModel,
    *,
    name: str,
    normalizer: Normalizer,
    metadata: dict[str, Any] | None = None,
    sample_rate_hz: float | None = None,
) -> Path:
    """Write weights, config and normaliser into ``directory`` (each file atomically).

    ``sample_rate_hz``: the rate of the training recordings; windows count samples, so
    the model is only valid at that rate (:func:`uahl.ml.pipeline.check_sample_rate`).
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    _save_tensors(directory / MODEL_FILE, dict(model.state_dict()), {"format": CHECKPOINT_FORMAT})
    config = {
        "format": CHECKPOINT_FORMAT,
        "model": name,
        "config": model.config.to_dict(),
        "metadata": metadata or {},
    }
    if sample_rate_hz is not None:
        config["sample_rate_hz"] = float(sample_rate_hz)
    write_text_atomic(directory / CONFIG_FILE, json.dumps(config, indent=2) + "\n")
    normalizer.save(directory / NORMALIZER_FILE)
    return directory


def update_model(
    directory: str | os.PathLike, model: SideslipModel, *, metadata: dict[str, Any]
) -> Path:
    """Rewrite a model folder's weights and add ``metadata`` to its config.json (the
    config and normaliser stay): e.g. after calibrating buffers of the saved model."""
    directory = Path(directory)
    data = read_config(directory)
    data["metadata"] = {**data.get("metadata", {}), **metadata}
    _save_tensors(directory / MODEL_FILE, dict(model.state_dict()), {"format": CHECKPOINT_FORMAT})
    write_text_atomic(directory / CONFIG_FILE, json.dumps(data, indent=2) + "\n")
    return directory


def read_config(directory: str | os.PathLike) -> dict[str, Any]:
    path = Path(directory) / CONFIG_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read checkpoint config: {exc}", file=str(path)) from exc
    if data.get("format") != CHECKPOINT_FORMAT:
        raise DataError(
            f"not a uahl ML checkpoint (format {data.get('format')!r}, expected "
            f"{CHECKPOINT_FORMAT!r})",
            file=str(path),
        )
    return data


def load_model(
    directory: str | os.PathLike, *, map_location: str | torch.device = "cpu"
) -> tuple[SideslipModel, Normalizer, dict[str, Any]]:
    """(model in eval mode, normaliser, config.json contents) of a model folder.

    ``config.json["sample_rate_hz"]`` is the training rate (absent in checkpoints written
    before it was stored; :data:`uahl.signals.SAMPLE_RATE_HZ` is assumed for those).
    """
    directory = Path(directory)
    data = read_config(directory)
    try:
        config = config_from_dict(data["model"], data["config"], source=str(directory))
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"bad model config: {exc}", file=str(directory / CONFIG_FILE)) from exc
    model = build_model(data["model"], config)
    weights_path = directory / MODEL_FILE
    state = _read_tensors(weights_path, device=str(map_location))
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise DataError(f"weights do not fit the config: {exc}", file=str(weights_path)) from exc
    normalizer = Normalizer.load(directory / NORMALIZER_FILE)
    model.sample_rate_hz = float(data.get("sample_rate_hz", SAMPLE_RATE_HZ))
    return model.to(map_location).eval(), normalizer, data


# ------------------------------------------------------------------ optimizer state


def optimizer_to_tensors(
    optimizer: torch.optim.Optimizer,
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split ``optimizer.state_dict()`` into tensors and a JSON-able remainder."""
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, pstate in sd["state"].items():
        for key, value in pstate.items():
            if torch.is_tensor(value):
                tensors[f"state.{pid}.{key}"] = value
            else:
                scalars.setdefault(str(pid), {})[key] = value
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def optimizer_from_tensors(
    optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> None:
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        _, pid, key = name.split(".", 2)
        state.setdefault(int(pid), {})[key] = value
    for pid, values in meta.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(values)
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


# ------------------------------------------------------------------ resume state


def save_training_state(
    directory: str | os.PathLike,
    *,
    model: SideslipModel,
    name: str,
    normalizer: Normalizer,
    optimizer: torch.optim.Optimizer,
    rng: dict[str, torch.Tensor],
    state: dict[str, Any],
) -> Path:
    """Write the complete resume state to ``directory`` all at once (folder swap)."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=directory.parent, prefix=f".{directory.name}."))
    try:
        save_model(tmp, model, name=name, normalizer=normalizer)
        opt_tensors, opt_meta = optimizer_to_tensors(optimizer)
        _save_tensors(tmp / OPTIMIZER_FILE, opt_tensors, {"format": CHECKPOINT_FORMAT})
        _save_tensors(tmp / RNG_FILE, rng, {"format": CHECKPOINT_FORMAT})
        full_state = {**state, "optimizer": opt_meta}
        write_text_atomic(tmp / STATE_FILE, json.dumps(full_state, indent=1) + "\n")
        old = directory.with_name(directory.name + ".old")
        if directory.exists():
            shutil.rmtree(old, ignore_errors=True)
            os.replace(directory, old)
        os.replace(tmp, directory)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory


def find_training_state(directory: str | os.PathLike) -> Path | None:
    """The resume folder, also if a crash happened between the two renames of a save."""
    directory = Path(directory)
    for candidate in (directory, directory.with_name(directory.name + ".old")):
        if (candidate / STATE_FILE).is_file():
            return candidate
    return None


def load_training_state(
    directory: str | os.PathLike,
) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], dict[str, torch.Tensor], dict]:
    """(model state dict, optimizer tensors, rng tensors, state.json) of a resume folder."""
    directory = Path(directory)
    try:
        state = json.loads((directory / STATE_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read training state: {exc}", file=str(directory)) from exc
    return (
        _read_tensors(directory / MODEL_FILE),
        _read_tensors(directory / OPTIMIZER_FILE),
        _read_tensors(directory / RNG_FILE),
        state,
    )
