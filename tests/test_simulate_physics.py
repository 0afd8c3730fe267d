"""Simulator physics against theory: tyres, steady-state cornering, symmetry, kinematics."""

import math

import numpy as np
import pytest

from uahl.simulate.config import DEG, G, SimVehicle, TyreParams
from uahl.simulate.tyres import combined_forces, magic_formula, relax
from uahl.simulate.vehicle import TwoTrackModel

VEH = SimVehicle()
P = VEH.params


def _cruise(speeds, steer, mu=1.0, seconds=12.0, dt=0.002, vehicle=VEH):
    """Constant steering-wheel angle at constant speed (P speed control); final state."""
    speeds = np.asarray(speeds, float)
    steer = np.broadcast_to(np.asarray(steer, float), speeds.shape)
    model = TwoTrackModel(vehicle, len(speeds))
    s = model.initial_state(speeds)
    mu = np.full(len(speeds), mu)
    zeros = np.zeros(len(speeds))
    for _ in range(int(seconds / dt)):
        resist = model.drag * s.vx**2 + VEH.tyre.rolling_resistance * P.mass * G
        torque = np.maximum(0.0, 3000.0 * (speeds - s.vx) + resist) * P.wheel_radius
        out = model.step(s, steer, torque, zeros, mu, dt)
    return s, out


def test_magic_formula_slope_is_the_cornering_stiffness_and_peak_is_mu_fz():
    tyre = TyreParams()
    fz, c_alpha = np.array(2000.0), np.array(30_000.0)
    eps = 1e-6
    slope = magic_formula(np.array(eps), c_alpha, 1.0 * fz, tyre.c_lat, tyre.e_lat) / eps
    assert slope == pytest.approx(30_000.0, rel=1e-6)
    alpha = np.linspace(0, 0.5, 5001)
    f = magic_formula(alpha, c_alpha, 0.7 * fz, tyre.c_lat, tyre.e_lat)
    assert f.max() == pytest.approx(0.7 * 2000.0, rel=1e-4)
    peak_deg = np.rad2deg(alpha[np.argmax(f)])
    assert 5.0 < peak_deg < 12.0  # passenger-car tyre
    # Odd function.
    assert magic_formula(-alpha, c_alpha, fz, 1.4, -0.6) == pytest.approx(
        -magic_formula(alpha, c_alpha, fz, 1.4, -0.6))


def test_combined_slip_reduces_side_force_and_respects_friction_circle():
    tyre = TyreParams()
    alpha = np.full(7, 4 * DEG)
    kappa = np.array([0.0, 0.02, 0.05, 0.1, 0.2, -0.1, -1.0])
    fz = np.full(7, 2500.0)
    fx, fy, peak = combined_forces(alpha, kappa, fz, np.ones(7), np.full(7, 27_500.0),
                                   np.full(7, 2500.0), tyre)
    assert np.all(np.diff(fy[:5]) < 0)  # more traction slip -> less side force
    assert fy[5] == pytest.approx(fy[3], rel=1e-9)  # braking and traction alike
    assert np.all(np.hypot(fx, fy) <= peak * (1 + 1e-12))
    assert np.sign(fx[1:5]).tolist() == [1, 1, 1, 1] and fx[6] < 0


def test_relaxation_is_exact_first_order_lag():
    a = relax(np.zeros(3), np.ones(3), np.array([10.0, 20.0, 0.0]), 0.002, 0.4)
    assert a == pytest.approx([1 - math.exp(-0.05), 1 - math.exp(-0.1), 0.0])


def test_steady_state_yaw_gain_and_understeer_gradient_match_linear_theory():
    speeds = np.array([8.0, 11.0, 14.0, 17.0, 20.0])
    steer = 10 * DEG  # a_y stays below ~1.2 m/s²: the linear range
    s, out = _cruise(speeds, steer)
    delta = steer / P.steering_ratio
    k_us = P.understeer_gradient()
    r_lin = s.vx * delta / (P.wheelbase + k_us * s.vx**2)
    assert np.abs(s.vx * s.r).max() < 1.2
    assert s.r == pytest.approx(r_lin, rel=0.02)
    # Understeer gradient from the simulated steady states: δ = (l + K v²) r / v.
    a_y = s.vx * s.r
    k_fit = np.polyfit(a_y, delta - P.wheelbase * s.r / s.vx, 1)[0]
    assert k_fit == pytest.approx(k_us, rel=0.15)
    # Sideslip of the linear model: β = l_r r / v − m l_f a_y / (l C_r).
    beta_lin = P.lr * s.r / s.vx - P.mass * P.lf * a_y / (
        P.wheelbase * P.cornering_stiffness_rear)
    assert s.beta == pytest.approx(beta_lin, abs=0.05 * DEG)


@pytest.mark.parametrize("mu", [1.0, 0.65])
def test_lateral_acceleration_saturates_at_mu_g(mu):
    steer = np.linspace(30, 200, 12) * DEG
    s, out = _cruise(np.full(12, 15.0), steer, mu=mu, seconds=8.0)
    ay = np.abs(out.ay)
    assert np.isfinite(ay).all()
    # An understeering car with lateral load transfer and load-sensitive μ saturates a
    # little below μ g (the front axle's effective μ drops); never above it.
    assert 0.8 * mu * G < ay.max() <= 1.0 * mu * G
    # Saturation: the last steering increments add (almost) nothing.
    assert ay[-1] - ay[-4] < 0.05 * mu * G


def test_left_right_symmetry():
    steer = np.array([40 * DEG, -40 * DEG, 150 * DEG, -150 * DEG])
    s, out = _cruise(np.full(4, 15.0), steer, seconds=5.0)
    for a, b in ((0, 1), (2, 3)):
        assert s.r[a] == pytest.approx(-s.r[b], rel=1e-9, abs=1e-12)
        assert s.vy[a] == pytest.approx(-s.vy[b], rel=1e-9, abs=1e-12)
        assert s.y[a] == pytest.approx(-s.y[b], rel=1e-9, abs=1e-9)
        assert s.omega[0, a] == pytest.approx(s.omega[1, b], rel=1e-9)
        assert s.omega[2, a] == pytest.approx(s.omega[3, b], rel=1e-9)
        assert s.roll[a] == pytest.approx(-s.roll[b], rel=1e-9, abs=1e-12)


def test_low_speed_sideslip_tends_to_kinematic_value():
    steer = np.array([100, 300, 450] * 3) * DEG
    speed = np.repeat([1.5, 3.0, 5.0], 3)
    s, _ = _cruise(speed, steer, seconds=10.0)
    delta = steer / P.steering_ratio
    beta_kin = np.arctan(P.lr / P.wheelbase * np.tan(delta))
    err = np.abs(s.beta - beta_kin).reshape(3, 3)
    # At walking pace within 0.3° (the rest: two-track steer geometry at 22° road-wheel
    # angle), and the error shrinks with the speed for every steering angle.
    assert err[0].max() < 0.3 * DEG
    assert np.all(err[0] < err[1]) and np.all(err[1] < err[2])
    assert np.all(s.beta > 0)


def test_roll_and_load_transfer_follow_the_roll_gradient():
    s, out = _cruise(np.array([15.0]), np.array([60 * DEG]), seconds=8.0)
    ay = out.ay[0]
    assert s.roll[0] > 0  # rolls to the right (positive) in a left turn
    assert s.roll[0] == pytest.approx(VEH.roll_gradient * ay, rel=0.1)
    assert out.fz[:, 0].sum() == pytest.approx(P.mass * G, rel=1e-3)
    assert out.fz[1, 0] > out.fz[0, 0] and out.fz[3, 0] > out.fz[2, 0]  # outer wheels


def test_traction_slip_on_driven_rear_wheels_and_braking_slip_everywhere():
    model = TwoTrackModel(VEH, 2)
    s = model.initial_state(np.array([15.0, 15.0]))
    zero, one = np.zeros(2), np.ones(2)
    for _ in range(500):
        out = model.step(s, zero, np.array([800.0, 0.0]), np.array([0.0, 40.0]), one, 0.002)
    slip = s.omega * P.wheel_radius / s.vx - 1
    assert slip[2, 0] > 0.005 and slip[3, 0] > 0.005  # driven rear wheels spin faster
    assert abs(slip[0, 0]) < 0.002  # free front wheels roll
    assert np.all(slip[:, 1] < -0.005)  # all wheels brake
    assert out.ax[0] > 2.0 and out.ax[1] < -3.0


def test_vectorised_speed_profile_equals_the_sequential_passes():
    from uahl.simulate.maneuvers import DS, limit_acceleration

    rng = np.random.default_rng(1)
    v = rng.uniform(3, 30, 2000)
    ref = v.copy()
    for i in range(len(ref) - 2, -1, -1):  # braking pass
        ref[i] = min(ref[i], math.sqrt(ref[i + 1] ** 2 + 2 * 4.0 * DS))
    for i in range(1, len(ref)):  # acceleration pass
        ref[i] = min(ref[i], math.sqrt(ref[i - 1] ** 2 + 2 * 2.0 * DS))
    np.testing.assert_allclose(limit_acceleration(v, 2.0, 4.0), ref, rtol=1e-12, atol=1e-12)
