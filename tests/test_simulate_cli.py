"""`uahl simulate` writes a loadable dataset with its manifest."""

import json

import numpy as np
from click.testing import CliRunner

from uahl.cli import main
from uahl.simulate.config import MANEUVER_NAMES


def test_simulate_command_writes_revsted_files_and_manifest(tmp_path):
    out = tmp_path / "bench"
    result = CliRunner().invoke(
        main, ["simulate", "--preset", "small", "--hours", "0.006", "--seed", "11",
               "--out", str(out), "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "uahl-dataset/1" and manifest["seed"] == 11
    assert manifest["simulator"]["config"]["hours"] == 0.006
    from uahl.data.io import load_dataset

    recs = load_dataset(out)
    assert len(recs) == len(manifest["recordings"])
    rows = sum(len(r) for r in recs)
    assert rows == sum(sc["stop"] - sc["start"] for e in manifest["recordings"]
                       for sc in e["scenarios"])
    # Every maneuver gets at least one scenario of >= 10 s, so a tiny request grows.
    from uahl.simulate.benchmark import plan_scenarios
    from uahl.simulate.config import BenchmarkConfig

    specs = plan_scenarios(BenchmarkConfig.preset("small", hours=0.006, seed=11))
    assert rows == sum(round(s.duration * 50) for s in specs)
    assert len(specs) == len(MANEUVER_NAMES) and min(s.duration for s in specs) >= 10.0
    assert all(np.isfinite(r.inputs).all() and r.has_target for r in recs)
    # The condition shares are printed next to ReV-StED's and they are this data's.
    from uahl.data.conditions import condition_shares

    shares = condition_shares(recs)
    line = next(ln for ln in result.output.splitlines() if ln.startswith("c1:"))
    assert f"{100 * shares.c1:.2f} %" in line and "50 %" in line
    assert manifest["vehicle"]["name"] == "smart_fortwo"
    inspect = CliRunner().invoke(main, ["data", "inspect", str(out)])
    assert inspect.exit_code == 0, inspect.output
    assert line in inspect.output
    assert f"{100 * shares.c4:.2f} %" in inspect.output
    # The envelope, next to ReV-StED's, from the files as from the simulation.
    from uahl.data.inspect import envelope

    env = envelope(recs)
    for output in (result.output, inspect.output):
        steer = next(ln for ln in output.splitlines() if ln.startswith("steering-wheel"))
        lo, hi = env["steering_wheel_angle"]
        assert f"{lo:+.1f} … {hi:+.1f} °" in steer and "-621.0 … +623.0 °" in steer
        mean = next(ln for ln in output.splitlines() if ln.startswith("speedometer, mean"))
        assert f"{env['mean_speed'][0]:.1f} km/h" in mean and "19.6 km/h" in mean
        assert "yaw rate" in output and "-66.6 … +64.0 °/s" in output
    assert "guard: 0 scenario(s) left the stable envelope" in result.output
    assert manifest["simulator"]["guard"] == []


def test_simulate_vehicle_option_is_listed_and_named_in_the_manifest(tmp_path):
    from uahl.simulate.vehicles import VEHICLES

    help_text = CliRunner().invoke(main, ["simulate", "--help"]).output
    assert all(name in help_text for name in VEHICLES)
    out = tmp_path / "golf"
    result = CliRunner().invoke(
        main, ["simulate", "--preset", "small", "--hours", "0.003", "--seed", "2",
               "--vehicle", "vw_golf", "--out", str(out), "--workers", "1"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["vehicle"]["name"] == "vw_golf"
    assert manifest["vehicle"]["driven_axle"] == "front"
    golf = VEHICLES["vw_golf"].vehicle.params
    assert manifest["vehicle"]["params"]["wheelbase"] == golf.wheelbase
    bad = CliRunner().invoke(main, ["simulate", "--vehicle", "tractor", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "tractor" in bad.output


def test_simulate_rejects_a_bad_preset(tmp_path):
    result = CliRunner().invoke(main, ["simulate", "--preset", "huge", "--out", str(tmp_path)])
    assert result.exit_code != 0
    assert "huge" in result.output


def test_simulate_unwritable_output_fails_fast_in_one_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    result = CliRunner().invoke(
        main, ["simulate", "--preset", "small", "--out", str(blocker / "sub")])
    assert result.exit_code == 2
    assert "cannot create the output folder" in result.output
    assert "Traceback" not in result.output and "simulate 1" not in result.output


def test_simulate_nominal_variation_drives_the_same_plan_on_the_nominal_car(tmp_path):
    from uahl.data.io import load_dataset
    from uahl.simulate.config import VariationParams

    runs = {}
    for variation in ("sessions", "nominal"):
        out = tmp_path / variation
        result = CliRunner().invoke(
            main, ["simulate", "--preset", "small", "--hours", "0.004", "--seed", "3",
                   "--variation", variation, "--out", str(out), "--workers", "1"])
        assert result.exit_code == 0, result.output
        manifest = json.loads((out / "manifest.json").read_text())
        runs[variation] = (manifest["simulator"]["config"]["variation"], load_dataset(out))
    nominal, sessions = runs["nominal"][0], runs["sessions"][0]
    assert nominal == json.loads(json.dumps(VariationParams.nominal().to_dict()))
    assert sessions == json.loads(json.dumps(VariationParams().to_dict()))
    ids = {v: [sc.scenario_id for r in recs for sc in r.scenarios] for v, (_, recs) in runs.items()}
    assert ids["nominal"] == ids["sessions"]  # the same maneuvers and drivers ...
    beta = {v: np.concatenate([r.target for r in recs]) for v, (_, recs) in runs.items()}
    assert beta["nominal"].shape == beta["sessions"].shape
    assert not np.allclose(beta["nominal"], beta["sessions"])  # ... on another car and road
    bad = CliRunner().invoke(main, ["simulate", "--layout", "revsted", "--variation", "nominal",
                                    "--out", str(tmp_path / "r")])
    assert bad.exit_code != 0 and "--variation" in bad.output


def test_simulate_exact_beta_writes_only_the_exact_beta_and_loading_keeps_it(tmp_path):
    from uahl.data.io import load_dataset
    from uahl.data.recording import EXACT_BETA
    from uahl.signals import DEG

    out = tmp_path / "bench"
    result = CliRunner().invoke(
        main, ["simulate", "--preset", "small", "--hours", "0.006", "--seed", "11",
               "--out", str(out), "--workers", "1", "--exact-beta"])
    assert result.exit_code == 0, result.output
    header = (out / json.loads((out / "manifest.json").read_text())["recordings"][0]["file"]
              ).read_text().splitlines()[0].split(",")
    assert EXACT_BETA in header and not any(
        c.startswith("sim_") and c != EXACT_BETA for c in header)
    recs = load_dataset(out)
    assert all(list(r.extra) == [EXACT_BETA] for r in recs)
    # The reference is the exact β seen through a Correvit: close, not equal.
    err = np.concatenate([r.target - r.extra[EXACT_BETA] for r in recs]) / DEG
    assert 0.005 < np.mean(np.abs(err)) < 0.5 and np.max(np.abs(err)) < 3.0
