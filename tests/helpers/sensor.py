"""Sensors for the tests and bench/: a stand-in bundle with its batch reference, and a
tiny fitted sensor.

The stand-in bundle (:func:`make_bundle`) is built from components (a tiny untrained
Informer*, the default VMM-2 and two stand-in fusions) with the attributes of
:class:`uahl.sensor.bundle.SensorBundle`; the batch reference (:func:`batch_reference`)
is computed independently of the streaming code: windows by
:class:`uahl.data.windows.WindowDataset`, ML by ``predict_windows``, VMMs by
``vmm_outputs`` over the whole recording, the fusion on the stacked matrix.

:func:`tiny_bundle` runs the real fit (``uahl.sensor.fit``) on a small simulated set with
a 1-epoch tiny Informer* and every fusion: a real sensor folder, not a useful model.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from uahl.data.synthetic import synthetic_recording
from uahl.data.windows import Normalizer, WindowDataset
from uahl.fusion import fitted
from uahl.ml.pipeline import predict_windows
from uahl.ml.registry import build_model, make_config
from uahl.physics.api import vmm_outputs
from uahl.physics.params import VehicleParams
from uahl.physics.vmm2 import Vmm2
from uahl.sensor.bundle import SensorBundle

TINY = {
    "d_model": 16, "n_heads": 2, "d_ff": 32, "dropout": 0.0,
    "encoder_length": 40, "context_length": 10, "forecast_length": 5,
}  # fmt: skip


def sample_dir() -> Path | None:
    """The real ReV-StED sample: ``shared/data/revsted-sample`` beside the repository."""
    for parent in Path(__file__).resolve().parents:
        candidate = parent / "shared" / "data" / "revsted-sample"
        if (candidate / "OBD_Sample.csv").is_file():
            return candidate
    return None


class InverseVarianceFusion:
    """Stand-in fusion with the fusion API: inverse-variance weights of ML and VMM-2."""

    columns = ("beta_ml", "delta_ml", "beta_vm2", "delta_vm2")

    def predict(self, X, return_var=False):
        X = np.asarray(X, dtype=np.float64)
        w1, w2 = 1.0 / X[:, 1], 1.0 / X[:, 3]
        beta = (w1 * X[:, 0] + w2 * X[:, 2]) / (w1 + w2)
        return (beta, 1.0 / (w1 + w2)) if return_var else beta


class LinearFusion:
    """A second stand-in, unlike the first: fixed weights of all three β, on all six H
    columns (δ_vm1, a yaw-rate mismatch in rad/s, enters its variance as (δ_vm1·1 s)²)."""

    columns = ("beta_ml", "delta_ml", "beta_vm1", "delta_vm1", "beta_vm2", "delta_vm2")
    weights = (0.5, 0.2, 0.3)  # β_ml, β_vm1, β_vm2

    def predict(self, X, return_var=False):
        X = np.asarray(X, dtype=np.float64)
        a, b, c = self.weights
        beta = a * X[:, 0] + b * X[:, 2] + c * X[:, 4]
        var = a**2 * X[:, 1] + b**2 * X[:, 3] ** 2 + c**2 * X[:, 5]
        return (beta, var) if return_var else beta


def is_uncertainty_key(key: str) -> bool:
    """δ and variance keys (rad², δ_vm1 rad/s): compared relative to their size."""
    return key.startswith(("delta", "variance"))


def assert_estimates_match(got, ref, keys, *, beta_atol: float, rtol: float, rows=None):
    """``got[key] == ref[key]`` wherever ``ref`` has a value (and ``rows``): β keys within
    ``beta_atol`` rad, δ / variance keys within ``rtol`` of their size (an absolute
    tolerance would pass a variance of 1e-5 rad² that is 50 % off)."""
    for key in keys:
        has = np.isfinite(ref[key]) if rows is None else rows & np.isfinite(ref[key])
        assert has.any(), f"no value of {key} to compare"
        if is_uncertainty_key(key):
            np.testing.assert_allclose(got[key][has], ref[key][has], rtol=rtol, atol=0,
                                       err_msg=key)  # fmt: skip
        else:
            np.testing.assert_allclose(got[key][has], ref[key][has], rtol=0, atol=beta_atol,
                                       err_msg=key)  # fmt: skip


def clean_recording(n: int = 1500, seed: int = 0):
    return synthetic_recording(n, seed=seed, noise=0.002)


def make_bundle(seed: int = 0, **config) -> SimpleNamespace:
    rec = synthetic_recording(3000, seed=seed + 100, noise=0.002)
    normalizer = Normalizer.fit([rec])
    cfg = make_config("informer_star", "compact", **{**TINY, **config})
    torch.manual_seed(seed)
    model = build_model("informer_star", cfg)
    model.set_target_scaling(normalizer.target_mean, normalizer.target_std)
    model.eval()
    params = VehicleParams()
    return SimpleNamespace(
        ml_name="informer_star", ml_model=model, ml_config=cfg, normalizer=normalizer,
        window=cfg, params=params, vmm2=Vmm2(params),
        fusions={name: fitted(name, est, est.columns)
                 for name, est in (("DF", InverseVarianceFusion()), ("LIN", LinearFusion()))},
        default_fusion="DF", uncertainty_key="delta_vm2", manifest={},
    )  # fmt: skip


def batch_reference(bundle, rec, fusion_name: str | None = None) -> dict[str, np.ndarray]:
    """Per-row batch estimates (NaN where no ML window ends)."""
    w = bundle.window
    ds = WindowDataset(
        [rec], encoder_length=w.encoder_length, context_length=w.context_length,
        forecast_length=w.forecast_length, normalizer=bundle.normalizer,
    )  # fmt: skip
    with torch.inference_mode():
        pred = predict_windows(bundle.ml_model, ds)
    n = len(rec)
    out = {k: v.copy() for k, v in vmm_outputs([rec], bundle.params, bundle.vmm2)[0].items()}
    for key, src in (("beta_ml", "beta"), ("delta_ml", "delta"), ("variance_ml", "variance")):
        out[key] = np.full(n, np.nan)
        out[key][ds.row_t] = pred[src]
    fusion = bundle.fusions[fusion_name or bundle.default_fusion]
    X = np.column_stack([out[c] for c in fusion.columns])
    rows = ds.row_t
    beta, var = fusion.estimator.predict(X[rows], return_var=True)
    out["beta"], out["variance"] = np.full(n, np.nan), np.full(n, np.nan)
    out["beta"][rows], out["variance"][rows] = beta, var
    return out


# ----------------------------------------------------------------------------- tiny fit
#: A deliberately small Informer* (fast on one CPU core; not a useful model).
TINY_INFORMER = {"d_model": 16, "n_heads": 2, "d_ff": 32}


def tiny_data(directory: str | Path, seed: int = 0, hours: float = 0.05):
    """Simulate (or reuse) a small benchmark in ``directory``; its recordings."""
    from uahl.data.io import load_dataset
    from uahl.simulate import BenchmarkConfig, generate_benchmark

    directory = Path(directory)
    if (directory / "manifest.json").is_file():
        return load_dataset(directory)
    config = BenchmarkConfig.preset("small", hours=hours)
    return generate_benchmark(config, out_dir=directory, seed=seed, workers=1)


def tiny_sensor_dir(tmp_path_factory, name: str) -> Path:
    """A module fixture's tiny sensor: fitted on one thread into a fresh ``name`` folder;
    returns its ``sensor`` folder."""
    import torch

    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp(name)
    tiny_bundle(tmp)
    return tmp / "sensor"


def tiny_bundle(tmp_path: str | Path, seed: int = 0) -> SensorBundle:
    """Fit and save a tiny sensor under ``tmp_path/sensor``; return it loaded back."""
    from uahl.data.splits import split_scenarios
    from uahl.sensor import load
    from uahl.sensor.fit import FitConfig, fit_sensor

    tmp_path = Path(tmp_path)
    recordings = tiny_data(tmp_path / "data", seed=seed)
    config = FitConfig(
        preset="compact",
        seed=seed,
        epochs=1,
        train_stride=10,
        model_overrides=dict(TINY_INFORMER),
        gf_components=(1, 2),
        ablations=False,
        progress=False,
    )
    # A larger validation share: the few short scenarios must feed fusion-fit and -check.
    split = split_scenarios(recordings, fractions=(0.5, 0.3, 0.2), seed=seed)
    fit_sensor(recordings, tmp_path / "sensor", config, split=split, echo=lambda _m: None)
    return load(tmp_path / "sensor")
