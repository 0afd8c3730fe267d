"""ONNX export of the sensor's networks (read back by :class:`uahl.sensor.backends.OnnxBackend`).

``export_onnx(bundle, out_dir)`` writes

* ``ml.onnx``: the ML model in eval mode for one static window (x_enc (1, L, 9), x_dec
  (1, B+F+1, 9), float32) with its SI conversion inside: outputs β (1, F+1) in rad and,
  for a Student-t model, the predictive variance (1, F+1) in rad². The ProbSparse key
  sample is the model's fixed eval buffer, so the graph has no random op;
* ``fusion_NAME.onnx`` for every DeepFusion of the bundle (DF, the gated DF and their
  variants; a cross-fit of them as one graph averaging its members): the
  module of :meth:`uahl.fusion.DeepFusion.torch_module` (input clip and scaling, nets,
  heads), X (n, k) float64 → β and raw variance (rad, rad²); the variance recalibration
  map (a monotone table, :mod:`uahl.fusion.calibration`) is applied after the graph, in
  Python, exactly as :meth:`DeepFusion.predict` does;
* ``onnx.json``: window, columns, input/output names, the opset and each graph's SHA-256
  (checked by the backend on load).

The files are written into a temporary folder and moved in with ``onnx.json`` last, so an
interrupted export leaves no graphs without their manifest.

onnx and onnxruntime are the optional extra ``onnx`` (``pip install uahl[onnx]``).
"""

from __future__ import annotations

import io
import json
import os
import warnings
from pathlib import Path

from uahl.atomic import atomic_dir, atomic_path, sha256_file, write_text_atomic
from uahl.fusion import CrossFitFusion, DeepFusion
from uahl.sensor.backends import (
    MANIFEST,
    ML_FILE,
    ONNX_FORMAT,
    OPSET,
    example_window,
    require_onnx,
    si_module,
)


def exportable_softplus(x):
    """log(1 + eˣ) without overflow, from ops onnxruntime has in float64 (it lacks Softplus
    there); equals torch's softplus to ~1e-9 at its threshold 20 and to rounding below."""
    import torch

    return torch.clamp(x, min=0.0) + torch.log(1.0 + torch.exp(-torch.abs(x)))


def _export(module, example: tuple, names_in, names_out, dynamic=None) -> bytes:
    import torch

    buf = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer notes on Python scalars in shapes
        torch.onnx.export(module, example, buf, dynamo=False, opset_version=OPSET,
                          input_names=list(names_in), output_names=list(names_out),
                          dynamic_axes=dynamic)  # fmt: skip
    return buf.getvalue()


def _write(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _export_ml(bundle, out_dir: Path) -> dict:
    import torch

    w = bundle.window
    model = si_module(bundle.ml_model.eval())
    example = example_window(w)
    with torch.no_grad():
        n_out = len(model(*example))
    outputs = ("beta", "variance")[:n_out]
    _write(out_dir / ML_FILE, _export(model, example, ("x_enc", "x_dec"), outputs))
    return {"file": ML_FILE, "inputs": ["x_enc", "x_dec"], "outputs": list(outputs),
            "encoder_length": w.encoder_length, "context_length": w.context_length,
            "forecast_length": w.forecast_length, "dtype": "float32"}  # fmt: skip


def _export_deep_fusion(name: str, fusion, out_dir: Path) -> dict:
    import torch

    x = torch.zeros(1, len(fusion.columns), dtype=torch.float64)
    file = f"fusion_{name}.onnx"
    rows = {0: "n"}  # any number of rows (the sensor feeds one)
    module = fusion.estimator.torch_module(softplus=exportable_softplus)
    _write(out_dir / file, _export(module, (x,), ("h",), ("beta", "variance_raw"),
                                   {"h": rows, "beta": rows, "variance_raw": rows}))  # fmt: skip
    return {"file": file, "columns": list(fusion.columns), "dtype": "float64"}


def _exportable(est) -> bool:
    """A DeepFusion, or a cross-fit of DeepFusions (one graph averaging its members)."""
    members = getattr(est, "members_", None)
    if isinstance(est, CrossFitFusion) and members:
        return all(isinstance(m, DeepFusion) for m in members)
    return isinstance(est, DeepFusion)


def export_onnx(bundle, out_dir: str | os.PathLike) -> Path:
    """Write the ML model and the DeepFusion nets of ``bundle`` as ONNX under ``out_dir``."""
    require_onnx()
    out_dir = Path(out_dir)
    # Into a temporary folder, moved in with onnx.json last: an interrupted export leaves
    # the folder as it was, never graphs without their manifest.
    with atomic_dir(out_dir, index=MANIFEST) as tmp:
        manifest = {"format": ONNX_FORMAT, "opset": OPSET, "ml": _export_ml(bundle, tmp),
                    "fusions": {}}  # fmt: skip
        for name, fusion in bundle.fusions.items():
            if _exportable(fusion.estimator):
                manifest["fusions"][name] = _export_deep_fusion(name, fusion, tmp)
        for entry in (manifest["ml"], *manifest["fusions"].values()):
            entry["sha256"] = sha256_file(tmp / entry["file"])
        write_text_atomic(tmp / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    return out_dir
