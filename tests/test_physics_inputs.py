"""VMM inputs that gave silently wrong numbers: steering offset, yaw-rate R from truth,
Eq. 6's scale, and recordings at other sample rates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from helpers.linear_sim import random_drive
from helpers.reference_kf import reference_run
from uahl.data.io import read_recording, write_canonical
from uahl.data.recording import Recording
from uahl.errors import DataError
from uahl.physics.api import vmm_frame, vmm_outputs
from uahl.physics.identification import IdentificationConfig, identify
from uahl.physics.noise import fit_vmm2
from uahl.physics.params import VehicleParams
from uahl.physics.vmm1 import Vmm1, vmm1
from uahl.physics.vmm2 import Vmm2, Vmm2Config, Vmm2Noise, rough_beta_paper
from uahl.signals import DEG, I_STEERING

TRUE = VehicleParams(
    steering_ratio=18.0, lr=0.82, cornering_stiffness_front=60_000.0,
    cornering_stiffness_rear=95_000.0,
)  # fmt: skip
NOISE = Vmm2Noise(q=(1e-7, 0.0, 1e-5), r=(1e-4, 0.0, 4e-6), p0=(1e-4, 0.0, 1e-4))


def _rec(x, beta, name: str, dt: float = 0.02, extra=None) -> Recording:
    return Recording(
        name=name, time=np.arange(len(x)) * dt, inputs=x, target=beta, extra=extra or {}
    )


@pytest.fixture(scope="module")
def drives() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    return [random_drive(TRUE, 2000, seed=20 + s) for s in range(3)]


def _mae_deg(a, b) -> float:
    return float(np.mean(np.abs(np.asarray(a) - b)) / DEG)


# ------------------------------------------------------------------------ steering offset
@pytest.mark.parametrize("offset_deg", [-4.0, 1.5, 6.0])
def test_offset_is_subtracted_by_both_vmms(drives, offset_deg):
    """θ_A = (θ_sw − θ_0)/r_s: a shifted steering wheel with its θ_0 gives the same models."""
    x = drives[0][0]
    shifted = x.copy()
    shifted[:, I_STEERING] += offset_deg * DEG
    p_off = TRUE.with_(steering_offset=offset_deg * DEG)
    for a, b in ((vmm1(x, TRUE), vmm1(shifted, p_off)),):
        np.testing.assert_allclose(b.beta, a.beta, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(b.delta, a.delta, rtol=1e-9, atol=1e-14)
    streamed = np.array([Vmm1(p_off).update(row) for row in shifted])
    np.testing.assert_allclose(streamed[:, 0], vmm1(x, TRUE).beta, rtol=1e-9, atol=1e-14)
    for measurement in ("steady_state", "paper"):
        cfg = Vmm2Config(measurement=measurement)
        ref = Vmm2(TRUE, NOISE, cfg).run(x).beta
        np.testing.assert_allclose(Vmm2(p_off, NOISE, cfg).run(shifted).beta, ref, atol=1e-12)
        stream = Vmm2(p_off, NOISE, cfg).stream()
        rows = np.array([stream.update(r)[0] for r in shifted])
        np.testing.assert_allclose(rows, ref, atol=1e-12)
    # without θ_0 the kinematic β is off by about l_r/l · θ_0/r_s where the car goes straight
    wrong = vmm1(shifted, TRUE).beta - vmm1(x, TRUE).beta
    expected = TRUE.lr / TRUE.wheelbase * offset_deg * DEG / TRUE.steering_ratio
    assert np.median(wrong) == pytest.approx(expected, rel=0.05)


def test_identification_stores_the_offset_and_it_helps(drives):
    offset = 3.0 * DEG
    recs = []
    for s, (x, beta, _) in enumerate(drives):
        x = x.copy()
        x[:, I_STEERING] += offset
        recs.append(_rec(x, beta, f"d{s}"))
    res = identify(recs[:2], VehicleParams(), IdentificationConfig(n_boot=20))
    p = res.params
    assert p.steering_offset == pytest.approx(offset, abs=0.1 * DEG)
    assert p.steering_offset == res.estimates["steering_offset_deg"].value * DEG
    # VMM-2 follows the linear simulator's β: the offset is most of what is left
    errors = {}
    for label, params in (("with", p), ("without", p.with_(steering_offset=0.0))):
        model = fit_vmm2(params, recs[:1], recs[1:2], measurements=("steady_state",)).model
        errors[label] = _mae_deg(model.run(recs[2].inputs).beta, recs[2].target)
    assert errors["with"] < 0.3 * errors["without"], errors
    assert VehicleParams.from_dict(p.to_dict()) == p  # stored with the parameters


# ---------------------------------------------------------------- R of the yaw rate, onboard
def test_yaw_rate_noise_from_onboard_signals_only(drives, tmp_path):
    """Recordings carrying the simulator's true yaw rate (in memory), the same without it,
    and the same written to files and read back give one model."""
    mem = [_rec(x, b, f"d{s}", extra={"sim_yaw_rate": yaw}) for s, (x, b, yaw) in enumerate(drives)]
    plain = [_rec(x, b, f"d{s}") for s, (x, b, _) in enumerate(drives)]
    a = fit_vmm2(TRUE, mem[:2], mem[2:], measurements=("steady_state",)).model
    b = fit_vmm2(TRUE, plain[:2], plain[2:], measurements=("steady_state",)).model
    assert a.noise == b.noise and a.config == b.config
    files = [read_recording(write_canonical(r, tmp_path / f"{r.name}.csv")) for r in mem]
    c = fit_vmm2(TRUE, files[:2], files[2:], measurements=("steady_state",)).model
    assert c.noise.r[2] == pytest.approx(a.noise.r[2], rel=0.02)  # files round values
    assert "second differences" in a.noise.procedure["R_yaw_rate"]


# ------------------------------------------------------------------------ Eq. 6 as printed
def test_paper_fitted_variant_is_eq6_on_beta_scale(drives):
    recs = [_rec(x, b, f"d{s}") for s, (x, b, _) in enumerate(drives)]
    fit = fit_vmm2(TRUE, recs[:2], recs[2:])
    assert set(fit.variants) == {"paper", "paper_fitted", "steady_state"}
    fitted = fit.variants["paper_fitted"]
    g, b = fitted.config.measurement_gain, fitted.config.measurement_offset
    x = recs[0].inputs
    np.testing.assert_allclose(fitted.measurement(x), g * rough_beta_paper(x) + b, rtol=1e-15)
    # Eq. 6's v_y is track·ψ̇ and β ≈ l_r ψ̇/v − (slip term): the gain is near l_r / track
    assert g == pytest.approx(TRUE.lr / (0.5 * (TRUE.track_front + TRUE.track_rear)), rel=0.5)
    raw = _mae_deg(rough_beta_paper(x), recs[0].target)
    assert _mae_deg(fitted.measurement(x), recs[0].target) < 0.7 * raw
    # the stream gives the batch's numbers for the fitted variant too
    stream = fitted.stream()
    rows = np.array([stream.update(r)[0] for r in x])
    np.testing.assert_allclose(rows, fitted.run(x).beta, rtol=1e-10, atol=1e-14)
    assert fit.model.config.measurement == min(
        fit.validation_mae_deg, key=fit.validation_mae_deg.get
    )


# ------------------------------------------------------------------------------ sample rate
def _resampled(rec: Recording, dt: float) -> Recording:
    t = np.arange(0.0, rec.time[-1], dt)
    x = np.column_stack([np.interp(t, rec.time, rec.inputs[:, j]) for j in range(9)])
    return Recording(name=f"{rec.name}@{1 / dt:.0f}Hz", time=t, inputs=x,
                     target=np.interp(t, rec.time, rec.target))  # fmt: skip


@pytest.mark.parametrize("measurement", ["steady_state", "paper"])
def test_other_sample_rates_use_the_measured_period(drives, measurement):
    recs = [_rec(x, b, f"d{s}") for s, (x, b, _) in enumerate(drives)]
    model = fit_vmm2(TRUE, recs[:1], recs[1:2], measurements=(measurement,)).model
    test = recs[2]
    base = _mae_deg(vmm_outputs([test], TRUE, model)[0]["beta_vm2"], test.target)
    assert base < 0.005
    for dt, limit in ((0.01, 0.005), (0.1, 0.03)):  # 100 Hz (interpolated), 10 Hz
        other = _resampled(test, dt)
        assert other.stored_period == pytest.approx(dt, rel=1e-9)
        mae = _mae_deg(vmm_outputs([other], TRUE, model)[0]["beta_vm2"], other.target)
        as_if_50 = _mae_deg(model.run(other.inputs).beta, other.target)  # the old behaviour
        assert mae < limit and mae < 0.2 * as_if_50, (dt, mae, as_if_50)
        # one batch with recordings at two rates = each on its own
        both = vmm_outputs([test, other], TRUE, model)
        np.testing.assert_array_equal(
            both[1]["beta_vm2"], vmm_outputs([other], TRUE, model)[0]["beta_vm2"]
        )
        # the stream at that rate gives the batch's numbers
        stream = model.for_period(dt).stream()
        rows = np.array([stream.update(r)[0] for r in other.inputs])
        np.testing.assert_allclose(rows, both[1]["beta_vm2"], rtol=1e-9, atol=1e-13)


def test_for_period_scales_q_and_keeps_the_fitted_period():
    model = Vmm2(TRUE, NOISE)
    assert model.for_period(0.02 * (1 + 1e-4)) is model
    fast = model.for_period(0.01)
    assert fast.config.dt == 0.01 and fast.noise.r == NOISE.r
    np.testing.assert_allclose(fast.noise.q, np.array(NOISE.q) * 0.5, rtol=1e-15)
    with pytest.raises(DataError, match="sample period"):
        model.for_period(0.0)


def test_fit_refuses_mixed_rates_and_fits_at_the_data_rate(drives):
    recs = [_rec(x, b, f"d{s}") for s, (x, b, _) in enumerate(drives)]
    with pytest.raises(DataError, match="different sample rates"):
        fit_vmm2(TRUE, recs[:1], [_resampled(recs[1], 0.01)])
    fast = [_resampled(r, 0.01) for r in recs[:2]]
    model = fit_vmm2(TRUE, fast[:1], fast[1:], measurements=("steady_state",)).model
    assert math.isclose(model.config.dt, 0.01, rel_tol=1e-9)


# ------------------------------------------------------------------------ δ_vm2_adaptive
def test_delta_adaptive_scales_p_only_under_model_mismatch(drives):
    recs = [_rec(x, b, f"d{s}") for s, (x, b, _) in enumerate(drives)]
    x = recs[2].inputs
    ratios, nis_means = {}, {}
    for label, params in (
        ("right", TRUE),
        ("wrong C_f", TRUE.with_(cornering_stiffness_front=4e4)),
    ):
        model = fit_vmm2(params, recs[:1], recs[1:2], measurements=("steady_state",)).model
        out = model.run(x)
        delta = model.delta_adaptive(x, out)
        assert np.all(delta >= out.var_beta)
        ratios[label] = float(np.median(delta / out.var_beta))
        nis_means[label] = float(np.mean(model.innovation_nis(x, out)[1:]))
    # a consistent filter has E[NIS] ≈ dim z = 2 (here less: R holds the bias too)
    assert nis_means["right"] < 2.5 and ratios["right"] == 1.0
    assert nis_means["wrong C_f"] > 5.0 and ratios["wrong C_f"] > 2.0, (nis_means, ratios)


@pytest.mark.parametrize("measurement", ["steady_state", "paper"])
def test_delta_adaptive_stream_equals_batch_and_nis_is_the_filters(drives, measurement):
    x = drives[0][0]
    model = Vmm2(
        TRUE.with_(cornering_stiffness_front=4e4), NOISE, Vmm2Config(measurement=measurement)
    )
    out = model.run(x)
    nis = model.innovation_nis(x, out)
    # the NIS the reference filter saw, sample by sample
    ref = reference_run(model, x)
    np.testing.assert_allclose(nis, ref.nis, rtol=1e-9, atol=1e-12)
    stream = model.stream()
    streamed = []
    for row in x:
        stream.update(row)
        streamed.append(stream.delta_adaptive)
    np.testing.assert_allclose(streamed, model.delta_adaptive(x, out), rtol=1e-9, atol=1e-18)
    rec = _rec(x, drives[0][1], "d0")
    outs = vmm_outputs([rec], TRUE.with_(cornering_stiffness_front=4e4), model)[0]
    np.testing.assert_array_equal(outs["delta_vm2_adaptive"], model.delta_adaptive(x, out))
    frame = vmm_frame(rec, outs)
    np.testing.assert_allclose(
        frame["delta_vm2_adaptive_deg2"], outs["delta_vm2_adaptive"] / DEG**2
    )
