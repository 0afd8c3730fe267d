"""The ML model of the streaming sensor, batch 1: PyTorch or onnxruntime.

A backend is called with one window (x_enc (L, 9), x_dec (B+F+1, 9), float32, normalised)
and returns the SI β and variance for t = L … L+F (numpy float64; the variance None for a
model without one). :func:`make_backend` picks one by name:

* ``torch``: a TorchScript trace of the eval graph for the static window shape (one graph,
  no Python per layer: several times faster at batch 1, same arithmetic);
* ``torch-eager``: the module itself;
* ``onnx``: the ``uahl export --onnx`` folder (:mod:`uahl.sensor.onnx_export`) in
  onnxruntime on one thread; it also runs the exported DF nets.

onnx and onnxruntime are the optional extra ``onnx`` (``pip install uahl[onnx]``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from uahl.atomic import read_json
from uahl.errors import ConfigError, DataError, UahlError
from uahl.fusion.calibration import VarianceMixin
from uahl.signals import N_INPUTS

BACKENDS = ("torch", "torch-eager", "onnx")
OPSET = 17
ONNX_FORMAT = "uahl-sensor-onnx/1"
ML_FILE = "ml.onnx"
MANIFEST = "onnx.json"


class SiModel:
    """The model with its SI conversion as one function of (x_enc, x_dec) tensors."""

    def __init__(self, model) -> None:
        self.model = model

    def __call__(self, x_enc, x_dec):
        pred = self.model.to_si(self.model({"x_enc": x_enc, "x_dec": x_dec}))
        return (pred.beta,) if pred.variance is None else (pred.beta, pred.variance)


def si_module(model):
    """:class:`SiModel` as a ``torch.nn.Module`` (for tracing and ONNX export)."""
    import torch

    class _Si(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(self, x_enc, x_dec):
            return SiModel(self.model)(x_enc, x_dec)

    return _Si().eval()


def example_window(window):
    """Zero (x_enc, x_dec) tensors of the window's static shape, batch 1."""
    import torch

    return (
        torch.zeros(1, window.encoder_length, N_INPUTS),
        torch.zeros(1, window.decoder_length, N_INPUTS),
    )


class TorchBackend:
    """The ML model in PyTorch (``trace=True``: its TorchScript trace; see the module)."""

    name = "torch"

    def __init__(self, model, *, trace: bool = True) -> None:
        import warnings

        import torch

        self._torch = torch
        model = model.eval()
        self.fn = si_module(model)
        if trace:
            example = example_window(model.window)
            with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
                warnings.simplefilter("ignore")  # the tracer's notes on Python scalars
                self.fn = torch.jit.freeze(torch.jit.trace(self.fn, example))

    def __call__(self, x_enc: np.ndarray, x_dec: np.ndarray):
        torch = self._torch
        with torch.inference_mode():
            out = self.fn(torch.from_numpy(x_enc)[None], torch.from_numpy(x_dec)[None])
        beta = out[0][0].double().numpy()
        var = out[1][0].double().numpy() if len(out) > 1 else None
        return beta, var

    def exported_fusion(self, name: str, fusion):
        """The fusions run as themselves here (None: no exported stand-in)."""
        return None


def require_onnx():
    """onnxruntime (and onnx), or a ConfigError naming the optional extra."""
    try:
        import onnx  # noqa: F401
        import onnxruntime
    except ImportError as exc:  # the optional extra is missing
        raise ConfigError(
            "the ONNX backend needs onnx and onnxruntime: pip install 'uahl[onnx]'"
        ) from exc
    return onnxruntime


def _session(path: Path):
    ort = require_onnx()
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1  # one thread: the sensor's latency budget, no pool wake-ups
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _checked_session(path: Path, sha256: str | None):
    """The session of a graph whose digest (from ``onnx.json``; exports before the digests
    have none) matches; a damaged graph is one line naming the file."""
    from uahl.sensor.integrity import unreadable, verify_file

    verify_file(path, sha256)
    try:
        return _session(path)
    except UahlError:  # onnxruntime missing: its own message
        raise
    except Exception as exc:  # onnxruntime's own error types are not importable portably
        raise unreadable(path, exc) from None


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
        self.session = _checked_session(onnx_dir / ml["file"], ml.get("sha256"))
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

    def exported_fusion(self, name: str, fusion):
        """An onnxruntime stand-in for the bundle's fusion ``name`` (a
        :class:`~uahl.fusion.FittedFusion`) when it was exported, else None."""
        entry = self.manifest["fusions"].get(name)
        if entry is None:
            return None
        if tuple(entry["columns"]) != tuple(fusion.columns):
            raise DataError(
                f"the exported fusion {name} reads {entry['columns']}, the sensor's "
                f"{list(fusion.columns)}",
                file=str(self.onnx_dir / MANIFEST),
            )
        session = _checked_session(self.onnx_dir / entry["file"], entry.get("sha256"))
        return OnnxDeepFusion(session, fusion.estimator)


class OnnxDeepFusion(VarianceMixin):
    """DF in onnxruntime with DeepFusion's ``predict(X, return_var=)``: the graph gives β
    and the raw variance, the estimator's variance map follows (as in ``predict``)."""

    def __init__(self, session, estimator) -> None:
        self.session, self.estimator = session, estimator

    @property
    def variance_map_(self):
        return self.estimator.variance_map_

    def _predict_mean_var(self, X):
        beta, var = self.session.run(None, {"h": np.asarray(X, dtype=np.float64)})
        return beta, var


def make_backend(bundle, backend: str, onnx_dir: str | os.PathLike | None = None):
    if backend == "torch":
        return TorchBackend(bundle.ml_model)
    if backend == "torch-eager":
        return TorchBackend(bundle.ml_model, trace=False)
    if backend == "onnx":
        return OnnxBackend.for_bundle(bundle, onnx_dir)
    raise ConfigError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
