"""ONNX export of the sensor's networks and an onnxruntime backend for :class:`VirtualSensor`.

``export_onnx(bundle, out_dir)`` writes

* ``ml.onnx``: the ML model in eval mode for one static window (x_enc (1, L, 9), x_dec
  (1, B+F+1, 9), float32) with its SI conversion inside: outputs β (1, F+1) in rad and,
  for a Student-t model, the predictive variance (1, F+1) in rad². The ProbSparse key
  sample is the model's fixed eval buffer, so the graph has no random op;
* ``fusion_DF.onnx`` (when the bundle has a DeepFusion "DF"): the DF nets with their input
  and output scaling, X (1, k) float64 → raw β and raw variance (rad, rad²); the variance
  recalibration map (a monotone table, :mod:`uahl.fusion.calibration`) is applied after
  the graph, in Python, exactly as :meth:`DeepFusion.predict` does;
* ``onnx.json``: window, columns, input/output names and the opset.

onnx and onnxruntime are the optional extra ``onnx`` (``pip install uahl[onnx]``).
"""

from __future__ import annotations

import io
import json
import os
import warnings
from pathlib import Path

import numpy as np

from uahl.atomic import atomic_path, read_json, write_text_atomic
from uahl.errors import ConfigError, DataError
from uahl.signals import N_INPUTS

OPSET = 17
ONNX_FORMAT = "uahl-sensor-onnx/1"
ML_FILE = "ml.onnx"
MANIFEST = "onnx.json"


def _require_onnx():
    try:
        import onnx  # noqa: F401
        import onnxruntime
    except ImportError as exc:  # the optional extra is missing
        raise ConfigError(
            "the ONNX backend needs onnx and onnxruntime: pip install 'uahl[onnx]'"
        ) from exc
    return onnxruntime


def _export(module, example: tuple, names_in, names_out, dynamic=None) -> bytes:
    import torch

    buf = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer notes on Python scalars in shapes
        torch.onnx.export(module, example, buf, dynamo=False, opset_version=OPSET,
                          input_names=list(names_in), output_names=list(names_out),
                          dynamic_axes=dynamic)  # fmt: skip
    return buf.getvalue()


def _softplus(x):
    """log(1 + eˣ) without overflow, from ops onnxruntime has in float64 (it lacks Softplus
    there); equals torch's softplus to ~1e-9 at its threshold 20 and to rounding below."""
    import torch

    return torch.clamp(x, min=0.0) + torch.log(1.0 + torch.exp(-torch.abs(x)))


def _df_module(est):
    """DeepFusion's prediction before its variance map, as a float64 torch module
    (the heads of :mod:`uahl.fusion.deep` written with :func:`_softplus`)."""
    import torch

    from uahl.fusion import deep

    eps, nu_min, loss = deep._EPS, deep._NU_MIN, est.loss

    class _DF(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = est.net_
            self.var_net = est.var_net_
            self.register_buffer("x_mean", torch.from_numpy(np.asarray(est.x_mean_, np.float64)))
            self.register_buffer("x_scale", torch.from_numpy(np.asarray(est.x_scale_, np.float64)))
            self.clip = bool(getattr(est, "clip_inputs", False))
            if self.clip:  # DeepFusion clips X to its fit data's range first
                self.register_buffer("x_min", torch.from_numpy(np.asarray(est.x_min_, np.float64)))
                self.register_buffer("x_max", torch.from_numpy(np.asarray(est.x_max_, np.float64)))

        def forward(self, x):
            if self.clip:
                x = torch.minimum(torch.maximum(x, self.x_min), self.x_max)
            xs = (x - self.x_mean) / self.x_scale
            raw = self.net(xs)
            if loss == "l2":
                var = _softplus(self.var_net(xs)[:, 0]) + eps
            elif loss == "gaussian_nll":
                var = _softplus(raw[:, 1]) + eps
            else:  # student_t_nll
                sigma = _softplus(raw[:, 1]) + eps
                nu = nu_min + _softplus(raw[:, 2])
                var = nu / (nu - 2) * sigma**2
            return est.y_mean_ + est.y_scale_ * raw[:, 0], est.y_scale_**2 * var

    return _DF().eval()


def export_onnx(bundle, out_dir: str | os.PathLike) -> Path:
    """Write the ML model and the DF net of ``bundle`` as ONNX under ``out_dir``."""
    import torch

    from uahl.sensor.stream import si_module

    _require_onnx()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    w = bundle.window
    model = si_module(bundle.ml_model.eval())
    example = (
        torch.zeros(1, w.encoder_length, N_INPUTS),
        torch.zeros(1, w.decoder_length, N_INPUTS),
    )
    with torch.no_grad():
        n_out = len(model(*example))
    outputs = ("beta", "variance")[:n_out]
    data = _export(model, example, ("x_enc", "x_dec"), outputs)
    with atomic_path(out_dir / ML_FILE) as tmp:
        tmp.write_bytes(data)
    manifest = {
        "format": ONNX_FORMAT,
        "opset": OPSET,
        "ml": {"file": ML_FILE, "inputs": ["x_enc", "x_dec"], "outputs": list(outputs),
               "encoder_length": w.encoder_length, "context_length": w.context_length,
               "forecast_length": w.forecast_length, "dtype": "float32"},
        "fusions": {},
    }  # fmt: skip
    for name, est in bundle.fusions.items():
        if type(est).__name__ != "DeepFusion":
            continue
        columns = _columns(bundle, name)
        x = torch.zeros(1, len(columns), dtype=torch.float64)
        file = f"fusion_{name}.onnx"
        rows = {0: "n"}  # any number of rows (the sensor feeds one)
        data = _export(_df_module(est), (x,), ("h",), ("beta", "variance_raw"),
                       {"h": rows, "beta": rows, "variance_raw": rows})  # fmt: skip
        with atomic_path(out_dir / file) as tmp:
            tmp.write_bytes(data)
        manifest["fusions"][name] = {"file": file, "columns": list(columns), "dtype": "float64"}
    write_text_atomic(out_dir / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    return out_dir


def _columns(bundle, name: str) -> tuple[str, ...]:
    from uahl.sensor.stream import fusion_columns

    return fusion_columns(bundle, name)


def _session(path: Path):
    ort = _require_onnx()
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1  # one thread: the sensor's latency budget, no pool wake-ups
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _manifest(onnx_dir: Path) -> dict:
    path = onnx_dir / MANIFEST
    if not path.is_file():
        raise DataError("no ONNX export here (run `uahl export SENSOR_DIR --onnx DIR`)",
                        file=str(onnx_dir))  # fmt: skip
    data = read_json(path, what="ONNX export manifest")
    if data.get("format") != ONNX_FORMAT:
        raise DataError(f"not a sensor ONNX export (format {data.get('format')!r})", file=str(path))
    return data


class OnnxBackend:
    """The ML model in onnxruntime, one thread; the same call as the torch backend."""

    name = "onnx"

    def __init__(self, onnx_dir: str | os.PathLike, window) -> None:
        onnx_dir = Path(onnx_dir)
        self.manifest = _manifest(onnx_dir)
        ml = self.manifest["ml"]
        got = (ml["encoder_length"], ml["context_length"], ml["forecast_length"])
        want = (window.encoder_length, window.context_length, window.forecast_length)
        if got != want:
            raise DataError(f"the ONNX model's window {got} is not the sensor's {want}",
                            file=str(onnx_dir))  # fmt: skip
        self.session = _session(onnx_dir / ml["file"])
        self._feed = {"x_enc": None, "x_dec": None}
        self.onnx_dir = onnx_dir

    @classmethod
    def for_bundle(cls, bundle, onnx_dir: str | os.PathLike | None) -> OnnxBackend:
        if onnx_dir is None:
            raise ConfigError("backend='onnx' needs onnx_dir (the `uahl export --onnx` folder)")
        return cls(onnx_dir, bundle.window)

    def __call__(self, x_enc: np.ndarray, x_dec: np.ndarray):
        self._feed["x_enc"] = x_enc[None]
        self._feed["x_dec"] = x_dec[None]
        out = self.session.run(None, self._feed)
        beta = out[0][0].astype(np.float64)
        var = out[1][0].astype(np.float64) if len(out) > 1 else None
        return beta, var

    def fusion(self, name: str, estimator):
        """An onnxruntime stand-in for the fusion ``name`` when it was exported, else None."""
        entry = self.manifest["fusions"].get(name)
        if entry is None:
            return None
        return OnnxDeepFusion(_session(self.onnx_dir / entry["file"]), estimator, entry["columns"])


class OnnxDeepFusion:
    """DF in onnxruntime with DeepFusion's ``predict(X, return_var=True)`` call."""

    def __init__(self, session, estimator, columns) -> None:
        self.session = session
        self.variance_map_ = getattr(estimator, "variance_map_", None)
        self.columns = tuple(columns)

    def predict(self, X, return_var: bool = False):
        beta, var = self.session.run(None, {"h": np.asarray(X, dtype=np.float64)})
        if not return_var:
            return beta
        return beta, (self.variance_map_(var) if self.variance_map_ is not None else var)
