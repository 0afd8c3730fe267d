"""The streaming sensor on a real sensor bundle (``tiny_bundle``): equal to
``batch_estimate`` for every fusion on a short simulated recording (DF also on the real
sample, EF also through v_th); the onnxruntime backend equal to torch; the commands
``uahl run``, ``stream`` and ``export``."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest
from click.testing import CliRunner

from helpers.sensor import assert_estimates_match, sample_dir
from uahl.cli import main
from uahl.data.io import read_recording, write_canonical
from uahl.data.synthetic import synthetic_recording
from uahl.fusion import fusion_matrix
from uahl.metrics import unit_quantile
from uahl.sensor import batch_estimate
from uahl.sensor.estimate import ROW_COLUMNS, estimates_to_arrays
from uahl.sensor.faults import FAULT_FLAGS
from uahl.sensor.stream import VirtualSensor
from uahl.signals import DEG, IDX

KEYS = ("beta", "variance", "beta_ml", "delta_ml", "variance_ml", "beta_vm1", "delta_vm1",
        "beta_vm2", "delta_vm2")  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def sensor_dir(tmp_path_factory):
    from helpers.sensor import tiny_sensor_dir

    return tiny_sensor_dir(tmp_path_factory, "stream")


@pytest.fixture(scope="module")
def onnx_dir(sensor_dir):
    out = sensor_dir.parent / "onnx"
    result = CliRunner().invoke(main, ["export", str(sensor_dir), "--onnx", str(out)])
    assert result.exit_code == 0, result.output
    assert {p.name for p in out.iterdir()} >= {"ml.onnx", "fusion_DF.onnx", "fusion_GDF.onnx",
                                               "onnx.json"}
    return out


def _recordings():
    recs = [synthetic_recording(400, seed=5, noise=0.002)]
    folder = sample_dir()
    if folder is not None:
        recs.append(read_recording(folder / "OBD_Sample.csv"))
    return recs


def _through_v_th(rec, low=0.4):
    """The recording slowed smoothly to ``low``× over its second half (ψ̇ ∝ v, a_y ∝ v²):
    the speedometer crosses EF's v_th (the paper's 20 km/h), so both VMM lines of Eq. 11
    occur."""
    n = len(rec)
    s = np.ones(n)
    s[n // 2 :] = 1.0 - (1.0 - low) * (0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n - n // 2)))
    x = rec.inputs.copy()
    for key in ("speedometer", "wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl",
                "wheel_speed_rr", "yaw_rate"):  # fmt: skip
        x[:, IDX[key]] *= s
    x[:, IDX["lateral_acceleration"]] *= s**2
    out = rec.slice(0, n)
    out.inputs = x
    return out


def _compare(got, ref, *, beta_atol=1e-5, rtol=1e-5):
    rows = np.isfinite(ref["beta"])
    assert rows.sum() > 200
    assert_estimates_match(got, ref, KEYS, beta_atol=beta_atol, rtol=rtol)
    assert not np.any(got["flags"][rows] & int(FAULT_FLAGS))


def _stream(sensor, rec):
    sensor.reset()
    return estimates_to_arrays(sensor.run(rec.inputs, rec.time))


@pytest.mark.parametrize(
    "fusion",
    ["DF", "GDF", "EF", "GF", "PF", "only-vm2", pytest.param("DF-nll", marks=pytest.mark.slow)],
)  # fmt: skip
def test_stream_equals_batch_estimate_for_every_fusion(sensor_dir, fusion):
    """DF on a simulated recording and the real sample; the others on a short one."""
    sensor = VirtualSensor.load(sensor_dir, fusion=fusion)
    assert sensor.fusion_name == fusion
    recs = _recordings() if fusion in ("DF", "GDF", "DF-nll") else [_recordings()[0]]
    # The ML model's float32 pass agrees to ~1e-6 one window at a time and batched; EF's
    # expert blend (its δ_ml threshold, read through the online ML trust) amplifies that
    # up to ~40× (measured 2e-5 on its β and variance with a faithfully trained ML head),
    # so EF is held to 5e-5; every component and the other fusions to 1e-5.
    tol = 5e-5 if fusion == "EF" else 1e-5
    for rec in recs:
        _compare(_stream(sensor, rec), batch_estimate(sensor.bundle, rec, fusion=fusion),
                 beta_atol=tol, rtol=tol)


def test_stream_ef_follows_the_speedometer_through_v_th(sensor_dir):
    """EF's line of Eq. 11 depends on v_s: both the VMM-1 and the VMM-2 blend are taken.
    The trusted component's δ is raised above δ_th everywhere (a static ML variance scale,
    or VMM-2's δ as it is), so that the speedometer alone picks the line."""
    from uahl.sensor.bundle import load

    bundle = load(sensor_dir)
    assert bundle.fusions["EF"].estimator.trusted_ == "ml"
    bundle.ml_variance_scale = 1e6  # δ_ml = min(10⁶·variance, 1 deg²) = the clip ≥ δ_th
    sensor = VirtualSensor(bundle, fusion="EF")
    rec = synthetic_recording(400, seed=5, noise=0.002)
    v_th = bundle.fusions["EF"].estimator.v_th_  # chosen on fusion_check
    rec = _through_v_th(rec, low=min(0.4, 0.5 * v_th / rec.inputs[:, IDX["speedometer"]].min()))
    ref = batch_estimate(sensor.bundle, rec, fusion="EF")
    rows = np.isfinite(ref["beta"])
    ef = sensor.bundle.fusions["EF"].estimator
    cases = ef.cases(fusion_matrix(ref, sensor.columns)[rows])
    assert {1, 2} <= set(cases.tolist()), "the recording must cross v_th on the VMM lines"
    _compare(_stream(sensor, rec), ref)


@pytest.mark.parametrize("fusion", [None, "GDF"])
def test_onnx_backend_equals_torch(sensor_dir, onnx_dir, fusion):
    for rec in _recordings():
        a = estimates_to_arrays(VirtualSensor.load(sensor_dir, fusion=fusion).run(
            rec.inputs, rec.time))  # fmt: skip
        b = estimates_to_arrays(
            VirtualSensor.load(sensor_dir, backend="onnx", onnx_dir=onnx_dir,
                               fusion=fusion).run(rec.inputs, rec.time)  # fmt: skip
        )
        assert_estimates_match(b, a, KEYS, beta_atol=1e-4 * DEG, rtol=1e-4)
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
            "nu",
            "ml_trust",
        ):
            assert col in rows[0]  # fmt: skip
        trust = np.array([float(r["ml_trust"]) for r in rows])
        assert np.nanmin(trust) >= 1.0  # s_t, a ratio (not in deg²)
        col = {k: np.array([float(r[k]) for r in rows]) for k in
               ("beta_deg", "beta_low90_deg", "beta_high90_deg", "variance_deg2", "nu")}
        beta = col["beta_deg"]
        assert np.all(np.isfinite(beta))
        # The central 90 % interval is β ± q σ (values printed to 7 digits): q the 95 %
        # quantile of the tick's unit-variance predictive, Student-t with the fusion's ν
        # (∞, Gaussian, on fallback ticks).
        sensor = VirtualSensor.load(sensor_dir)
        nu = sensor.bundle.fusions[sensor.fusion_name].nu
        finite = col["nu"][np.isfinite(col["nu"])]
        np.testing.assert_allclose(finite, nu, rtol=1e-6)  # printed to 7 digits
        assert finite.size if np.isfinite(nu) else not finite.size
        q = np.array([unit_quantile(0.95, v) for v in col["nu"]])
        half = q * np.sqrt(col["variance_deg2"])
        digits = 1e-6 * (1 + np.abs(beta).max())
        for end, sign in (("beta_low90_deg", -1), ("beta_high90_deg", 1)):
            np.testing.assert_allclose(col[end], beta + sign * half, rtol=0, atol=digits,
                                       err_msg=end)  # fmt: skip
        ref = batch_estimate(sensor.bundle, source)
        has = np.isfinite(ref["beta"])
        np.testing.assert_allclose(beta[has], ref["beta"][has] / DEG, rtol=1e-6, atol=1e-5 / DEG)
        np.testing.assert_allclose(col["variance_deg2"][has], ref["variance"][has] / DEG**2,
                                   rtol=1e-5)  # fmt: skip


def test_uahl_stream_answers_every_stdin_row(sensor_dir):
    """Every output row is the sensor's on the same rows (a damaged cell read as NaN)."""
    folder = sample_dir()
    if folder is None:
        pytest.skip("ReV-StED sample not found beside the repository (shared/data)")
    text = (folder / "OBD_Sample.csv").read_text().splitlines()
    lines = [text[0], *text[1:151]]
    header = text[0].split(",")
    cells = lines[120].split(",")
    cells[header.index("yaw_rate")] = "garbage"  # a damaged cell in data row 119
    lines[120] = ",".join(cells)
    result = CliRunner().invoke(main, ["stream", str(sensor_dir)], input="\n".join(lines) + "\n")
    assert result.exit_code == 0, result.output
    out = list(csv.reader(io.StringIO(result.output)))
    assert tuple(out[0]) == ROW_COLUMNS and len(out) == 151
    assert "yaw_rate_nan" in out[120][ROW_COLUMNS.index("flags")].split("|")
    assert np.all(np.isfinite([float(r[ROW_COLUMNS.index("beta_deg")]) for r in out[1:]]))
    rec = read_recording(folder / "OBD_Sample.csv")
    inputs = rec.inputs[:150].copy()
    inputs[119, IDX["yaw_rate"]] = np.nan
    want = [e.row() for e in VirtualSensor.load(sensor_dir).run(inputs, rec.time[:150])]
    for name in ROW_COLUMNS:
        i = ROW_COLUMNS.index(name)
        got = [r[i] for r in out[1:]]
        if name == "flags":
            assert got == [w["flags"] for w in want]
        elif name == "time":
            np.testing.assert_allclose(np.array(got, float), [w["time"] for w in want],
                                       rtol=0, atol=1e-4)  # fmt: skip
        else:  # printed to 7 significant digits
            np.testing.assert_allclose(np.array(got, float), [float(w[name]) for w in want],
                                       rtol=1e-6, atol=1e-12, err_msg=name)  # fmt: skip
