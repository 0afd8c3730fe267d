"""Any car: the vehicle a command works on (``--vehicle FILE|PRESET``, a simulated
folder's manifest, the announced default), the generic prior from wheelbase and mass,
identification's report of what the data determined, the guard's yaw-rate cap, and
(``-m slow``) every preset with every driver style through the simulator, ``identify``
and ``fit``; identification from wheelbase and mass alone on 0.5 h of each car."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from uahl.cli import main
from uahl.errors import ConfigError, DataError
from uahl.physics.identification import IdentificationConfig, identify
from uahl.physics.vehicle_prior import complete_params
from uahl.signals import DEG, I_YAW_RATE, G
from uahl.simulate import VEHICLES, benchmark_config, generate_benchmark
from uahl.simulate.config import GuardParams, SimVehicle
from uahl.simulate.guard import StableEnvelope
from uahl.simulate.vehicle_choice import choose_vehicle, read_vehicle_file, sim_vehicle


def test_the_prior_completes_wheelbase_and_mass_by_its_documented_rules():
    p, supplied = complete_params({"wheelbase": 2.5, "mass": 1200})
    assert p.lr == pytest.approx(0.55 * 2.5)
    assert p.yaw_inertia == pytest.approx(1200 * p.lf * p.lr)
    assert p.track_front == p.track_rear == pytest.approx(0.58 * 2.5)
    assert p.cornering_stiffness_front == pytest.approx(13 * 1200 * G * p.lr / 2.5)
    assert p.cornering_stiffness_rear == pytest.approx(20 * 1200 * G * p.lf / 2.5)
    assert (p.steering_ratio, p.wheel_radius, p.cog_height, p.steering_offset) == (
        16.0, 0.30, 0.55, 0.0)
    assert "wheelbase" not in supplied and "mass" not in supplied and "lr" in supplied
    assert p.understeer_gradient() > 0  # the prior car understeers
    given, supplied = complete_params({"wheelbase": 2.5, "mass": 1200, "lr": 1.0})
    assert given.lr == 1.0 and given.yaw_inertia == pytest.approx(1200 * 1.5 * 1.0)
    assert "lr" not in supplied
    assert complete_params({"wheelbase": 4.0, "mass": 3000})[0].track_front == 1.8


@pytest.mark.parametrize("given, match", [
    ({"mass": 1000}, "needs wheelbase"),
    ({"wheelbase": 2.5}, "needs mass"),
    ({"wheelbase": 2.5, "mass": 1000, "wheels": 4}, "unknown vehicle field"),
    ({"wheelbase": 2.5, "mass": "heavy"}, "mass must be a number"),
    ({"wheelbase": 2.5, "mass": 1000, "lr": 3.0}, "lr"),
])  # fmt: skip
def test_a_bad_vehicle_is_refused_naming_the_field(given, match):
    with pytest.raises(ConfigError, match=match):
        complete_params(given, source="car.toml")


def test_vehicle_files_presets_manifests_and_the_default(tmp_path):
    toml = tmp_path / "van.toml"
    toml.write_text('name = "my_van"\nwheelbase = 3.665\nmass = 2400.0\n')
    choice = choose_vehicle(str(toml))
    assert (choice.name, choice.params.wheelbase, choice.params.mass) == ("my_van", 3.665, 2400)
    assert "yaw_inertia" in choice.supplied_by_prior and not choice.assumed
    js = tmp_path / "golf.json"
    js.write_text(json.dumps({"vehicle_params": {"wheelbase": 2.637, "mass": 1400}}))
    assert read_vehicle_file(js).params.wheelbase == 2.637
    assert choose_vehicle("vw_golf").params == VEHICLES["vw_golf"].vehicle.params
    (tmp_path / "manifest.json").write_text(json.dumps({"vehicle": {"name": "vw_golf"}}))
    from_manifest = choose_vehicle(None, tmp_path)
    assert from_manifest.name == "vw_golf" and from_manifest.source.startswith("manifest")
    default = choose_vehicle(None, tmp_path / "other" / "drive.csv")
    assert default.assumed and default.name == "smart_fortwo"
    assert "assumed" in default.note and "1.873 m" in default.note
    assert "\n" not in default.note
    with pytest.raises(ConfigError, match="neither a preset"):
        choose_vehicle("tractor")
    (tmp_path / "bad.toml").write_text("wheelbase = ")
    with pytest.raises(DataError, match="cannot read the vehicle file"):
        choose_vehicle(str(tmp_path / "bad.toml"))


def test_a_file_car_is_simulated_on_the_nearest_presets_parts(tmp_path):
    toml = tmp_path / "van.toml"
    toml.write_text("wheelbase = 3.4\nmass = 2200.0\n")
    car, base = sim_vehicle(choose_vehicle(str(toml)))
    assert base == "mercedes_sprinter" and car.params.wheelbase == 3.4
    sprinter = VEHICLES["mercedes_sprinter"].vehicle
    scale = 2200 * 0.30 / (sprinter.params.mass * sprinter.params.wheel_radius)
    assert car.brake_gain_front == pytest.approx(sprinter.brake_gain_front * scale)
    assert sim_vehicle(choose_vehicle("vw_golf"))[0] == VEHICLES["vw_golf"].vehicle


def test_the_guard_never_allows_a_yaw_rate_the_loader_refuses():
    """A car with a tiny turning circle: v / R_min would allow 200 °/s at walking pace."""
    tiny = SimVehicle(params=SimVehicle().params.with_(wheelbase=1.2, lr=0.5))
    env = StableEnvelope.of(tiny, GuardParams())
    limit = env.max_yaw_rate(np.linspace(0.1, 40, 400), 1.0)
    assert limit.max() == pytest.approx(0.9 * 150 * DEG)
    smart = StableEnvelope.of(SimVehicle(), GuardParams())
    assert smart.max_yaw_rate(np.array([2.0]), 1.0)[0] == pytest.approx(
        1.3 * 2.0 / smart.min_turning_radius + 0.1)  # unchanged below the cap


def test_identify_names_the_car_and_what_the_prior_supplied(tmp_path):
    from uahl.data.io import write_canonical
    from uahl.data.synthetic import synthetic_recording

    rec = synthetic_recording(3000, seed=3, noise=0.001)
    path = write_canonical(rec, tmp_path / "drive.csv")
    run = CliRunner().invoke(main, ["identify", str(path), "--n-boot", "10"])
    assert run.exit_code == 0, run.output
    first = run.output.splitlines()[0]
    assert first.startswith("vehicle: smart_fortwo (wheelbase 1.873 m") and "assumed" in first
    assert "determined by the data: " in run.output and "steering_ratio" in run.output
    car = tmp_path / "car.toml"
    car.write_text("wheelbase = 1.873\nmass = 950.0\n")
    run = CliRunner().invoke(main, ["identify", str(path), "--n-boot", "10",
                                    "--vehicle", str(car)])
    assert run.exit_code == 0, run.output
    assert run.output.splitlines()[0].startswith("vehicle: car (wheelbase 1.873 m, mass 950 kg)")
    assert "supplied by the generic prior: yaw_inertia" in run.output
    assert "from car: mass 950, wheelbase 1.873" in run.output
    run = CliRunner().invoke(main, ["identify", str(path), "--vehicle", "vw_golf",
                                    "--params", str(car)])
    assert run.exit_code != 0 and "not both" in run.output


# ---------------------------------------------------------------- slow: simulated cars
def _small_folder(tmp_path, car: str):
    folder = tmp_path / car
    recs = generate_benchmark(benchmark_config("small", car), out_dir=folder, workers=1)
    return folder, recs


@pytest.mark.slow
@pytest.mark.parametrize("car", list(VEHICLES))
def test_every_preset_with_every_driver_through_identify_and_fit(tmp_path, car):
    """The small benchmark (every maneuver and driver style, ≈ 7 min) of each car: inside
    the envelope the loader accepts, its manifest names the car, ``identify`` finds r_s
    and l_r within 5 % with the car taken from the manifest, and a tiny ``fit`` records
    the car and uses its wheelbase."""
    from helpers.sensor import TINY_INFORMER
    from uahl.data.io import load_dataset
    from uahl.data.splits import split_scenarios
    from uahl.sensor.fit import FitConfig, fit_sensor

    folder, _ = _small_folder(tmp_path, car)
    recs = load_dataset(folder)  # the loader's plausibility checks pass
    drivers = {json.loads((folder / "manifest.json").read_text())["recordings"][i]["scenarios"][0]
               ["driver"] for i in range(len(recs))}  # fmt: skip
    assert len(drivers) == 5
    assert max(np.abs(r.inputs[:, I_YAW_RATE]).max() for r in recs) < 0.9 * 150 * DEG
    truth = VEHICLES[car].vehicle
    max_beta = math.asin(truth.params.lr / truth.min_turning_radius) + GuardParams().beta_margin
    assert max(np.nanmax(np.abs(r.target)) for r in recs) < max_beta
    choice = choose_vehicle(None, folder)
    assert choice.name == car and not choice.assumed
    found = identify(recs, choice.params, IdentificationConfig(n_boot=10)).params
    assert found.steering_ratio == pytest.approx(truth.params.steering_ratio, rel=0.05)
    assert found.lr == pytest.approx(truth.params.lr, rel=0.05)
    config = FitConfig(epochs=1, train_stride=20, model_overrides=dict(TINY_INFORMER),
                       gf_components=(1,), ablations=False, progress=False)
    split = split_scenarios(recs, fractions=(0.5, 0.3, 0.2), seed=0)
    lines = []
    bundle, _ = fit_sensor(recs, tmp_path / "sensor", config, split=split, echo=lines.append,
                           vehicle=choice)
    assert bundle.manifest["vehicle"]["name"] == car
    assert bundle.params.wheelbase == truth.params.wheelbase
    assert any(line.strip().startswith(f"vehicle: {car}") for line in lines)
    assert any("determined by the data" in line for line in lines)


@pytest.mark.slow
@pytest.mark.parametrize("car", list(VEHICLES))
def test_identify_from_wheelbase_and_mass_alone_on_half_an_hour(car):
    """0.5 h of the default mix: r_s and l_r within 5 % from a prior that knows only the
    car's wheelbase and mass."""
    truth = VEHICLES[car].vehicle.params
    start, _ = complete_params({"wheelbase": truth.wheelbase, "mass": truth.mass})
    recs = generate_benchmark(benchmark_config("default", car, hours=0.5, seed=4), workers=2)
    found = identify(recs, start, IdentificationConfig(n_boot=20)).params
    assert found.steering_ratio == pytest.approx(truth.steering_ratio, rel=0.05)
    assert found.lr == pytest.approx(truth.lr, rel=0.05)
