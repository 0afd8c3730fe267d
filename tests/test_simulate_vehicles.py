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

#: Published kerb-to-kerb turning circles, m (docs/simulate.md, "Vehicle presets").
TURNING_CIRCLE = {"smart_fortwo": 6.95, "vw_golf": 10.9, "mercedes_sprinter": 13.6}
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


@pytest.mark.parametrize("name", list(VEHICLES))
def test_full_lock_gives_the_published_turning_circle(name):
    """Outer front wheel's path at full lock (kinematic, partial Ackermann), plus half a
    tyre width, against the published kerb-to-kerb circle (±8 %)."""
    car = VEHICLES[name].vehicle
    p = car.params
    model = TwoTrackModel(car, 1)
    _, outer = model.wheel_steer(np.array([car.max_steer]))
    # Rear-axle centre radius from the mean steer; the outer front wheel turns around it.
    r_rear = p.wheelbase / math.tan(car.max_steer)
    r_outer = math.hypot(r_rear + p.track_front / 2, p.wheelbase)
    assert float(np.abs(outer[0])) < car.max_steer  # the outer wheel steers less
    assert 2 * (r_outer + 0.1) == pytest.approx(TURNING_CIRCLE[name], rel=0.08)
    # The CoG's full-lock radius gives the kinematic β the slow circles reach.
    beta = math.degrees(math.asin(p.lr / car.min_turning_radius))
    assert beta > 10.0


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
