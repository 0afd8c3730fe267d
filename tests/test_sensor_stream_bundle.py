"""The streaming sensor on a real sensor bundle (``tiny_bundle``): equal to
``batch_estimate`` for every fusion, on a simulated recording and the real sample; the
onnxruntime backend equal to torch; the commands ``uahl run``, ``stream`` and ``export``."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from helpers.sensor import sample_dir
from uahl.cli import main
from uahl.data.io import read_recording, write_canonical
from uahl.data.synthetic import synthetic_recording
from uahl.sensor import batch_estimate
from uahl.sensor.faults import FAULT_FLAGS
from uahl.sensor.stream import ROW_COLUMNS, VirtualSensor, estimates_to_arrays
from uahl.signals import DEG

KEYS = ("beta", "variance", "beta_ml", "delta_ml", "variance_ml", "beta_vm1", "delta_vm1",
        "beta_vm2", "delta_vm2")  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def sensor_dir(tmp_path_factory):
    from helpers.sensor import tiny_bundle

    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("stream")
    tiny_bundle(tmp)
    return tmp / "sensor"


@pytest.fixture(scope="module")
def onnx_dir(sensor_dir):
    pytest.importorskip("onnxruntime")
    out = sensor_dir.parent / "onnx"
    result = CliRunner().invoke(main, ["export", str(sensor_dir), "--onnx", str(out)])
    assert result.exit_code == 0, result.output
    assert {p.name for p in out.iterdir()} >= {"ml.onnx", "fusion_DF.onnx", "onnx.json"}
    return out


def _recordings():
    recs = [synthetic_recording(400, seed=5, noise=0.002)]
    folder = sample_dir()
    if folder is not None:
        recs.append(read_recording(folder / "OBD_Sample.csv"))
    return recs


def _compare(got, ref, atol=1e-5):
    rows = np.isfinite(ref["beta"])
    assert rows.sum() > 200
    for key in KEYS:
        has = np.isfinite(ref[key])
        np.testing.assert_allclose(got[key][has], ref[key][has], rtol=0, atol=atol, err_msg=key)
    np.testing.assert_allclose(got["variance"][rows], ref["variance"][rows], rtol=10 * atol)
    assert not np.any(got["flags"][rows] & int(FAULT_FLAGS))


@pytest.mark.parametrize(
    "fusion",
    ["DF", pytest.param("EF", marks=pytest.mark.slow), pytest.param("GF", marks=pytest.mark.slow),
     pytest.param("DF-nll", marks=pytest.mark.slow)],
)  # fmt: skip
def test_stream_equals_batch_estimate_for_every_fusion(sensor_dir, fusion):
    if fusion not in VirtualSensor.load(sensor_dir).bundle.fusions:
        pytest.skip(f"no {fusion} in the tiny bundle")
    sensor = VirtualSensor.load(sensor_dir, fusion=fusion)
    for rec in _recordings():
        sensor.reset()
        got = estimates_to_arrays(sensor.run(rec.inputs, rec.time))
        _compare(got, batch_estimate(sensor.bundle, rec, fusion=fusion))


def test_onnx_backend_equals_torch(sensor_dir, onnx_dir):
    for rec in _recordings():
        a = estimates_to_arrays(VirtualSensor.load(sensor_dir).run(rec.inputs, rec.time))
        b = estimates_to_arrays(
            VirtualSensor.load(sensor_dir, backend="onnx", onnx_dir=onnx_dir).run(
                rec.inputs, rec.time
            )
        )
        for key in KEYS:
            has = np.isfinite(a[key])
            np.testing.assert_allclose(b[key][has], a[key][has], rtol=1e-4, atol=1e-4 * DEG,
                                       err_msg=key)  # fmt: skip
        np.testing.assert_array_equal(a["flags"], b["flags"])


def test_uahl_run_on_a_real_file_and_a_canonical_parquet(sensor_dir, tmp_path):
    folder = sample_dir()
    files = [folder / "OBD_Sample.csv"] if folder is not None else []
    rec = synthetic_recording(300, seed=2)
    files.append(write_canonical(rec, tmp_path / "canonical.parquet"))
    for file in files:
        out = tmp_path / f"{file.stem}.csv"
        result = CliRunner().invoke(main, ["run", str(sensor_dir), str(file), "--out", str(out)])
        assert result.exit_code == 0, result.output
        rows = list(csv.DictReader(out.open()))
        source = read_recording(file)
        assert len(rows) == len(source)
        for col in (
            "time",
            "beta_deg",
            "beta_low90_deg",
            "beta_high90_deg",
            "beta_ml_deg",
            "beta_vm1_deg",
            "beta_vm2_deg",
            "status",
            "flags",
            "beta_true_deg",
        ):
            assert col in rows[0]  # fmt: skip
        beta = np.array([float(r["beta_deg"]) for r in rows])
        low = np.array([float(r["beta_low90_deg"]) for r in rows])
        assert np.all(np.isfinite(beta)) and np.all(low < beta)
        ref = batch_estimate(VirtualSensor.load(sensor_dir).bundle, source)
        has = np.isfinite(ref["beta"])
        np.testing.assert_allclose(beta[has], ref["beta"][has] / DEG, rtol=1e-6, atol=1e-5 / DEG)


def test_uahl_stream_answers_every_stdin_row(sensor_dir):
    folder = sample_dir()
    if folder is None:
        pytest.skip("ReV-StED sample not found beside the repository (shared/data)")
    text = (folder / "OBD_Sample.csv").read_text().splitlines()
    lines = [text[0], *text[1:151]]
    lines[120] = lines[120].replace(lines[120].split(",")[9], "garbage", 1)  # a damaged cell
    result = CliRunner().invoke(main, ["stream", str(sensor_dir)], input="\n".join(lines) + "\n")
    assert result.exit_code == 0, result.output
    out = list(csv.reader(io.StringIO(result.output)))
    assert tuple(out[0]) == ROW_COLUMNS and len(out) == 151
    beta = [float(r[ROW_COLUMNS.index("beta_deg")]) for r in out[1:]]
    assert all(math.isfinite(b) for b in beta)
    assert "INVALID_VALUE" in out[120][ROW_COLUMNS.index("flags")]
    rec = read_recording(folder / "OBD_Sample.csv")
    want = VirtualSensor.load(sensor_dir).run(rec.inputs[:150], rec.time[:150])
    assert beta[100] == pytest.approx(want[100].beta / DEG, rel=1e-6)
