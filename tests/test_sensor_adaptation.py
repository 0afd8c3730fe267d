"""Online adaptation (uahl.sensor.adaptation): the steady-state fit recovers a known
offset, ratio and understeer from synthetic steady driving; nothing moves it out of its
bounds or invalidates it on straight driving, standstill, reversing or a faulty channel;
its state survives JSON and the sensor folder; VMM-2 in the streaming sensor is retuned
with it; and on a simulated drive a VMM-2 started with 30 % wrong cornering stiffness and
a 3° wrong steering offset comes within 10 % of the correctly parameterised filter's MAE
(``-m slow``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uahl.errors import ConfigError
from uahl.physics.params import VehicleParams
from uahl.physics.vmm2 import Vmm2
from uahl.sensor.adaptation import AdaptationConfig, OnlineAdaptation, retuned
from uahl.signals import DEG, N_INPUTS

SMART = VehicleParams(lr=0.80, steering_ratio=20.5)


def _row(v, yaw, ay, sw, brake=0.0, wheels=None):
    x = [0.0] * N_INPUTS
    x[0], x[1], x[2], x[3], x[4] = v, sw, yaw, ay, brake
    x[5:9] = wheels if wheels is not None else [v] * 4
    return x


def _steady_drive(car: VehicleParams, offset: float, ratio: float, k_us: float,
                  minutes: float, seed: int = 0):
    """Rows of steady driving on a car with the given true offset, ratio, K_us: straights,
    slow turns and turns at speed, 10 s each, left and right, with steering noise."""
    rng = np.random.default_rng(seed)
    rows = []
    legs = [(15.0, 0.0), (6.0, 12.0), (15.0, 15.0), (20.0, 0.0), (5.0, -10.0), (14.0, -12.0)]
    while len(rows) < minutes * 3000:
        for v, radius_inv in legs:
            ay = v * v * radius_inv / 1000.0  # radius_inv in 1/km
            yaw = ay / v
            sw = offset + ratio * (math.atan(car.wheelbase * yaw / v) + k_us * ay)
            for _ in range(500):
                rows.append(_row(v, yaw, ay, sw + rng.normal(0, 1.0 * DEG)))
    return rows


def test_the_fit_recovers_offset_ratio_and_stiffness_factor_of_steady_driving():
    true_k = SMART.understeer_gradient() / 1.25  # the car is 25 % stiffer than the prior
    rows = _steady_drive(SMART, 4.0 * DEG, 21.5, true_k, minutes=8)
    ad = OnlineAdaptation(SMART)
    for x in rows:
        ad.update(x)
    assert ad.offset.value / DEG == pytest.approx(4.0, abs=0.15)
    assert ad.ratio.value == pytest.approx(21.5, rel=0.01)
    assert ad.stiffness_factor == pytest.approx(1.25, rel=0.06)
    assert all(ad.learned().values()) and all(ad.valid().values())
    p = ad.params()
    assert p.cornering_stiffness_rear == pytest.approx(SMART.cornering_stiffness_rear
                                                       * ad.stiffness_factor)
    assert p.steering_ratio == ad.ratio.value and p.steering_offset == ad.offset.value


def test_rate_limits_and_bounds_hold_against_a_far_wrong_car():
    """A car 60 % off the prior's ratio: the estimate stops at the bound, moving at most
    the rate limit per second."""
    cfg = AdaptationConfig()
    rows = _steady_drive(SMART, 0.0, 20.5 * 1.6, SMART.understeer_gradient(), minutes=3)
    ad = OnlineAdaptation(SMART, cfg)
    previous = ad.ratio.value
    for i, x in enumerate(rows):
        ad.update(x)
        assert abs(ad.ratio.value - previous) <= cfg.ratio_rate * 20.5 * cfg.dt + 1e-12
        previous = ad.ratio.value
        if i % 500 == 0:
            assert all(ad.valid().values())
    assert ad.ratio.value == pytest.approx(20.5 * (1 + cfg.ratio_bound))
    assert ad.stiffness.low <= ad.stiffness_factor <= ad.stiffness.high


def _snapshot(ad):
    return (ad.offset.value, ad.ratio.value, ad.stiffness_factor)


@pytest.mark.parametrize("case", ["standstill", "reversing", "nan_channel", "spiky_yaw_rate",
                                  "stuck_steering_flagged", "wheel_fault", "braking"])
def test_nothing_moves_on_standstill_reversing_or_a_faulty_channel(case):
    ad = OnlineAdaptation(SMART)
    rng = np.random.default_rng(1)
    before = _snapshot(ad)
    for k in range(3000):
        bad = False
        if case == "standstill":
            x = _row(0.0, rng.normal(0, 0.5 * DEG), 0.0, 200 * DEG)
        elif case == "reversing":
            x = _row(-2.0, -0.2, 0.0, 300 * DEG)
        elif case == "nan_channel":
            x = _row(10.0, 0.1, 1.0, math.nan)
        elif case == "spiky_yaw_rate":
            x = _row(10.0, 3.0 * (1 if k % 2 else -1), 0.5, 90 * DEG)
        elif case == "stuck_steering_flagged":
            x, bad = _row(10.0, 0.0, 0.0, 400 * DEG), True
        elif case == "wheel_fault":
            x = _row(10.0, 0.0, 0.0, 90 * DEG, wheels=[10.0, 10.0, 10.0, 0.0])
        else:
            x = _row(12.0, 0.0, 0.0, 60 * DEG, brake=40.0)
        ad.update(x, bad=bad)
        assert all(ad.valid().values())
    assert _snapshot(ad) == before
    assert not any(ad.learned().values())


def test_straight_driving_learns_only_the_offset():
    ad = OnlineAdaptation(SMART)
    rng = np.random.default_rng(2)
    for _ in range(6000):  # 2 min straight at 20 m/s, the wheel held at +3°
        ad.update(_row(20.0, rng.normal(0, 0.2 * DEG), rng.normal(0, 0.05), 3.0 * DEG))
    assert ad.offset.value / DEG == pytest.approx(3.0, abs=0.1)
    assert ad.ratio.value == pytest.approx(SMART.steering_ratio, rel=1e-3)
    assert ad.stiffness_factor == pytest.approx(1.0, abs=1e-3)
    assert ad.learned() == {"steering_offset": True, "steering_ratio": False,
                            "stiffness_factor": False}
    assert all(ad.valid().values())


def test_state_round_trips_through_json():
    ad = OnlineAdaptation(SMART)
    for x in _steady_drive(SMART, 2.0 * DEG, 21.0, SMART.understeer_gradient(), minutes=1):
        ad.update(x)
    back = OnlineAdaptation.from_dict(json.loads(json.dumps(ad.to_dict())))
    assert _snapshot(back) == pytest.approx(_snapshot(ad), abs=1e-12)
    assert back.learned() == ad.learned()
    np.testing.assert_allclose(back.theta, ad.theta)
    with pytest.raises(ConfigError, match="not an adaptation state"):
        OnlineAdaptation.from_dict({"format": "x"})


def test_a_neutral_car_keeps_its_stiffness_factor():
    neutral = SMART.with_(cornering_stiffness_front=SMART.cornering_stiffness_rear
                          * SMART.lr / SMART.lf)
    ad = OnlineAdaptation(neutral)
    assert not ad.stiffness_observable
    for x in _steady_drive(neutral, 0.0, 20.5, 0.002, minutes=2):
        ad.update(x)
    assert ad.stiffness_factor == 1.0 and not ad.learned()["stiffness_factor"]


def test_retuned_vmm2_keeps_its_state_and_uses_the_new_parameters():
    model = Vmm2(SMART)
    stream = model.stream()
    x = _row(10.0, 0.2, 2.0, 60 * DEG)
    for _ in range(20):
        stream.update(x)
    new = retuned(stream, SMART.with_(steering_offset=5 * DEG), model)
    assert (new.s1, new.p11, new.started) == (stream.s1, stream.p11, True)
    reference = Vmm2(SMART.with_(steering_offset=5 * DEG)).stream()
    for name in ("s1", "s2", "p11", "p12", "p22", "started", "nis_mean"):
        setattr(reference, name, getattr(stream, name))
    assert new.update(x) == reference.update(x)



def test_the_streaming_sensor_retunes_vmm2_and_keeps_the_state_per_car(tmp_path):
    """adapt=True: VMM-2 follows the adaptation once a second; the state goes to
    adaptation/VEHICLE.json and a sensor built on a bundle holding it starts from it;
    without adapt the sensor is unchanged."""
    from helpers.sensor import make_bundle
    from uahl.sensor.adaptation import adaptation_for
    from uahl.sensor.stream import VirtualSensor

    bundle = make_bundle()
    rows = _steady_drive(SMART, 3.0 * DEG, 20.5, bundle.params.understeer_gradient(),
                         minutes=1)
    rare = {"ml_every": 10**6}  # the ML model runs once: VMM-2 is what this is about
    plain = VirtualSensor(bundle, **rare)
    adapted = VirtualSensor(bundle, adapt=True, vehicle="test_car", **rare)
    assert plain.adaptation is None
    for k, x in enumerate(rows):
        a, b = plain.step(x, t=k * 0.02), adapted.step(x, t=k * 0.02)
    assert adapted.adaptation.offset.value / DEG == pytest.approx(3.0, abs=0.3)
    assert adapted._vmm2._offset == pytest.approx(adapted.adaptation.params().steering_offset,
                                                  abs=0.2 * DEG / 50 * 50)
    assert plain._vmm2._offset == bundle.params.steering_offset
    assert a.components["beta_vm2"] != b.components["beta_vm2"]
    adapted.save_adaptation(tmp_path)
    saved = json.loads((tmp_path / "adaptation" / "test_car.json").read_text())
    assert saved["valid"] == {"steering_offset": True, "steering_ratio": True,
                              "stiffness_factor": True}
    bundle.adaptation = {"test_car": saved}
    again = adaptation_for(bundle, "test_car")
    assert _snapshot(again) == pytest.approx(_snapshot(adapted.adaptation), abs=1e-12)
    fresh = adaptation_for(bundle, "another_car")
    assert fresh.offset.value == bundle.params.steering_offset
    restarted = VirtualSensor(bundle, adapt=True, vehicle="test_car", **rare)
    assert restarted._vmm2._offset == pytest.approx(adapted.adaptation.offset.value)


@pytest.mark.slow
def test_a_wrong_vmm2_comes_within_10_percent_of_the_correct_one_on_a_simulated_drive():
    """0.5 h of the Smart's default mix (seed 4): three quarters of its scenarios as a
    drive (one shuffled order), the rest to score. VMM-2 with C × 0.7 and the offset + 3°
    adapts along the drive; after every minute it is frozen and scored. Measured (see
    docs/physics.md, "Online adaptation"): within 10 % after 5 min in this order (8 and 15
    in two others), 0.99 × the correct MAE at the end; always valid and inside bounds."""
    from uahl.physics.identification import IdentificationConfig, identify
    from uahl.simulate import VEHICLES, benchmark_config, generate_benchmark

    recs = generate_benchmark(benchmark_config("default", "smart_fortwo", hours=0.5, seed=4),
                              workers=2)
    pieces = [r.scenario(sc.scenario_id) for r in recs for sc in r.scenarios]
    order = np.random.default_rng(2).permutation(len(pieces))
    held = set(order[::4].tolist())
    drive = [pieces[i] for i in order if i not in held]
    evaluation = [pieces[i] for i in sorted(held)]
    true = VEHICLES["smart_fortwo"].vehicle.params
    onboard = identify(recs, true, IdentificationConfig(n_boot=10)).params
    correct = true.with_(steering_ratio=onboard.steering_ratio,
                         steering_offset=onboard.steering_offset)
    wrong = correct.with_(cornering_stiffness_front=0.7 * correct.cornering_stiffness_front,
                          cornering_stiffness_rear=0.7 * correct.cornering_stiffness_rear,
                          steering_offset=correct.steering_offset + 3.0 * DEG)

    def mae(params):
        outs = Vmm2(params).run_batch([p.inputs for p in evaluation])
        return np.nanmean(np.concatenate([np.abs(o.beta - p.target)
                                          for o, p in zip(outs, evaluation, strict=True)]))

    target = mae(correct)
    assert mae(wrong) > 1.15 * target  # the wrong filter is clearly wrong
    ad = OnlineAdaptation(wrong)
    ratios, n = [], 0
    for piece in drive:
        for row in piece.inputs.tolist():
            ad.update(row)
            n += 1
            if n % 3000 == 0:
                ratios.append(mae(ad.params()) / target)
                assert all(ad.valid().values())
    first = next(i + 1 for i, r in enumerate(ratios) if r <= 1.1)
    assert first <= 10
    assert ratios[-1] <= 1.05
    assert 1.1 < ad.stiffness_factor < 1.6  # towards the true 1 / 0.7 = 1.43
    assert abs(ad.offset.value - correct.steering_offset) < 1.0 * DEG
