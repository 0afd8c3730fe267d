"""ONNX export of the ML model and the DF net; the onnxruntime backend equals torch."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.sensor import assert_estimates_match, batch_reference, clean_recording, make_bundle
from uahl.errors import ConfigError, DataError
from uahl.fusion import H_COLUMNS, fitted
from uahl.sensor.estimate import estimates_to_arrays
from uahl.sensor.stream import VirtualSensor
from uahl.signals import DEG

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def bundle():
    from uahl.fusion import DeepFusion

    b = make_bundle()
    rec = clean_recording(1200, seed=4)
    ref = batch_reference(b, rec)
    rows = np.isfinite(ref["beta_ml"])
    X = np.column_stack([ref[c] for c in H_COLUMNS])[rows]
    df = DeepFusion(epochs=3, batch_size=256).fit(X, rec.target[rows])
    b.fusions["DF"] = fitted("DF", df)
    # The gated DF, cross-fitted over two halves (one graph averaging both members).
    from uahl.fusion import GATED_COLUMNS, cross_fit, fusion_matrix

    ref["lat_acc"], ref["speed"] = rec.inputs[:, 3], rec.inputs[:, 0]
    Xg = fusion_matrix(ref, GATED_COLUMNS)[rows]
    half = Xg.shape[0] // 2
    make = lambda: DeepFusion(epochs=3, batch_size=256, gate=True, loss="l1",  # noqa: E731
                              correction=0.005, log_uncertainty=True, clip_estimates=False,
                              columns=GATED_COLUMNS)  # fmt: skip
    y = rec.target[rows]
    gdf, _ = cross_fit(make, Xg[:half], y[:half], Xg[half:], y[half:])
    b.fusions["GDF"] = fitted("GDF", gdf)
    return b


@pytest.fixture(scope="module")
def onnx_dir(bundle, tmp_path_factory):
    from uahl.sensor.onnx_export import export_onnx

    return export_onnx(bundle, tmp_path_factory.mktemp("onnx"))


def test_exported_df_equals_deep_fusion_inside_and_outside_its_fit_range(bundle, onnx_dir):
    from uahl.sensor.backends import OnnxBackend

    df = bundle.fusions["DF"].estimator
    onnx_df = OnnxBackend(onnx_dir, bundle.window).exported_fusion("DF", bundle.fusions["DF"])
    rng = np.random.default_rng(0)
    X = df.x_mean_ + df.x_scale_ * rng.normal(0, 3.0, size=(200, len(H_COLUMNS)))  # some clip
    want, got = df.predict(X, return_var=True), onnx_df.predict(X, return_var=True)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-7)


def test_exported_cross_fitted_gated_df_equals_its_predict(bundle, onnx_dir):
    from uahl.sensor.backends import OnnxBackend

    record = bundle.fusions["GDF"]
    exported = OnnxBackend(onnx_dir, bundle.window).exported_fusion("GDF", record)
    member = record.estimator.members_[0]
    rng = np.random.default_rng(1)
    X = member.x_mean_ + member.x_scale_ * rng.normal(0, 3.0, size=(200, len(record.columns)))
    X[:, [1, 3, 5]] = np.abs(X[:, [1, 3, 5]])
    X[:, 0] *= 5  # estimates beyond the fit range pass unclipped
    want, got = record.estimator.predict(X, return_var=True), exported.predict(X, return_var=True)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-7)


def test_onnx_backend_equals_torch_within_1e4(bundle, onnx_dir):
    rec = clean_recording(300, seed=6)
    a = estimates_to_arrays(VirtualSensor(bundle).run(rec.inputs, rec.time))
    b = estimates_to_arrays(
        VirtualSensor(bundle, backend="onnx", onnx_dir=onnx_dir).run(rec.inputs, rec.time)
    )
    keys = ("beta", "variance", "beta_ml", "delta_ml", "variance_ml", "beta_vm2", "delta_vm2")
    assert_estimates_match(b, a, keys, beta_atol=1e-4 * DEG, rtol=1e-4)
    np.testing.assert_array_equal(a["flags"], b["flags"])


def test_onnx_backend_errors(bundle, onnx_dir, tmp_path):
    with pytest.raises(ConfigError, match="onnx_dir"):
        VirtualSensor(bundle, backend="onnx")
    with pytest.raises(DataError, match="no ONNX export"):
        VirtualSensor(bundle, backend="onnx", onnx_dir=tmp_path)
    other = make_bundle(encoder_length=30)
    with pytest.raises(DataError, match="window"):
        VirtualSensor(other, backend="onnx", onnx_dir=onnx_dir)
