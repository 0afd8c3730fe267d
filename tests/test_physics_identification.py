"""Parameter identification, VMM-2 noise fitting, Hypothesis 1 and the physics CLI."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from helpers.linear_sim import load_real_sample, random_drive
from uahl.cli import main
from uahl.data.recording import Recording
from uahl.errors import DataError
from uahl.physics.hypothesis import effective_sample_size, hypothesis1, hypothesis1_figure
from uahl.physics.identification import IdentificationConfig, _huber, identify
from uahl.physics.noise import fit_vmm2, yaw_rate_noise_variance
from uahl.physics.params import VehicleParams
from uahl.physics.quality import errors_deg
from uahl.physics.vmm2 import Vmm2
from uahl.signals import DEG, IDX

SHARED = Path(os.environ.get("UAHL_SHARED", Path(__file__).parents[2] / "shared"))
SAMPLE_DIR = SHARED / "data" / "revsted-sample"
SAMPLE = SAMPLE_DIR / "OBD_Sample.csv"
TRUE = VehicleParams(
    steering_ratio=18.0, lr=0.82, cornering_stiffness_front=60_000.0,
    cornering_stiffness_rear=95_000.0,
)  # fmt: skip
FAST = IdentificationConfig(n_boot=20)


def _rec(x, beta, name: str, target: bool = True) -> Recording:
    return Recording(
        name=name, time=np.arange(len(x)) * 0.02, inputs=x, target=beta if target else None
    )


@pytest.fixture(scope="module")
def simulated() -> list[Recording]:
    return [_rec(*random_drive(TRUE, 4000, seed=10 + s)[:2], f"sim{s}") for s in range(3)]


@pytest.fixture(scope="module")
def real() -> Recording:
    if not SAMPLE.exists():
        pytest.skip(f"real ReV-StED sample not found at {SAMPLE}")
    x, beta = load_real_sample(SAMPLE)
    return _rec(x, beta, "OBD_Sample")


# --------------------------------------------------------------------------- identification
def test_identification_recovers_simulated_parameters(simulated):
    res = identify(simulated, VehicleParams(), FAST)  # starts from other (default) values
    p = res.params
    assert p.steering_ratio == pytest.approx(18.0, rel=0.01)
    assert p.lr == pytest.approx(0.82, rel=0.02)
    assert p.cornering_stiffness_front == pytest.approx(60_000.0, rel=0.03)
    assert p.cornering_stiffness_rear == pytest.approx(95_000.0, rel=0.03)
    k_us = res.estimates["understeer_gradient_deg"].value * DEG
    assert k_us == pytest.approx(TRUE.understeer_gradient(), rel=0.15)
    for e in res.estimates.values():
        assert e.low <= e.value <= e.high


def test_identification_onboard_only_gives_steering_ratio(simulated):
    onboard = [_rec(r.inputs, None, r.name, target=False) for r in simulated]
    res = identify(onboard, VehicleParams(), FAST)
    assert set(res.estimates) == {
        "steering_ratio",
        "steering_offset_deg",
        "understeer_gradient_deg",
    }
    assert res.params.steering_ratio == pytest.approx(18.0, rel=0.01)
    assert res.params.lr == VehicleParams().lr  # untouched without β
    assert any("no ground-truth" in n for n in res.notes)


def test_real_sample_steering_ratio_plausible_and_scales(real):
    res = identify([real], VehicleParams(), FAST)
    rs = res.estimates["steering_ratio"]
    assert 19.5 < rs.value < 22.5  # README: about 20-21
    assert rs.low < rs.value < rs.high
    assert 0.6 < res.params.lr < 1.0  # README: about 0.8 m
    # too little excitation at speed in 20 s: stiffnesses are reported but not adopted
    assert res.params.cornering_stiffness_front == VehicleParams().cornering_stiffness_front
    scaled = real.inputs.copy()
    scaled[:, IDX["steering_wheel_angle"]] *= 1.25
    res2 = identify([_rec(scaled, real.target, "scaled")], VehicleParams(), FAST)
    rs2 = res2.estimates["steering_ratio"]
    assert rs2.value == pytest.approx(1.25 * rs.value, rel=1e-6)
    assert rs2.low == pytest.approx(1.25 * rs.low, rel=1e-6)


def test_huber_is_scale_equivariant_and_robust():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 2))
    y = x @ [2.0, -1.0] + 0.5 + rng.normal(0, 0.1, 500)
    y[:25] += 50.0  # 5 % gross outliers
    coef = _huber(x, y)
    np.testing.assert_allclose(coef, [2.0, -1.0, 0.5], atol=0.05)
    np.testing.assert_allclose(_huber(x, 3.0 * y), 3.0 * coef, rtol=1e-8)


def test_identification_rejects_data_without_cornering():
    x = np.zeros((500, 9))
    x[:, 5:9] = 10.0
    with pytest.raises(DataError, match="steering ratio"):
        identify([_rec(x, None, "straight", target=False)], VehicleParams(), FAST)


# ------------------------------------------------------------------------------ VMM-2 noise
def test_yaw_noise_variance_from_second_differences():
    rng = np.random.default_rng(1)
    t = np.arange(20_000) * 0.02
    yaw = 0.2 * np.sin(0.3 * t) + rng.normal(0, 0.004, t.size)
    assert yaw_rate_noise_variance([yaw]) == pytest.approx(0.004**2, rel=0.05)


def test_fit_vmm2_estimates_r_and_q_and_saves_them(simulated, tmp_path):
    fit = fit_vmm2(TRUE, simulated[:2], simulated[2:])
    model = fit.model
    assert set(fit.validation_mae_deg) == {"paper", "steady_state", "paper_fitted"}
    best = min(fit.validation_mae_deg, key=fit.validation_mae_deg.get)
    assert model.config.measurement == best
    # R_ψψ: the simulator's yaw noise σ = 0.002 rad/s
    assert math.sqrt(model.noise.r[2]) == pytest.approx(0.002, rel=0.1)
    # R_ββ is the measurement's mean squared error on the training data
    err = np.concatenate([model.measurement(r.inputs) - r.target for r in simulated[:2]])
    assert model.noise.r[0] == pytest.approx(np.mean(err**2), rel=1e-12)
    # the fitted filter beats the data-sheet prior on validation
    prior = Vmm2(TRUE, config=model.config).run(simulated[2].inputs)
    fitted = model.run(simulated[2].inputs)
    truth = simulated[2].target
    assert np.mean(np.abs(fitted.beta - truth)) < np.mean(np.abs(prior.beta - truth))
    model.save(tmp_path / "m.json")
    saved = json.loads((tmp_path / "m.json").read_text())
    assert saved["noise"]["q"] == list(model.noise.q)
    assert saved["noise"]["procedure"]["measurement_choice"]["chosen"] == best
    # a q within a decade of the search's lower edge is flagged (the filter then ignores that z)
    for variant in fit.variants.values():
        proc = variant.noise.procedure
        low = proc["log10_q_bounds"][0]
        named = (("q_beta", variant.noise.q[0]), ("q_yaw_rate", variant.noise.q[2]))
        assert set(proc["at_lower_bound"]) == {n for n, q in named if math.log10(q) <= low + 1.0}
    # exact linear model: the paper's β̃ (≈ atan(ψ̇·track/v), no sideslip in it) carries nothing the
    # model lacks, so its q_β goes to the bound
    assert "q_beta" in fit.variants["paper"].noise.procedure["at_lower_bound"]


# ---------------------------------------------------------------------------- Hypothesis 1
def test_hypothesis1_matches_scipy_and_paper_formula():
    rng = np.random.default_rng(2)
    x = rng.normal(size=5000)
    y = 0.7 * x + rng.normal(size=5000)
    res = hypothesis1(x, y)
    r = np.corrcoef(x, y)[0, 1]
    assert res.r == pytest.approx(r, rel=1e-12)
    assert res.t_stat == pytest.approx(r * math.sqrt(4998 / (1 - r * r)), rel=1e-12)
    assert res.n_eff == pytest.approx(5000, rel=0.05)  # white noise: no loss
    # the paper's numbers: r = 0.732, t* = 453 ⇒ n ≈ 1.78e5
    n_paper = 2 + 453**2 * (1 - 0.732**2) / 0.732**2
    assert 1.7e5 < n_paper < 1.85e5


def test_effective_sample_size_of_ar1_series():
    """Two independent AR(1) series with φ: N_eff/N → (1 − φ²)/(1 + φ²)."""
    rng = np.random.default_rng(3)
    n, phi = 200_000, 0.9
    from scipy.signal import lfilter

    x = lfilter([1.0], [1.0, -phi], rng.normal(size=n))
    y = lfilter([1.0], [1.0, -phi], rng.normal(size=n))
    y = y + 0.5 * x  # correlated, same autocorrelation structure in x
    n_eff, _ = effective_sample_size(x, y)
    assert n_eff / n == pytest.approx((1 - phi**2) / (1 + phi**2), rel=0.15)
    # segments: lags never cross a boundary (two halves ≈ the whole)
    n_eff2, _ = effective_sample_size(x, y, segments=[n // 2, n - n // 2])
    assert n_eff2 == pytest.approx(n_eff, rel=0.02)
    res = hypothesis1(x, y)
    assert res.t_stat_eff < res.t_stat / 3


def test_hypothesis1_figure_writes_png(tmp_path):
    rng = np.random.default_rng(4)
    x = np.abs(rng.normal(size=2000)) * DEG
    y = 0.3 * x + np.abs(rng.normal(size=2000)) * 0.1 * DEG
    res = hypothesis1(x, y)
    path = hypothesis1_figure(x, y, res, tmp_path / "h1.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_table2_conditions():
    vs = np.array([5.0, 5.0, 10.0, 10.0]) / 1.0  # m/s: 18 km/h and 36 km/h
    ay = np.array([1.0, -4.0, 2.0, 5.0])
    truth = np.zeros(4)
    est = np.array([1.0, 2.0, 3.0, 4.0]) * DEG
    res = errors_deg(truth, est, vs, ay)
    assert [res[c]["mae"] for c in ("c1", "c2", "c3", "c4")] == pytest.approx([1, 2, 3, 4])
    assert res["all"]["maxe"] == pytest.approx(4.0) and res["all"]["mse"] == pytest.approx(7.5)


# -------------------------------------------------------------------------------------- CLI
def test_cli_identify_fit_vmm_hypothesis(tmp_path, real):
    runner = CliRunner()
    params = tmp_path / "params.json"
    r = runner.invoke(main, ["identify", str(SAMPLE), "--out", str(params), "--n-boot", "20"])
    assert r.exit_code == 0, r.output
    assert "steering_ratio" in r.output
    loaded = VehicleParams.load(params)
    assert 19.5 < loaded.steering_ratio < 22.5
    model = tmp_path / "vmm2.json"
    r = runner.invoke(main, ["vmm2-fit", str(SAMPLE), "--params", str(params), "--out", str(model)])
    assert r.exit_code == 0, r.output
    assert Vmm2.load(model).params == loaded
    out = tmp_path / "vmm.csv"
    r = runner.invoke(main, ["vmm", str(SAMPLE), "--model", str(model), "--out", str(out)])
    assert r.exit_code == 0, r.output
    import pandas as pd

    frame = pd.read_csv(out)
    assert list(frame.columns[:5]) == [
        "time", "beta_vm1_deg", "delta_vm1_deg_s", "beta_vm2_deg", "delta_vm2_deg2"
    ]  # fmt: skip
    assert len(frame) == len(real)
    np.testing.assert_allclose(frame["time"], real.time + 1716990839.85 - real.time[0], atol=1e-6)
    assert "VMM-2" in r.output and "mae" in r.output
    r = runner.invoke(
        main, ["hypothesis1", str(SAMPLE), "--params", str(params), "--figure",
               str(tmp_path / "h.png")],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "Pearson r" in r.output and (tmp_path / "h.png").exists()


def test_cli_bad_params_file_is_a_clean_error(tmp_path):
    if not SAMPLE.exists():
        pytest.skip(f"real ReV-StED sample not found at {SAMPLE}")
    bad = tmp_path / "bad.json"
    bad.write_text('{"vehicle_params": {"mass": -1}}')
    r = CliRunner().invoke(main, ["vmm", str(SAMPLE), "--params", str(bad)])
    assert r.exit_code == 2 and "mass" in r.output


# ------------------------------------------------------------------------------------- api
def test_api_outputs_and_split(simulated):
    from uahl.physics.api import split_for_fit, vmm_outputs, vmm_quality

    model = Vmm2(TRUE)
    outs = vmm_outputs(simulated, TRUE, model)
    assert [len(o["beta_vm2"]) for o in outs] == [len(r) for r in simulated]
    np.testing.assert_array_equal(outs[1]["beta_vm2"], model.run(simulated[1].inputs).beta)
    q = vmm_quality(simulated, outs)
    assert q["VMM-2"]["all"]["mae"] < q["VMM-1"]["all"]["mae"]
    train, val, how = split_for_fit(simulated[:1])  # one scenario: 70/30 in time
    assert len(train[0]) == int(0.7 * len(simulated[0])) and "70 %" in how
    np.testing.assert_array_equal(val[0].inputs, simulated[0].inputs[len(train[0]) :])
    train, val, _ = split_for_fit(simulated, ["sim0", "sim1"], ["sim2"])
    assert [r.name for r in train] == ["sim0", "sim1"] and val[0].name == "sim2"
    with pytest.raises(DataError, match="not in the data"):
        split_for_fit(simulated, ["nope"], ["sim2"])


def test_fit_q_by_innovation_likelihood_needs_no_beta(simulated):
    from uahl.physics.noise import fit_q

    onboard = [_rec(r.inputs, None, r.name, target=False) for r in simulated[2:]]
    prior = Vmm2(TRUE).noise
    model = Vmm2(TRUE, prior)
    q, info = fit_q(model, onboard, objective="nll", refine=False)
    assert info["objective"] == "nll" and q[0] > 0 and q[2] > 0
    with pytest.raises(DataError, match="mse"):
        fit_q(model, onboard, objective="mse")
    assert prior.procedure["method"].startswith("prior")
