"""The trained virtual sensor as one object and one folder; the batch reference estimate.

A :class:`SensorBundle` holds everything the UAHL sensor needs at run time: the ML model
with its normaliser and window, the vehicle parameters, VMM-2 (noise included), the fitted
fusions (EF, DF, GF and variants, each a :class:`uahl.fusion.FittedFusion`: estimator, the
H columns it reads, display name) and a manifest saying how it was made. :func:`save` /
:func:`load` write and read a folder holding only JSON and safetensors::

    manifest.json            format, versions, config, seed, data fingerprint, fusions,
                             files (the SHA-256 of every file below, checked on load)
    ml/                      the ML checkpoint (model.safetensors, config.json, normalizer.json)
    vehicle_params.json
    vmm2.json
    fusions/NAME.json, NAME.safetensors
    adaptation/VEHICLE.json  optional online-adaptation state per car (uahl.sensor.adaptation)
    baselines/NAME/          optional baseline checkpoints (Table 1), same format as ml/
    split.json               the scenario split the sensor was fitted on

:func:`batch_estimate` computes, for every sample t ≥ L−1 of a recording, the window that
ends at t (encoder rows t−L+1 … t; the decoder's F future rows are zero, so no future
sample is used) and the components and fusions on it — the reference the streaming sensor
must reproduce.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError

from uahl.atomic import atomic_dir, read_json, write_text_atomic
from uahl.data.recording import Recording
from uahl.data.windows import Normalizer, WindowDataset
from uahl.errors import DataError
from uahl.fusion import FittedFusion, fitted, fusion_matrix, load_fusion, save_fusion
from uahl.ml.interface import SideslipModel, WindowSpec
from uahl.ml.student_t import scaled_delta_ml
from uahl.physics.params import VehicleParams
from uahl.physics.vmm2 import Vmm2
from uahl.sensor.integrity import file_digests, unreadable, verify_folder
from uahl.sensor.ml_trust import N_CONDITIONS, OnlineReference, causal_scale
from uahl.signals import IDX

BUNDLE_FORMAT = "uahl-sensor/1"
MANIFEST_FILE = "manifest.json"


@dataclass
class Baseline:
    """A Table 1 baseline model kept beside the sensor (scored, never fused)."""

    name: str
    """Registry name (``dnn``, ``ann_sse``, ``rann``, ``informer``)."""
    model: SideslipModel
    normalizer: Normalizer


@dataclass
class SensorBundle:
    ml_name: str
    ml_model: SideslipModel
    ml_config: WindowSpec
    normalizer: Normalizer
    window: WindowSpec
    params: VehicleParams
    vmm2: Vmm2
    fusions: dict[str, FittedFusion]
    """Fusion key (``DF``) → the fitted fusion (:func:`uahl.fusion.fitted`)."""
    default_fusion: str = "DF"
    uncertainty_key: str = "delta_vm2"
    """Which VMM-2 δ fills H's ``delta_vm2`` column: ``delta_vm2`` or ``delta_vm2_adaptive``."""
    manifest: dict = field(default_factory=dict)
    baselines: dict[str, Baseline] = field(default_factory=dict)
    """Display name (``DNN``, ``ANN-SSE``, …) → baseline."""
    adaptation: dict[str, dict] = field(default_factory=dict)
    """Vehicle name → its saved online-adaptation state (:mod:`uahl.sensor.adaptation`)."""
    ml_variance_scale: float = 1.0
    """s ≥ 1 on the ML variance before every fusion (:mod:`uahl.sensor.ml_trust`: a sensor
    moved to another car; 1 on the car it was fitted on)."""
    ml_trust: OnlineReference | None = None
    """The online ML trust's reference (:class:`uahl.sensor.ml_trust.OnlineReference`):
    per drive, the ML variance before every fusion is scaled by max(ml_variance_scale,
    s_t). None: off (a sensor saved without it)."""


# ------------------------------------------------------------------ estimates


def _padded(rec: Recording, forecast: int) -> Recording:
    """The recording with F copies of its last row appended and no target.

    The decoder zeroes its F future rows, so the padding values never reach a model; they
    only let the windows of the last F samples exist.
    """
    pad = np.repeat(rec.inputs[-1:], forecast, axis=0)
    dt = 1.0 / rec.sample_rate
    time = np.concatenate([rec.time, rec.time[-1] + dt * np.arange(1, forecast + 1)])
    return Recording(name=rec.name, time=time, inputs=np.concatenate([rec.inputs, pad]))


def ml_estimates(
    model: SideslipModel,
    normalizer: Normalizer,
    recordings: Sequence[Recording],
    *,
    stride: int = 1,
    on_batch=None,
) -> list[dict[str, np.ndarray]]:
    """Per recording and sample: the model's outputs for the window ending there (NaN where
    no window was evaluated: before L−1 and off the stride grid). ``on_batch``: see
    :func:`uahl.ml.pipeline.predict_windows`."""
    from uahl.ml.pipeline import predict_windows

    w = model.window
    long_enough = [len(r) >= w.encoder_length for r in recordings]
    padded = [_padded(r, w.forecast_length) for r, ok in zip(recordings, long_enough, strict=True)
              if ok]  # fmt: skip
    out = [{} for _ in recordings]
    if not padded:
        return out
    ds = WindowDataset(
        padded,
        encoder_length=w.encoder_length,
        context_length=w.context_length,
        forecast_length=w.forecast_length,
        normalizer=normalizer,
        stride=stride,
        skip_nan_target=False,
    )
    with torch.inference_mode():
        pred = predict_windows(model, ds, on_batch=on_batch)
    where = [i for i, ok in enumerate(long_enough) if ok]
    for k, i in enumerate(where):
        sel = ds.recording_index == k
        rows = ds.row_t[sel]
        for key, values in pred.items():
            full = np.full(len(recordings[i]), np.nan)
            full[rows] = values[sel]
            out[i][key] = full
    return out


def vmm_estimates(bundle: SensorBundle, recordings: Sequence[Recording]) -> list[dict]:
    """Per recording: VMM-1 and VMM-2 outputs per sample (uahl.physics.api.vmm_outputs)."""
    from uahl.physics.api import vmm_outputs

    return [dict(o) for o in vmm_outputs(list(recordings), bundle.params, bundle.vmm2)]


def component_arrays(
    ml: dict[str, np.ndarray], vmm: dict[str, np.ndarray], rec: Recording, uncertainty_key: str,
    ml_variance_scale: float = 1.0, trust: OnlineReference | None = None, stride: int = 1,
) -> dict[str, np.ndarray]:
    """The named per-sample components; ``delta_vm2`` holds the chosen VMM-2 δ; the ML
    variance and δ_ml scaled by ``ml_variance_scale`` (:mod:`uahl.sensor.ml_trust`).

    With ``trust``, the fusion inputs ``variance_ml`` / ``delta_ml`` are scaled by
    max(ml_variance_scale, s_t) (the online ML trust over the recording, ``stride``: every
    how many samples the ML estimates were evaluated); ``ml_trust`` holds s_t and
    ``variance_ml_model`` / ``delta_ml_model`` the model's own (what Table 1 scores)."""
    if uncertainty_key not in vmm:
        raise DataError(f"VMM-2 gives no {uncertainty_key!r} (keys: {sorted(vmm)})")
    variance, delta = ml["variance"], ml["delta"]
    if ml_variance_scale != 1.0:
        variance, delta = scaled_delta_ml(variance, ml_variance_scale)
    speed = rec.inputs[:, IDX["speedometer"]]
    lat_acc = rec.inputs[:, IDX["lateral_acceleration"]]
    extra = {}
    if trust is not None:
        s_t = causal_scale(trust, ml["beta"], vmm["beta_vm2"], speed, lat_acc,
                           stride / rec.sample_rate)  # fmt: skip
        extra = {"ml_trust": s_t, "variance_ml_model": variance, "delta_ml_model": delta}
        scale = np.maximum(ml_variance_scale, s_t)
        # Rows at the static scale keep its values (scaled from the raw variance once, as
        # the streaming sensor computes them).
        raised_var, raised_delta = scaled_delta_ml(ml["variance"], scale)
        raised = scale > ml_variance_scale
        variance = np.where(raised, raised_var, variance)
        delta = np.where(raised, raised_delta, delta)
    comp = {
        "beta_ml": ml["beta"],
        "delta_ml": delta,
        "variance_ml": variance,
        "sigma_ml": ml["sigma"],
        "nu_ml": ml["nu"],
        "beta_vm1": vmm["beta_vm1"],
        "delta_vm1": vmm["delta_vm1"],
        "beta_vm2": vmm["beta_vm2"],
        "delta_vm2": vmm[uncertainty_key],
        "delta_vm2_paper": vmm["delta_vm2"],
        "speed": speed,
        "lat_acc": lat_acc,
        **extra,
    }
    if "delta_vm2_adaptive" in vmm:
        comp["delta_vm2_adaptive"] = vmm["delta_vm2_adaptive"]
    return comp


def _apply_fusions(bundle: SensorBundle, comp: dict[str, np.ndarray], names) -> None:
    n = comp["beta_ml"].size
    ok = np.isfinite(comp["beta_ml"])
    for name in names:
        fusion = bundle.fusions[name]
        beta, var = np.full(n, np.nan), np.full(n, np.nan)
        if ok.any():
            X = fusion_matrix(comp, fusion.columns)[ok]
            b, v = fusion.estimator.predict(X, return_var=True)
            beta[ok], var[ok] = b, v
        comp[f"beta_{name}"], comp[f"variance_{name}"] = beta, var


def batch_estimates(
    bundle: SensorBundle,
    recordings: Sequence[Recording],
    *,
    fusion: str | None = None,
    stride: int = 1,
    fusions: Sequence[str] | None = None,
    on_batch=None,
) -> list[dict[str, np.ndarray]]:
    """:func:`batch_estimate` for many recordings at once (one ML batch, one VMM-2 batch).

    ``stride`` > 1 evaluates only every stride-th window (t = L−1, L−1+stride, …);
    ``fusions`` restricts which fusions run (default: all); ``on_batch`` follows the ML
    batches (:func:`uahl.ml.pipeline.predict_windows`).
    """
    fusion = fusion or bundle.default_fusion
    if fusion not in bundle.fusions:
        raise DataError(f"no fusion {fusion!r} in the sensor (has {sorted(bundle.fusions)})")
    names = list(bundle.fusions) if fusions is None else list(dict.fromkeys([*fusions, fusion]))
    ml = ml_estimates(bundle.ml_model, bundle.normalizer, recordings, stride=stride,
                      on_batch=on_batch)  # fmt: skip
    vmm = vmm_estimates(bundle, recordings)
    out = []
    for rec, m, v in zip(recordings, ml, vmm, strict=True):
        if not m:
            nan = np.full(len(rec), np.nan)
            m = {k: nan for k in ("beta", "delta", "variance", "sigma", "nu")}
        comp = component_arrays(m, v, rec, bundle.uncertainty_key, bundle.ml_variance_scale,
                                bundle.ml_trust, stride)  # fmt: skip
        _apply_fusions(bundle, comp, names)
        comp["beta"], comp["variance"] = comp[f"beta_{fusion}"], comp[f"variance_{fusion}"]
        out.append(comp)
    return out


def batch_estimate(
    bundle: SensorBundle, recording: Recording, fusion: str | None = None
) -> dict[str, np.ndarray]:
    """Per sample of ``recording`` (NaN before t = L−1): ``beta`` and ``variance`` of the
    chosen fusion (default: the bundle's), every component (``beta_ml``, ``delta_ml``,
    ``beta_vm1``, …) and every fusion's ``beta_NAME`` / ``variance_NAME``. SI units."""
    return batch_estimates(bundle, [recording], fusion=fusion)[0]


# ------------------------------------------------------------------ persistence


def _versions() -> dict[str, str]:
    import numpy
    import scipy
    import sklearn

    import uahl

    return {
        "uahl": uahl.__version__,
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "scikit-learn": sklearn.__version__,
    }


def save(bundle: SensorBundle, directory: str | os.PathLike) -> Path:
    """Write the bundle to ``directory`` (JSON and safetensors only; the manifest last,
    with the SHA-256 of every file the sensor reads, :mod:`uahl.sensor.integrity`).

    The files are written into a temporary folder and moved in with the manifest last (an
    existing manifest is removed first): an interrupted save never leaves a manifest
    beside files it does not describe."""
    directory = Path(directory)
    with atomic_dir(directory, index=MANIFEST_FILE) as tmp:
        _save_files(bundle, tmp)
    return directory


def _save_files(bundle: SensorBundle, directory: Path) -> None:
    from uahl.ml.checkpoint import save_model

    save_model(directory / "ml", bundle.ml_model, name=bundle.ml_name, normalizer=bundle.normalizer)
    bundle.params.save(directory / "vehicle_params.json")
    bundle.vmm2.save(directory / "vmm2.json")
    (directory / "fusions").mkdir(exist_ok=True)
    fusions = {}
    for name, fusion in bundle.fusions.items():
        save_fusion(fusion.estimator, directory / "fusions" / name)
        fusions[name] = {"file": f"fusions/{name}", "columns": list(fusion.columns)}
    baselines = {}
    for display, base in bundle.baselines.items():
        folder = f"baselines/{base.name}"
        save_model(directory / folder, base.model, name=base.name, normalizer=base.normalizer)
        baselines[display] = {"model": base.name, "dir": folder}
    for vehicle, state in bundle.adaptation.items():
        (directory / "adaptation").mkdir(exist_ok=True)
        write_text_atomic(directory / "adaptation" / f"{vehicle}.json",
                          json.dumps(state, indent=2) + "\n")  # fmt: skip
    manifest = {
        **bundle.manifest,
        "format": BUNDLE_FORMAT,
        "versions": bundle.manifest.get("versions", _versions()),
        "ml": {"model": bundle.ml_name, "dir": "ml",
               **({"variance_scale": bundle.ml_variance_scale}
                  if bundle.ml_variance_scale != 1.0 else {})},  # fmt: skip
        "window": {
            "encoder_length": bundle.window.encoder_length,
            "context_length": bundle.window.context_length,
            "forecast_length": bundle.window.forecast_length,
        },
        "fusions": fusions,
        "default_fusion": bundle.default_fusion,
        "uncertainty_key": bundle.uncertainty_key,
        "baselines": baselines,
    }
    manifest.pop("ml_trust", None)
    if bundle.ml_trust is not None:
        manifest["ml_trust"] = {"prior_s": bundle.ml_trust.prior_s,
                                "mean_square_rad2": [None if math.isnan(m) else m
                                                     for m in bundle.ml_trust.mean_square],
                                "overall_rad2": bundle.ml_trust.overall}  # fmt: skip
    manifest["files"] = file_digests(directory)
    bundle.manifest = manifest
    write_text_atomic(directory / MANIFEST_FILE, json.dumps(manifest, indent=2) + "\n")


def load(directory: str | os.PathLike, *, baselines: bool = True) -> SensorBundle:
    """Read a sensor folder written by :func:`save`."""
    from uahl.ml.checkpoint import load_model

    directory = Path(directory)
    path = directory / MANIFEST_FILE
    if not path.is_file():
        raise DataError("not a sensor folder (no manifest.json)", file=str(directory))
    manifest = read_json(path, what="sensor manifest")
    if manifest.get("format") != BUNDLE_FORMAT:
        raise DataError(
            f"not a uahl sensor (format {manifest.get('format')!r}, expected {BUNDLE_FORMAT!r})",
            file=str(path),
        )
    verify_folder(directory, manifest)
    model, normalizer, _ = _read(load_model, directory / manifest["ml"]["dir"])
    fusions = {
        name: fitted(name, _read(load_fusion, directory / entry["file"]), entry["columns"])
        for name, entry in manifest["fusions"].items()
    }
    base = {}
    if baselines:
        for display, entry in manifest.get("baselines", {}).items():
            m, norm, _ = _read(load_model, directory / entry["dir"])
            base[display] = Baseline(entry["model"], m, norm)
    return SensorBundle(
        ml_name=manifest["ml"]["model"],
        ml_model=model,
        ml_config=model.config,
        normalizer=normalizer,
        window=model.window,
        params=_read(VehicleParams.load, directory / "vehicle_params.json"),
        vmm2=_read(Vmm2.load, directory / "vmm2.json"),
        fusions=fusions,
        default_fusion=manifest["default_fusion"],
        uncertainty_key=manifest["uncertainty_key"],
        manifest=manifest,
        baselines=base,
        adaptation={p.stem: read_json(p, what="adaptation state")
                    for p in sorted((directory / "adaptation").glob("*.json"))},
        ml_variance_scale=_variance_scale(manifest, path),
        ml_trust=_trust_reference(manifest, path),
    )


def _read(reader, path: Path):
    """``reader(path)``, a library's parse error (a damaged file of a sensor saved without
    digests) as one line naming the file."""
    try:
        return reader(path)
    except DataError:
        raise
    except (RuntimeError, ValueError, KeyError, TypeError, OSError, SafetensorError) as exc:
        raise unreadable(path, exc) from None


def _trust_reference(manifest: dict, path: Path) -> OnlineReference | None:
    entry = manifest.get("ml_trust")
    if entry is None:
        return None
    try:
        ms = tuple(math.nan if m is None else float(m) for m in entry["mean_square_rad2"])
        ref = OnlineReference(ms, float(entry["overall_rad2"]), float(entry["prior_s"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"ml_trust: needs prior_s, mean_square_rad2 and overall_rad2 ({exc})",
                        file=str(path)) from None  # fmt: skip
    if (len(ms) != N_CONDITIONS or not all(math.isnan(m) or m > 0 for m in ms)
            or not ref.overall > 0 or not ref.prior_s > 0
            or not math.isfinite(ref.overall * ref.prior_s)):  # fmt: skip
        raise DataError(f"ml_trust: {N_CONDITIONS} positive (or null) mean squares, a positive "
                        f"overall_rad2 and prior_s expected, got {entry!r}", file=str(path))
    return ref


def _variance_scale(manifest: dict, path: Path) -> float:
    value = manifest["ml"].get("variance_scale", 1.0)
    if not isinstance(value, (int, float)) or not value >= 1.0 or not np.isfinite(value):
        raise DataError(f"ml.variance_scale must be a finite number >= 1, got {value!r}",
                        file=str(path))  # fmt: skip
    return float(value)
