"""Vehicle presets: published geometry cross-checks, front- vs rear-wheel drive, and the
identification recovering each car's steering ratio and l_r from its simulated driving."""

import math

import numpy as np
import pytest

from uahl.errors import ConfigError
from uahl.physics.identification import IdentificationConfig, identify
from uahl.simulate import VEHICLES, benchmark_config, generate_benchmark, vehicle_preset
from uahl.simulate.config import SimVehicle
from uahl.simulate.vehicle import TwoTrackModel

#: Published kerb-to-kerb turning circles, m (docs/simulate.md, "Vehicle presets"); the
#: Smart's lock is the recorded one instead (its 453 data sheet says 6.95 m).
TURNING_CIRCLE = {"vw_golf": 10.9, "mercedes_sprinter": 13.6}
#: The default selection (v ≥ 2 m/s). Identification takes v_x from the rear axle
#: (uahl.physics.vmm1.rear_axle_speed): with the four-wheel mean, which over-reads v_x in
#: tight slow circles, r_s came out 3–6 % high on 0.5 h of each car (now within 2 %).
IDENT = IdentificationConfig(n_boot=20)


def test_every_preset_is_a_valid_distinct_car():
    assert list(VEHICLES)[0] == "smart_fortwo"
    assert VEHICLES["smart_fortwo"].vehicle == SimVehicle()  # the default stays the Smart
    ratios = {p.vehicle.params.steering_ratio for p in VEHICLES.values()}
    masses = {p.vehicle.params.mass for p in VEHICLES.values()}
    assert len(ratios) == len(masses) == len(VEHICLES)
    assert VEHICLES["vw_golf"].vehicle.driven_axle == "front"
    with pytest.raises(ConfigError, match="tractor"):
        vehicle_preset("tractor")


def _outer_wheel_circle(car) -> float:
    """Outer front wheel's path at full lock around the rear axle's centre of turn (the
    mean steer sets the rear-axle radius), plus half a tyre width, m."""
    p = car.params
    r_rear = p.wheelbase / math.tan(car.max_steer)
    return 2 * (math.hypot(r_rear + p.track_front / 2, p.wheelbase) + 0.1)


@pytest.mark.parametrize("name", list(TURNING_CIRCLE))
def test_full_lock_gives_the_published_turning_circle(name):
    """The Golf's and the Sprinter's locks are solved from their data sheets' circles."""
    car = VEHICLES[name].vehicle
    _, outer = TwoTrackModel(car, 1).wheel_steer(np.array([car.max_steer]))
    assert float(np.abs(outer[0])) < car.max_steer  # the outer wheel steers less
    assert _outer_wheel_circle(car) == pytest.approx(TURNING_CIRCLE[name], rel=1e-9)
    assert car.turning_circle == pytest.approx(TURNING_CIRCLE[name], rel=1e-9)
    assert math.degrees(car.max_steer) == pytest.approx(
        {"vw_golf": 34.2, "mercedes_sprinter": 37.6}[name], abs=0.05)


def test_the_smarts_lock_is_the_recorded_one():
    """ReV-StED's steering wheel stops at ±620° and its |β| at 15.1°: a constant ratio of
    20.5 to a 30.2° road-wheel lock gives both (kinematic full-lock β 14.0°, an 8.9 m
    circle), where the 453's published 6.95 m would need ≈ 42° and β ≈ 21°."""
    car = VEHICLES["smart_fortwo"].vehicle
    p = car.params
    assert math.degrees(car.max_steering_wheel_angle) == pytest.approx(620.0)
    assert math.degrees(car.max_steer) == pytest.approx(30.24, abs=0.01)
    beta_lock = math.degrees(math.asin(p.lr / car.min_turning_radius))
    assert beta_lock == pytest.approx(13.98, abs=0.01) and beta_lock < 15.1
    assert car.turning_circle == pytest.approx(_outer_wheel_circle(car), rel=1e-9)
    assert car.turning_circle == pytest.approx(8.94, abs=0.01)


def test_a_turning_circle_too_small_for_the_wheelbase_is_refused():
    from uahl.simulate.vehicles import lock_for_turning_circle

    with pytest.raises(ConfigError, match="too small"):
        lock_for_turning_circle(2.6, 1.5, 5.0)


@pytest.mark.parametrize("name,driven", [("smart_fortwo", slice(2, 4)),
                                         ("vw_golf", slice(0, 2))])
def test_drive_torque_reaches_the_driven_axle_only(name, driven):
    car = VEHICLES[name].vehicle
    model = TwoTrackModel(car, 1)
    s = model.initial_state(np.array([5.0]))
    for _ in range(500):  # 1 s of full drive torque, straight
        model.step(s, np.zeros(1), np.array([1500.0]), np.zeros(1), np.ones(1), 0.002)
    slip = s.omega[:, 0] * car.params.wheel_radius / s.vx[0] - 1.0
    other = np.setdiff1d(np.arange(4), np.arange(4)[driven])
    # Driven wheels spin faster than the ground; free wheels roll, a little slower (their
    # rolling resistance and spin-up inertia).
    assert np.all(slip[driven] > 5 * np.abs(slip[other]).max())
    assert np.all(slip[other] <= 0) and np.all(slip[other] > -0.005)
    assert s.vx[0] > 5.5


def _identify(name, hours, mix=None, seed=3):
    cfg = benchmark_config("default", name, hours=hours, seed=seed,
                           **({"maneuver_mix": mix} if mix else {}))
    assert cfg.vehicle_name == name and cfg.vehicle == VEHICLES[name].vehicle
    assert cfg.sensors.correvit_position == VEHICLES[name].correvit_position
    truth = cfg.vehicle.params
    start = truth.with_(steering_ratio=1.2 * truth.steering_ratio, lr=0.9 * truth.lr)
    return identify(generate_benchmark(cfg), params=start, config=IDENT).params, truth


@pytest.mark.parametrize("name", ["vw_golf", "mercedes_sprinter"])
def test_identification_recovers_each_cars_parameters_from_a_short_session(name):
    """0.1 h of ISO 4138 circles, slow circles, site roads and track laps: within 10 %."""
    mix = {"constant_radius": 1.0, "slow_circle": 1.0, "site_roads": 1.0, "track": 1.0}
    found, truth = _identify(name, 0.1, mix)
    assert found.steering_ratio == pytest.approx(truth.steering_ratio, rel=0.10)
    assert found.lr == pytest.approx(truth.lr, rel=0.10)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(VEHICLES))
def test_identification_recovers_each_cars_parameters_from_half_an_hour(name):
    """0.5 h of the default mix per car (≈ 40 s each on a loaded core): within 5 %."""
    found, truth = _identify(name, 0.5)
    assert found.steering_ratio == pytest.approx(truth.steering_ratio, rel=0.05)
    assert found.lr == pytest.approx(truth.lr, rel=0.05)
