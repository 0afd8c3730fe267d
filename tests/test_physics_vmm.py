"""VMM-1 and VMM-2: equations, exact discretisation, FilterPy cross-check, stream = batch."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from helpers.linear_sim import load_real_sample, random_drive, simulate
from helpers.reference_kf import filterpy_run, reference_run
from uahl.errors import ConfigError, DataError
from uahl.physics import vmm1 as vmm1_mod
from uahl.physics import vmm2 as vmm2_mod
from uahl.physics.params import VehicleParams
from uahl.physics.vmm1 import Vmm1, vehicle_speed, vmm1
from uahl.physics.vmm2 import Vmm2, Vmm2Config, Vmm2Noise, rough_beta_paper, zoh
from uahl.physics.vmm2 import filter as vmm2_filter
from uahl.signals import DEG, IDX

SHARED = Path(os.environ.get("UAHL_SHARED", Path(__file__).parents[2] / "shared"))
SAMPLE = SHARED / "data" / "revsted-sample" / "OBD_Sample.csv"
P = VehicleParams()
NOISE = Vmm2Noise(q=(1e-7, 0.0, 1e-5), r=(1e-4, 0.0, 4e-6), p0=(1e-4, 0.0, 1e-4))
NOISE_CORR = Vmm2Noise(q=(1e-7, 2e-8, 1e-5), r=(1e-4, 3e-6, 4e-6), p0=(1e-4, 1e-6, 1e-4))


def _drive(n: int = 600, seed: int = 3) -> np.ndarray:
    """A drive that starts from standstill (exercises the kinematic hold below v_min)."""
    speed = np.concatenate([np.linspace(0.0, 6.0, 150), np.linspace(6.0, 22.0, n - 150)])
    delta = 0.04 * np.sin(np.arange(n) * 0.02 * 2.0) + 0.01
    x, _, _ = simulate(P, speed, delta, seed=seed)
    return x


# ----------------------------------------------------------------------------------- VMM-1
def test_vmm1_equations_and_signs():
    x = np.zeros((3, 9))
    x[:, IDX["steering_wheel_angle"]] = [0.0, 2.0, -2.0]
    for key in ("fl", "fr", "rl", "rr"):
        x[:, IDX[f"wheel_speed_{key}"]] = 10.0
    out = vmm1(x, P)
    theta = 2.0 / P.steering_ratio
    assert out.beta[0] == 0.0 and out.yaw_rate[0] == 0.0
    assert out.beta[1] == pytest.approx(math.atan(P.lr / P.wheelbase * math.tan(theta)), 1e-15)
    assert out.yaw_rate[1] == pytest.approx(10.0 * math.tan(theta) / P.wheelbase, 1e-15)
    assert out.beta[2] == -out.beta[1]  # left positive, odd in the steering
    np.testing.assert_allclose(out.delta, np.abs(out.yaw_rate))  # ψ̇_obd = 0 here


def test_vmm1_speed_from_wheels_not_speedometer():
    x = _drive()
    x2 = x.copy()
    x2[:, IDX["speedometer"]] *= 1.3
    np.testing.assert_array_equal(vmm1(x, P).yaw_rate, vmm1(x2, P).yaw_rate)
    np.testing.assert_allclose(vehicle_speed(x), x[:, 5:9].mean(axis=1), rtol=1e-15)


def test_vmm1_stream_equals_batch():
    x = _drive()
    batch = vmm1(x, P)
    model = Vmm1(P)
    stream = np.array([model.update(row) for row in x])
    np.testing.assert_allclose(stream[:, 0], batch.beta, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(stream[:, 1], batch.yaw_rate, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(stream[:, 2], batch.delta, rtol=1e-12, atol=1e-15)


def test_vmm1_batched_shape():
    xb = np.stack([_drive(seed=1), _drive(seed=2)])
    out = vmm1(xb, P)
    assert out.beta.shape == (2, 600)
    np.testing.assert_array_equal(out.beta[1], vmm1(xb[1], P).beta)


# ------------------------------------------------------------------------------ ZOH exact
def _expm_reference(v: float, params: VehicleParams, dt: float):
    a, b = vmm2_mod.continuous_matrices(np.array(v), params)
    m = np.zeros((3, 3))
    m[:2, :2], m[:2, 2] = a, b
    e = scipy.linalg.expm(m * dt)
    return e[:2, :2], e[:2, 2]


@pytest.mark.parametrize(
    "params",
    [
        P,
        P.with_(cornering_stiffness_front=30_000.0, yaw_inertia=1200.0),
        # oversteering: det A passes through 0 at the critical speed (series fallback)
        P.with_(cornering_stiffness_front=110_000.0, cornering_stiffness_rear=60_000.0),
    ],
)
def test_zoh_matches_scipy_expm(params):
    speeds = np.concatenate([np.geomspace(2.0, 70.0, 60), [3.3, 4.05, 4.1]])
    cf, cr = params.cornering_stiffness_front, params.cornering_stiffness_rear
    excess = cf * params.lf - cr * params.lr
    if excess > 0:  # critical speed and its neighbourhood
        v_crit = math.sqrt(cf * cr * params.wheelbase**2 / (params.mass * excess))
        speeds = np.concatenate([speeds, v_crit * (1 + np.array([0, 1e-9, -1e-6, 1e-3]))])
    f11, f12, f21, f22, g1, g2 = zoh(speeds, params, 0.02)
    consts = vmm2_mod.model_constants(params)
    for i, v in enumerate(speeds):
        phi_ref, gam_ref = _expm_reference(v, params, 0.02)
        phi = np.array([[f11[i], f12[i]], [f21[i], f22[i]]])
        np.testing.assert_allclose(phi, phi_ref, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose([g1[i], g2[i]], gam_ref, rtol=1e-10, atol=1e-13)
        scalar = vmm2_mod.zoh_scalar(float(v), consts, 0.02)
        np.testing.assert_allclose(
            scalar, [f11[i], f12[i], f21[i], f22[i], g1[i], g2[i]], rtol=1e-12, atol=1e-15
        )


def test_zoh_differs_from_forward_euler_at_low_speed():
    """Why expm: at 5 m/s forward Euler's Φ is off by more than 10 % in an entry."""
    a, _ = vmm2_mod.continuous_matrices(np.array(5.0), P)
    f11, *_ = zoh(np.array([5.0]), P, 0.02)
    assert abs((1 + a[0, 0] * 0.02) - f11[0]) / f11[0] > 0.1


# ------------------------------------------------------------------------------ measurements
def test_rough_beta_paper_is_eq6():
    x = np.zeros((2, 9))
    x[0, [IDX["wheel_speed_fl"], IDX["wheel_speed_fr"]]] = [9.0, 10.0]
    x[0, [IDX["wheel_speed_rl"], IDX["wheel_speed_rr"]]] = [9.2, 9.8]
    vx, vy = (9 + 10 + 9.2 + 9.8) / 4, (10 - 9 + 9.8 - 9.2) / 2
    np.testing.assert_allclose(rough_beta_paper(x), [math.atan(vy / vx), 0.0], rtol=1e-15)


def test_steady_state_measurement_recovers_linear_model_beta():
    """On steady-state linear-model data β_ss equals the true β (its derivation)."""
    n = 400
    x, beta, _ = simulate(
        P, np.full(n, 15.0), np.full(n, 0.02), yaw_noise=0, ay_noise=0, wheel_noise=0
    )
    ss = vmm2_mod.rough_beta_steady_state(x, P)
    assert abs(ss[-1] - beta[-1]) < 5e-3 * abs(beta[-1])  # v from wheels: v·cos β etc.


# ------------------------------------------- reference filter vs FilterPy; kernel, stream
TOL = {"rtol": 1e-9, "atol": 1e-15}


def _assert_run_equals(ours, ref, tol=TOL):
    np.testing.assert_allclose(ours.beta, ref.states[:, 0], **tol)
    np.testing.assert_allclose(ours.yaw_rate, ref.states[:, 1], **tol)
    np.testing.assert_allclose(ours.var_beta, ref.covs[:, 0, 0], **tol)
    np.testing.assert_allclose(ours.cov_beta_yaw_rate, ref.covs[:, 0, 1], **tol)
    np.testing.assert_allclose(ours.var_yaw_rate, ref.covs[:, 1, 1], **tol)
    assert ours.nll == pytest.approx(ref.nll, rel=tol["rtol"])


@pytest.mark.parametrize("measurement", ["paper", "steady_state"])
@pytest.mark.parametrize("noise", [NOISE, NOISE_CORR], ids=["diagonal_R", "correlated_R"])
def test_reference_filter_matches_filterpy(measurement, noise):
    model = Vmm2(P, noise, Vmm2Config(measurement=measurement))
    x = _drive()
    ref, fp = reference_run(model, x), filterpy_run(model, x)
    np.testing.assert_allclose(ref.states, fp.states, **TOL)
    np.testing.assert_allclose(ref.covs, fp.covs, **TOL)
    assert ref.nll == pytest.approx(fp.nll, rel=1e-9)
    assert np.all(ref.covs[:, 0, 0] > 0)


@pytest.mark.parametrize("measurement", ["paper", "steady_state"])
@pytest.mark.parametrize("noise", [NOISE, NOISE_CORR], ids=["diagonal_R", "correlated_R"])
def test_batch_kernel_matches_reference_filter(measurement, noise):
    """Both time loops (floats for < 8 recordings, vectorised for more) equal the reference."""
    model = Vmm2(P, noise, Vmm2Config(measurement=measurement))
    x = _drive()
    ref = reference_run(model, x)
    ours = model.run(x)
    _assert_run_equals(ours, ref)
    np.testing.assert_array_equal(ours.delta, ours.var_beta)
    batched = model.run_batch([x] * 8)[5]  # the vectorised numpy loop
    _assert_run_equals(batched, ref)


def test_reference_filter_step_is_predict_then_update():
    args = (0.01, 0.1, 2e-4, 1e-6, 3e-4, 0.9, -0.01, 0.02, 0.95, 1e-3, 2e-3)
    prior = vmm2_filter.predict(*args, (1e-6, 0.0, 1e-5))
    # P⁻ = Φ P Φᵀ + Q against numpy
    phi = np.array([[0.9, -0.01], [0.02, 0.95]])
    p_prior = phi @ np.array([[2e-4, 1e-6], [1e-6, 3e-4]]) @ phi.T + np.diag([1e-6, 1e-5])
    np.testing.assert_allclose([prior.p11, prior.p12, prior.p22], p_prior[[0, 0, 1], [0, 1, 1]])
    np.testing.assert_allclose([prior.x1, prior.x2], phi @ [0.01, 0.1] + [1e-3, 2e-3])
    post = vmm2_filter.step(*args, 0.02, 0.12, (1e-6, 0.0, 1e-5), (1e-4, 0.0, 4e-6))
    assert post == vmm2_filter.update(*prior, 0.02, 0.12, (1e-4, 0.0, 4e-6))
    # K = P⁻ S⁻¹, x⁺ = x⁻ + K y against numpy
    s = p_prior + np.diag([1e-4, 4e-6])
    x_post = [prior.x1, prior.x2] + p_prior @ np.linalg.solve(s, [0.02 - prior.x1, 0.12 - prior.x2])
    np.testing.assert_allclose([post.x1, post.x2], x_post, rtol=1e-12)
    assert post.det_s == pytest.approx(np.linalg.det(s), rel=1e-12)


@pytest.mark.parametrize("measurement", ["paper", "steady_state"])
@pytest.mark.parametrize("noise", [NOISE, NOISE_CORR], ids=["diagonal_R", "correlated_R"])
def test_stream_equals_batch(noise, measurement):
    model = Vmm2(P, noise, Vmm2Config(measurement=measurement))
    x = _drive()
    batch = model.run(x)
    stream = model.stream()
    rows = np.array([stream.update(row) for row in x])
    ref = reference_run(model, x)
    np.testing.assert_allclose(rows[:, 0], ref.states[:, 0], rtol=1e-11, atol=1e-15)
    np.testing.assert_allclose(rows[:, 2], ref.covs[:, 0, 0], rtol=1e-11, atol=1e-18)
    np.testing.assert_allclose(rows[:, 0], batch.beta, rtol=1e-11, atol=1e-15)
    np.testing.assert_allclose(rows[:, 1], batch.yaw_rate, rtol=1e-11, atol=1e-15)
    np.testing.assert_allclose(rows[:, 2], batch.var_beta, rtol=1e-11, atol=1e-18)
    stream.reset()
    assert stream.update(x[0]) == pytest.approx(tuple(rows[0]), rel=1e-15)


def test_batch_of_unequal_lengths_equals_single_runs():
    model = Vmm2(P, NOISE)
    recs = [_drive(seed=s)[:n] for s, n in ((1, 600), (2, 170), (3, 1), (4, 433))]
    outs = model.run_batch(recs)
    for rec, out in zip(recs, outs, strict=True):
        single = model.run(rec)
        assert out.beta.shape == (len(rec),)
        np.testing.assert_array_equal(out.beta, single.beta)
        np.testing.assert_array_equal(out.var_beta, single.var_beta)
        assert out.nll == pytest.approx(single.nll, rel=1e-12)
    padded = np.zeros((2, 600, 9))
    padded[0], padded[1, :170] = recs[0], recs[1]
    res = model.filter_batch(padded, [600, 170])
    assert np.all(np.isnan(res.beta[1, 170:]))
    np.testing.assert_array_equal(res.beta[1, :170], outs[1].beta)


def test_vectorised_batch_equals_float_path():
    """>= 8 recordings take the numpy loop, fewer the float loop: same numbers."""
    model = Vmm2(P, NOISE)
    recs = [_drive(seed=s)[: 300 + 37 * s] for s in range(9)]
    outs = model.run_batch(recs)
    for rec, out in zip(recs, outs, strict=True):
        single = model.run(rec)
        np.testing.assert_allclose(out.beta, single.beta, rtol=1e-12, atol=1e-17)
        np.testing.assert_allclose(out.var_beta, single.var_beta, rtol=1e-12, atol=1e-20)
        assert out.nll == pytest.approx(single.nll, rel=1e-12)


def test_low_speed_holds_kinematic_relation():
    model = Vmm2(P, NOISE)
    x = _drive()
    f11, f12, f21, f22, u1, u2 = model.transition(x)
    slow = vehicle_speed(x) < model.config.v_min
    assert slow.sum() > 20
    assert np.all(np.array([f11, f12, f21, f22])[:, slow] == 0.0)
    kin = vmm1(x[slow], P)
    np.testing.assert_allclose(u1[slow], kin.beta, rtol=1e-14, atol=1e-18)
    np.testing.assert_allclose(u2[slow], kin.yaw_rate, rtol=1e-14, atol=1e-18)
    out = model.run(x)
    assert np.all(np.isfinite(out.beta)) and np.all(np.isfinite(out.var_beta))


def test_standstill_and_signed_reverse_wheel_speeds():
    """Standstill and reversing (signed wheel speeds < 0) take the kinematic hold: finite,
    no division by v; VMM-1's ψ̇ follows the sign of v (a left steer in reverse yaws right)."""
    model = Vmm2(P, NOISE)
    n = 200
    x = np.zeros((n, 9))
    x[:, IDX["steering_wheel_angle"]] = 2.0  # rad at the wheel rim: θ_A ≈ 5.6°, left
    speed = np.concatenate([np.zeros(50), -np.linspace(0.0, 1.5, n - 50)])  # stop, reverse
    for key in ("fl", "fr", "rl", "rr"):
        x[:, IDX[f"wheel_speed_{key}"]] = speed
    kin = vmm1(x, P)
    assert np.all(kin.yaw_rate[:50] == 0.0) and np.all(kin.yaw_rate[51:] < 0.0)
    out = model.run(x)
    assert np.all(np.isfinite(out.beta)) and np.all(np.isfinite(out.var_beta))
    f11, f12, f21, f22, u1, u2 = model.transition(x)
    assert np.all(np.array([f11, f12, f21, f22]) == 0.0)
    np.testing.assert_allclose(u2, kin.yaw_rate, rtol=1e-14, atol=1e-18)
    stream = model.stream()
    streamed = np.array([stream.update(tuple(r))[0] for r in x])
    np.testing.assert_allclose(streamed, out.beta, rtol=1e-11, atol=1e-15)


def test_filter_tracks_linear_model_truth():
    x, beta, _ = random_drive(P, 3000, seed=5)
    for measurement, limit in (("steady_state", 0.05), ("paper", 0.1)):
        out = Vmm2(P, NOISE, Vmm2Config(measurement=measurement)).run(x)
        mae = np.mean(np.abs(out.beta - beta)) / DEG
        assert mae < limit, (measurement, mae)
    assert np.mean(np.abs(vmm1(x, P).beta - beta)) / DEG > 0.2  # kinematic model fails


def test_model_json_round_trip(tmp_path):
    model = Vmm2(P.with_(steering_ratio=19.0), NOISE_CORR, Vmm2Config(measurement="paper"))
    model.save(tmp_path / "vmm2.json")
    back = Vmm2.load(tmp_path / "vmm2.json")
    assert back.params == model.params and back.config == model.config
    assert back.noise == model.noise
    x = _drive()
    np.testing.assert_array_equal(back.run(x).beta, model.run(x).beta)


def test_noise_must_be_positive_definite():
    with pytest.raises(ConfigError, match="Vmm2Noise.q must be positive definite"):
        Vmm2Noise(q=(1.0, 2.0, 1.0), r=(1, 0, 1), p0=(1, 0, 1))
    with pytest.raises(ConfigError, match="Vmm2Noise.r must be three numbers"):
        Vmm2Noise(q=(1, 0, 1), r=(1, 0), p0=(1, 0, 1))
    assert Vmm2Noise(q=(1, 0, 1), r=(1, 0, 1), p0=(2, 1, 1)).p0 == (2.0, 1.0, 1.0)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"measurement": "Eq6"}, "Vmm2Config.measurement must be one of"),
        ({"v_min": 0.0}, "Vmm2Config.v_min must be"),
        ({"dt": -0.02}, "Vmm2Config.dt must be"),
        ({"dt": float("nan")}, "Vmm2Config.dt must be"),
    ],
)
def test_config_constraints(changes, match):
    with pytest.raises(ConfigError, match=match):
        Vmm2Config(**changes)


def test_model_file_errors(tmp_path):
    good = Vmm2(P, NOISE).to_dict()
    with pytest.raises(ConfigError, match="not a VMM-2 model file"):
        Vmm2.from_dict({**good, "format": "other/1"})
    with pytest.raises(ConfigError, match=r"unknown Vmm2Config key\(s\) \['dtt'\]"):
        Vmm2.from_dict({**good, "config": {**good["config"], "dtt": 0.01}})
    with pytest.raises(ConfigError, match="missing 'noise'"):
        Vmm2.from_dict({k: v for k, v in good.items() if k != "noise"})
    with pytest.raises(DataError, match="inputs must have shape"):
        Vmm2(P).run(np.zeros((10, 8)))


# ---------------------------------------------------------------------------- real sample
@pytest.fixture(scope="module")
def real():
    if not SAMPLE.exists():
        pytest.skip(f"real ReV-StED sample not found at {SAMPLE}")
    return load_real_sample(SAMPLE)


def test_real_sample_signs_and_vmm1_low_speed_turn(real):
    x, beta = real
    v = vehicle_speed(x)
    slope = np.polyfit(v * x[:, IDX["yaw_rate"]], x[:, IDX["lateral_acceleration"]], 1)[0]
    assert 0.9 < slope < 1.1  # ISO sign after the reader's flip
    turn = (v < 20 / 3.6) & (np.abs(x[:, IDX["yaw_rate"]]) > 10 * DEG)
    assert turn.sum() > 100
    out = vmm1(x, P.with_(steering_ratio=20.5, lr=0.8))
    # The README: a kinematic model with r_s ≈ 20, l_r ≈ 0.8 m follows the truth closely.
    assert np.mean(np.abs(out.beta[turn] - beta[turn])) / DEG < 0.6
    assert np.corrcoef(out.beta[turn], beta[turn])[0, 1] > 0.9


def test_module_names_follow_paper():
    assert "Eq. 4" in vmm1_mod.__doc__ and "Eq. 6" in vmm2_mod.__doc__
