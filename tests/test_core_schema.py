"""Shared core: channel schema, Recording, VehicleParams, manifest, atomic writes."""

import json
import math

import numpy as np
import pytest

from uahl import signals
from uahl.atomic import atomic_path
from uahl.data.manifest import (
    DatasetManifest,
    RecordingEntry,
    read_manifest,
    write_manifest,
)
from uahl.data.recording import Recording, Scenario
from uahl.errors import DataError
from uahl.physics.params import VehicleParams


def test_input_order_is_spec_eq15():
    assert signals.INPUT_KEYS == (
        "speedometer",
        "steering_wheel_angle",
        "yaw_rate",
        "lateral_acceleration",
        "brake_pressure",
        "wheel_speed_fl",
        "wheel_speed_fr",
        "wheel_speed_rl",
        "wheel_speed_rr",
    )
    assert signals.N_INPUTS == 9
    assert signals.TARGET.key not in signals.INPUT_KEYS
    assert [signals.IDX[k] for k in signals.INPUT_KEYS] == list(range(9))


def test_unit_conversions_and_lat_acc_sign():
    assert signals.SPEEDOMETER.file_to_si(36.0) == pytest.approx(10.0)
    assert signals.YAW_RATE.file_to_si(180.0) == pytest.approx(math.pi)
    assert signals.SIDESLIP.file_to_si(-9.5) == pytest.approx(math.radians(-9.5))
    # ReV-StED LatAcc_obd is negative in a left turn; ISO positive.
    assert signals.LATERAL_ACCELERATION.file_to_si(-3.0) == 3.0
    for ch in signals.ALL_CHANNELS:
        assert ch.si_to_file(ch.file_to_si(12.345)) == pytest.approx(12.345)


def test_both_revsted_namings_are_known():
    assert signals.YAW_RATE.revsted_names == ("Yawrate_obd", "yaw_rate")
    assert signals.SIDESLIP.file_name == "Correvit_vehiclesideslip_angle_COG"
    assert "Correvit_slip_angle_COG_corrvittiltcorrected" in signals.SIDESLIP.revsted_names
    with pytest.raises(KeyError, match="unknown channel"):
        signals.channel("speed")


def _recording(n=100, with_target=True):
    rng = np.random.default_rng(0)
    return Recording(
        name="r",
        time=np.arange(n) / 50.0,
        inputs=rng.normal(size=(n, 9)),
        target=rng.normal(size=n) if with_target else None,
        scenarios=(Scenario("a", 0, 40, maneuver="slalom"), Scenario("b", 40, n)),
    )


def test_recording_views_and_slices():
    rec = _recording()
    assert len(rec) == 100 and rec.sample_rate == pytest.approx(50.0)
    yaw = rec.channel("yaw_rate")
    assert np.shares_memory(yaw, rec.inputs)
    sub = rec.slice(30, 60)
    assert [(s.scenario_id, s.start, s.stop) for s in sub.scenarios] == [
        ("a", 0, 10),
        ("b", 10, 30),
    ]
    assert np.shares_memory(sub.inputs, rec.inputs)
    b = rec.scenario("b")
    np.testing.assert_array_equal(b.target, rec.target[40:])


def test_recording_rejects_bad_shapes_and_overlaps():
    with pytest.raises(DataError, match="inputs must have shape"):
        Recording(name="x", time=np.zeros(5), inputs=np.zeros((5, 8)))
    with pytest.raises(DataError, match="overlaps"):
        Recording(
            name="x",
            time=np.arange(10.0),
            inputs=np.zeros((10, 9)),
            scenarios=(Scenario("a", 0, 6), Scenario("b", 5, 10)),
        )
    with pytest.raises(DataError, match="start < stop"):
        Scenario("a", 5, 5)


def test_recording_frame_round_trip():
    rec = _recording()
    back = Recording.from_frame(rec.to_frame(), name="r", scenarios=rec.scenarios)
    np.testing.assert_array_equal(back.inputs, rec.inputs)
    np.testing.assert_array_equal(back.target, rec.target)
    no_target = Recording.from_frame(_recording(with_target=False).to_frame(), name="n")
    assert no_target.target is None and not no_target.has_target


def test_vehicle_params_defaults_and_json(tmp_path):
    p = VehicleParams()
    assert p.lf == pytest.approx(1.123)
    # Understeer: K_us > 0 with the default stiffnesses (vehicle-facts: ~0.1 deg/(m/s^2)).
    assert 0.0 < math.degrees(p.understeer_gradient()) < 0.3
    path = tmp_path / "p.json"
    p.with_(steering_ratio=19.0).save(path)
    assert VehicleParams.load(path).steering_ratio == 19.0
    with pytest.raises(ValueError, match="lr"):
        VehicleParams(lr=2.0)
    with pytest.raises(ValueError, match=r"mass must be a finite number in \(0, inf\)"):
        VehicleParams(mass=-1.0)
    path.write_text(json.dumps({"vehicle_params": {"mas": 1.0}}))
    with pytest.raises(ValueError, match=r"unknown VehicleParams key\(s\) \[.mas.\]"):
        VehicleParams.load(path)


def test_manifest_round_trip_and_errors(tmp_path):
    m = DatasetManifest(
        recordings=[
            RecordingEntry("rec_000.csv", [Scenario("s0", 0, 500, "step_steer", "D1", 1.0)])
        ],
        seed=7,
        vehicle=VehicleParams().to_dict(),
    )
    write_manifest(tmp_path, m)
    back = read_manifest(tmp_path)
    assert back.recordings[0].scenarios[0] == m.recordings[0].scenarios[0]
    assert back.seed == 7 and back.vehicle["mass"] == 950.0
    (tmp_path / "manifest.json").write_text('{"format": "other"}')
    with pytest.raises(DataError, match="unsupported manifest format"):
        read_manifest(tmp_path)
    with pytest.raises(DataError, match="no manifest.json"):
        read_manifest(tmp_path / "missing")


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_sample_period_is_the_median_step():
    rec = _recording()
    jittered = rec.time + np.where(np.arange(100) % 2, 0.004, -0.004)  # steps 28/12 ms
    jittered[60:] += 0.02  # and one missing frame
    rec = Recording(name="j", time=jittered, inputs=rec.inputs)
    steps = np.diff(jittered)
    assert rec.sample_period == float(np.median(steps))
    assert rec.sample_rate == 1.0 / rec.sample_period
    with pytest.raises(DataError, match="fewer than 2 samples"):
        _ = Recording(name="one", time=[0.0], inputs=np.zeros((1, 9))).sample_period


def test_reversing_is_plausible_down_to_the_documented_speed():
    for ch in (signals.SPEEDOMETER, *(signals.BY_KEY[k] for k in signals.WHEEL_SPEED_KEYS)):
        assert ch.plausible_si[0] == -signals.REVERSE_MAX_MS
    assert signals.REVERSE_MAX_MS * 3.6 == pytest.approx(43.2)


def test_jsonable_gives_strict_json_of_numpy_paths_and_non_finite_floats(tmp_path):
    import json
    from pathlib import Path

    import numpy as np

    from uahl.atomic import jsonable

    obj = {1: np.float32(0.5), "a": (np.arange(3), [np.int64(2), math.nan]),
           "p": Path("x/y"), "inf": np.float64(-math.inf), "ok": True}  # fmt: skip
    out = jsonable(obj)
    assert out == {"1": 0.5, "a": [[0, 1, 2], [2, None]], "p": "x/y", "inf": None, "ok": True}
    assert type(out["a"][1][0]) is int
    json.dumps(out, allow_nan=False)


def test_stopwatch_laps_are_named_rounded_and_in_order():
    from uahl.timing import Stopwatch

    timings = {"earlier": 1.0}
    clock = Stopwatch(timings, digits=1)
    clock.lap("a")
    clock.lap("b")
    assert list(timings) == ["earlier", "a", "b"]
    assert all(v >= 0 and round(v, 1) == v for v in timings.values())
    assert clock.total() >= 0
