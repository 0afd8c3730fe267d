"""Real-world model mismatch in the simulator: tyre state, payload, road slope (issue 3 follow-up).

Each effect is pinned against its closed-form prediction; the draws per session / scenario
against their configured distribution; the nominal variation against the nominal vehicle.
"""

import math

import numpy as np
import pytest

from uahl.simulate.benchmark import plan_scenarios, session_groups
from uahl.simulate.config import (
    DEG,
    BenchmarkConfig,
    G,
    SimVehicle,
    VariationParams,
    VehicleVariation,
)
from uahl.simulate.vehicle import TwoTrackModel

VEH = SimVehicle()
P = VEH.params


def _cruise(speeds, steer, variations, seconds=10.0, dt=0.002, yaw_hold=False):
    """Constant speed (P control); constant steering, or (``yaw_hold``) a PI steering
    controller that holds the yaw rate at zero (straight driving on a banked road)."""
    speeds = np.asarray(speeds, float)
    n = len(speeds)
    model = TwoTrackModel(VEH, n, variations)
    s = model.initial_state(speeds)
    mu, zeros = np.ones(n), np.zeros(n)
    theta = np.broadcast_to(np.asarray(steer, float), (n,)).copy()
    integral = np.zeros(n)
    for _ in range(int(seconds / dt)):
        resist = model.drag * s.vx**2 + VEH.tyre.rolling_resistance * model.m * G
        torque = np.maximum(0.0, 3000.0 * (speeds - s.vx) + resist) * P.wheel_radius
        if yaw_hold:
            integral += s.r * dt
            theta = -(2.0 * s.r + 20.0 * integral) * P.steering_ratio
        out = model.step(s, theta, torque, zeros, mu, dt)
    return model, s, out


def test_nominal_variation_is_the_nominal_vehicle():
    n = 3
    a = TwoTrackModel(VEH, n)
    b = TwoTrackModel(VEH, n, [VehicleVariation()] * n)
    assert b.m == P.mass and b.iz == P.yaw_inertia and b.lr == P.lr and b.slope_x is None
    np.testing.assert_array_equal(a.c_alpha0, b.c_alpha0)
    # Arrays of the varied model with zero variation equal the scalars of the nominal one.
    c = TwoTrackModel(VEH, n, [VehicleVariation(stiffness_factor_front=1.0 + 2.0**-52)] * n)
    np.testing.assert_allclose(c.fz_static, np.broadcast_to(a.fz_static, (4, n)), rtol=1e-15)
    np.testing.assert_allclose(c.xw, np.broadcast_to(a.xw, (4, n)), rtol=1e-15)
    _, s1, _ = _cruise([10.0, 15.0, 20.0], 20 * DEG, None, seconds=2.0)
    _, s2, _ = _cruise([10.0, 15.0, 20.0], 20 * DEG, [VehicleVariation()] * 3, seconds=2.0)
    np.testing.assert_array_equal(s1.r, s2.r)
    np.testing.assert_array_equal(s1.vy, s2.vy)
    # The config's nominal preset draws exactly that for every scenario.
    cfg = BenchmarkConfig.preset("small", variation=VariationParams.nominal())
    assert all(sp.variation == VehicleVariation() for sp in plan_scenarios(cfg))


def test_stiffness_factors_change_the_understeer_gradient_by_the_predicted_amount():
    speeds = np.array([8.0, 11.0, 14.0, 17.0, 20.0] * 2)
    kf, kr = 0.85, 1.10
    var = [VehicleVariation()] * 5 + [VehicleVariation(stiffness_factor_front=kf,
                                                       stiffness_factor_rear=kr)] * 5
    _, s, _ = _cruise(speeds, 10 * DEG, var)
    delta = 10 * DEG / P.steering_ratio
    a_y = s.vx * s.r
    assert np.abs(a_y).max() < 1.3  # linear range
    y = delta - P.wheelbase * s.r / s.vx
    k_nom = np.polyfit(a_y[:5], y[:5], 1)[0]
    k_var = np.polyfit(a_y[5:], y[5:], 1)[0]
    cf, cr = P.cornering_stiffness_front, P.cornering_stiffness_rear
    predicted = P.mass / P.wheelbase * (P.lr / cf * (1 / kf - 1) - P.lf / cr * (1 / kr - 1))
    assert predicted == pytest.approx(0.1004 * DEG, rel=1e-3)  # +0.10 °/(m/s²): doubled
    assert k_var - k_nom == pytest.approx(predicted, rel=0.1)
    # β of the linear model with the varied rear axle: β = l_r r/v − m l_f a_y /(l k_r C_r).
    beta_lin = P.lr * s.r[5:] / s.vx[5:] - P.mass * P.lf * a_y[5:] / (P.wheelbase * kr * cr)
    assert np.abs(s.beta[5:] - beta_lin).max() < 0.05 * DEG


def test_payload_moves_the_cog_and_adds_mass_and_inertia():
    mp, xp = 100.0, -0.4
    model = TwoTrackModel(VEH, 1, [VehicleVariation(payload_mass=mp, payload_x=xp)])
    m = P.mass + mp
    dx = mp * xp / m
    assert model.m[0] == pytest.approx(1050.0)
    assert model.lr[0] == pytest.approx(P.lr + dx) and model.lf[0] == pytest.approx(P.lf - dx)
    assert model.lr[0] == pytest.approx(0.80 - 0.038095, abs=1e-5)
    assert model.iz[0] == pytest.approx(P.yaw_inertia + P.mass * dx**2 + mp * (xp - dx) ** 2)
    assert model.fz_static.sum() == pytest.approx(m * G)
    # Moment balance about the new CoG.
    fz = model.fz_static[:, 0]
    assert (fz[0] + fz[1]) * model.lf[0] == pytest.approx((fz[2] + fz[3]) * model.lr[0])
    # The tyres' rated load (load sensitivity) stays that of the nominal car.
    assert model.fz_rated.sum() == pytest.approx(P.mass * G)
    # At walking pace β tends to the kinematic value of the *loaded* car, l_r' δ / l.
    _, s, _ = _cruise([1.5], 200 * DEG, [VehicleVariation(payload_mass=mp, payload_x=xp)],
                      seconds=6.0)
    delta = 200 * DEG / P.steering_ratio
    beta_kin = math.atan(model.lr[0] / P.wheelbase * math.tan(delta))
    assert s.beta[0] == pytest.approx(beta_kin, abs=0.3 * DEG)
    assert abs(s.beta[0] - beta_kin) < abs(s.beta[0] - math.atan(P.lr / P.wheelbase *
                                                                 math.tan(delta)))


def test_banked_road_straight_driving_needs_side_force_and_the_accelerometer_sees_it():
    # Heading 0, downhill towards −y (χ = −90°): the right side is down, bank = +atan(s).
    slope = 0.03
    var = [VehicleVariation(road_slope=slope, road_slope_direction=-math.pi / 2)] * 2
    model, s, out = _cruise([15.0, 25.0], 0.0, var, seconds=8.0, yaw_hold=True)
    bank = model.bank(s.psi)
    assert bank == pytest.approx(np.full(2, math.atan(slope)), abs=2e-4)
    assert np.abs(s.r).max() < 1e-4  # held straight
    g_bank = G * math.sin(math.atan(slope))
    assert np.abs(out.ay).max() < 1e-3  # no kinematic lateral acceleration ...
    assert out.ay_specific == pytest.approx(np.full(2, g_bank), rel=1e-3)  # ... but tyre force
    # The rear axle carries m g sin(bank) l_f / l: β = −F_yr / C_r (linear range).
    beta_pred = -P.mass * g_bank * P.lf / (P.wheelbase * P.cornering_stiffness_rear)
    assert s.beta == pytest.approx(np.full(2, beta_pred), rel=0.05)
    # The body rolls by the roll gradient times the side force per mass (tyre forces).
    assert s.roll == pytest.approx(np.full(2, VEH.roll_gradient * g_bank), rel=0.05)


def test_road_gravity_components_follow_the_heading():
    var = [VehicleVariation(road_slope=0.02, road_slope_direction=0.3)] * 4
    model = TwoTrackModel(VEH, 4, var)
    psi = np.array([0.3, 0.3 + math.pi, 0.3 + math.pi / 2, 0.3 - math.pi / 2])
    gx, gy = model.gravity(psi)
    g_s = G * math.sin(math.atan(0.02))
    np.testing.assert_allclose(gx, [g_s, -g_s, 0.0, 0.0], atol=1e-12)  # downhill ahead: +
    np.testing.assert_allclose(gy, [0.0, 0.0, -g_s, g_s], atol=1e-12)  # downhill to the right
    np.testing.assert_allclose(model.bank(psi), [0.0, 0.0, math.asin(g_s / G),
                                                 -math.asin(g_s / G)], atol=1e-12)


def test_session_and_scenario_draws_have_the_configured_spread_and_are_deterministic():
    cfg = BenchmarkConfig.preset("default", hours=2.0, scenarios_per_recording=2)
    vp = cfg.variation
    specs = plan_scenarios(cfg)
    assert plan_scenarios(cfg) == specs  # deterministic for a seed
    other = plan_scenarios(BenchmarkConfig.preset("default", hours=2.0, seed=1,
                                                  scenarios_per_recording=2))
    assert other[0].variation != specs[0].variation
    sessions = session_groups(specs, cfg)
    front_sessions, log_dev = [], []
    for _, members in sessions:
        v = [sp.variation for sp in members]
        assert len({(x.payload_mass, x.payload_x) for x in v}) == 1  # one load per session
        lf = np.log([x.stiffness_factor_front for x in v])
        front_sessions.append(np.exp(lf.mean()))
        if len(v) == 2:
            log_dev.append((lf[0] - lf[1]) / math.sqrt(2))  # σ of one scenario's drift
    front_sessions = np.array(front_sessions)
    assert len(front_sessions) > 40
    # U(1 ± 0.12): σ = 0.12/√3 = 0.069, plus the averaged drift 0.04/√2.
    assert np.std(front_sessions) == pytest.approx(math.hypot(0.12 / math.sqrt(3), 0.028),
                                                   rel=0.3)
    assert np.std(log_dev) == pytest.approx(vp.stiffness_scenario_sigma, rel=0.3)
    all_v = [sp.variation for sp in specs]
    slopes = np.array([x.road_slope for x in all_v])
    assert 0 <= slopes.min() and slopes.max() <= 0.02 and slopes.mean() == pytest.approx(
        0.01, rel=0.2)
    masses = np.array([x.payload_mass for x in all_v])
    assert 0 <= masses.min() and masses.max() <= 120.0
    front = np.array([x.stiffness_factor_front for x in all_v])
    rear = np.array([x.stiffness_factor_rear for x in all_v])
    assert abs(np.corrcoef(front, rear)[0, 1]) < 0.3  # independent axles
    # The variation has its own seed stream: the plan itself does not change.
    flat = plan_scenarios(BenchmarkConfig.preset("default", hours=2.0, scenarios_per_recording=2,
                                                 variation=VariationParams.nominal()))
    assert [(a.scenario_id, a.friction, a.seed) for a in flat] == [
        (a.scenario_id, a.friction, a.seed) for a in specs]


def test_variation_params_validate():
    with pytest.raises(ValueError, match="stiffness_session_range"):
        VariationParams(stiffness_session_range=0.7)
    with pytest.raises(ValueError, match="payload_mass_range"):
        VariationParams(payload_mass_range=(100.0, 0.0))
    with pytest.raises(ValueError, match="road_slope"):
        VehicleVariation(road_slope=-0.01)


def test_rear_steer_offset_makes_the_car_crab_by_that_angle():
    offset = 0.15 * DEG
    var = [VehicleVariation(rear_steer_offset=offset)] * 2
    _, s, _ = _cruise([10.0, 25.0], 0.0, var, seconds=6.0, yaw_hold=True)
    assert np.abs(s.r).max() < 1e-4
    assert s.beta == pytest.approx(np.full(2, offset), rel=0.02)  # rear axle free of force


def test_accelerometer_reads_g_sin_roll_plus_bank_on_a_sloped_circle():
    """Full pipeline (driver, integrator, CAN sensor): on a 6 % plane the bank changes with
    the heading around a constant-radius circle; the sensor follows a_y + g sin(φ + bank)."""
    from dataclasses import replace

    from uahl.signals import IDX
    from uahl.simulate.benchmark import simulate_scenarios

    cfg = BenchmarkConfig.preset("small")
    spec = next(s for s in plan_scenarios(cfg) if s.maneuver in ("constant_radius",
                                                                   "figure_eight"))
    spec = replace(spec, duration=20.0, variation=VehicleVariation(
        road_slope=0.06, road_slope_direction=0.5))
    sim = simulate_scenarios([spec], cfg)[0]
    ay, roll, bank = (sim.truth[f"sim_{k}"] for k in ("lat_acc_cog", "roll", "bank"))
    assert bank.min() < -0.02 and bank.max() > 0.02  # goes round: both signs of the bank
    assert np.abs(bank).max() <= math.atan(0.06) + 1e-9
    meas = sim.inputs[:, IDX["lateral_acceleration"]]
    inner = slice(100, None)  # after the initial transient
    x = np.column_stack([ay + G * np.sin(roll), G * np.sin(bank), np.ones_like(ay)])[inner]
    coef, *_ = np.linalg.lstsq(x, meas[inner], rcond=None)
    assert coef[1] == pytest.approx(1.0, abs=0.1)  # the bank's gravity term, fully
    with_bank = meas[inner] - x @ coef
    without = meas[inner] - x[:, [0, 2]] @ np.linalg.lstsq(x[:, [0, 2]], meas[inner],
                                                           rcond=None)[0]
    assert np.std(with_bank) < 0.6 * np.std(without)


def test_manifest_records_every_scenarios_drawn_variation(tmp_path):
    import json

    from uahl.simulate.benchmark import generate_benchmark_full, write_benchmark

    cfg = BenchmarkConfig.preset("small", hours=0.01, scenarios_per_recording=2)
    bench = generate_benchmark_full(cfg)
    write_benchmark(bench, tmp_path)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    info = manifest["simulator"]["scenario_info"]
    saved = manifest["simulator"]["config"]["variation"]
    assert VariationParams(**{k: tuple(v) if isinstance(v, list) else v
                              for k, v in saved.items()}) == cfg.variation
    for spec in bench.specs:
        assert VehicleVariation(**info[spec.scenario_id]["vehicle_variation"]) == spec.variation
    for entry in manifest["recordings"]:
        loads = {tuple(info[sc["scenario_id"]]["vehicle_variation"][k]
                       for k in ("payload_mass", "payload_x", "rear_steer_offset"))
                 for sc in entry["scenarios"]}
        assert len(loads) == 1  # one session: one payload, one rear tyre set
    # Recording names follow the same session grouping as the draws.
    assert [r.name for r in bench.recordings] == [n for n, _ in session_groups(bench.specs, cfg)]


def test_esc_brakes_against_a_slow_rear_drift_the_yaw_criterion_misses():
    """Wet power oversteer at the yaw limit (the spun racer scenarios): yaw rate within the
    dead band of its reference, but the rear axle slides at 10°."""
    from uahl.simulate.runner import ESC_MAX_TORQUE, ESC_REAR_SLIP, ESC_SLIP_GAIN, stability_control

    model = TwoTrackModel(VEH, 3)
    s = model.initial_state(np.full(3, 12.7))
    r = -0.45  # right turn at the 0.85 μ g / v limit of μ = 0.65
    slip = np.array([10.0, -10.0, 3.0]) * DEG  # rear sliding left, mirrored, gripping
    s.r = np.array([r, -r, r])
    s.vy = s.vx * np.tan(slip) + P.lr * s.r  # rear lateral velocity v_x tan(slip)
    theta = np.array([-1.0, 1.0, -1.0]) * 0.45 * (P.wheelbase / 12.7) * P.steering_ratio * 1.3
    torque, active = stability_control(s, theta, np.full(3, 0.65), model, np.zeros((4, 3)))
    v = s.vx
    r_ref = np.clip(v * theta / P.steering_ratio / (P.wheelbase + P.understeer_gradient() * v**2),
                    -0.85 * 0.65 * G / v, 0.85 * 0.65 * G / v)
    assert np.all(np.abs(s.r) - np.abs(r_ref) < 0.07)  # inside the yaw-rate dead band
    assert active.tolist() == [True, True, False]
    expected = min(ESC_SLIP_GAIN * (10 * DEG - ESC_REAR_SLIP), ESC_MAX_TORQUE)
    rear_slip = np.abs(np.arctan((s.vy - P.lr * s.r) / s.vx))
    assert rear_slip[:2] == pytest.approx([10 * DEG] * 2, rel=1e-9)
    assert torque[0, 0] == pytest.approx(expected) and torque[1, 0] == 0.0  # FL: moment +z
    assert torque[1, 1] == pytest.approx(expected) and torque[0, 1] == 0.0  # mirrored: FR
    assert torque[:, 2].tolist() == [0.0] * 4
