"""Fusion estimators on disk without pickle: ``STEM.json`` + ``STEM.safetensors``.

The JSON holds ``{"format": "uahl-fusion", "version": 1, "class": NAME, "uahl": VERSION,
"meta": META}`` with META the estimator's JSON-able state (hyper-parameters, fitted
scalars, the fitted variance maps); the safetensors file holds its arrays (float64).
Both are written atomically. ``load_fusion`` refuses unknown classes and formats.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

import uahl
from uahl.atomic import atomic_path, read_json, write_text_atomic
from uahl.errors import DataError

FORMAT, VERSION = "uahl-fusion", 1
_PLACEHOLDER = "__empty__"  # safetensors files need not be empty; keeps every file loadable


def _classes() -> dict:
    from uahl.fusion.registry import FUSION_CLASSES  # the registry imports the estimators

    return FUSION_CLASSES


def save_fusion(est, path_stem: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``path_stem.json`` and ``path_stem.safetensors``; returns both paths."""
    name = type(est).__name__
    if name not in _classes():
        raise DataError(f"save_fusion: {name} is not a fusion estimator")
    meta, arrays = est.get_state()
    stem = Path(path_stem)
    json_path, st_path = (
        stem.with_name(stem.name + ".json"),
        stem.with_name(stem.name + ".safetensors"),
    )
    tensors = {k: np.ascontiguousarray(v) for k, v in arrays.items()} or {_PLACEHOLDER: np.zeros(1)}
    with atomic_path(st_path) as tmp:
        save_file(tensors, str(tmp))
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "class": name,
        "uahl": uahl.__version__,
        "meta": meta,
    }
    write_text_atomic(json_path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return json_path, st_path


def load_fusion(path_stem: str | os.PathLike):
    """Read an estimator written by :func:`save_fusion`."""
    stem = Path(path_stem)
    json_path, st_path = (
        stem.with_name(stem.name + ".json"),
        stem.with_name(stem.name + ".safetensors"),
    )
    doc = read_json(json_path, what="fusion estimator")
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise DataError("not a uahl fusion file", file=str(json_path))
    if doc.get("version") != VERSION:
        raise DataError(
            f"fusion file version {doc.get('version')!r}, expected {VERSION}", file=str(json_path)
        )
    cls = _classes().get(doc.get("class"))
    if cls is None:
        raise DataError(f"unknown fusion class {doc.get('class')!r}", file=str(json_path))
    try:
        arrays = load_file(str(st_path))
    except (OSError, ValueError, SafetensorError) as exc:
        raise DataError(f"cannot read fusion arrays: {exc}", file=str(st_path)) from exc
    arrays.pop(_PLACEHOLDER, None)
    return cls.from_state(doc["meta"], arrays)
