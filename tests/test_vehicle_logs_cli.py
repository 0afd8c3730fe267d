"""``uahl data inspect/convert --map --dbc``, ``data map-template`` and ``data log-example``."""

from __future__ import annotations

import tomllib
from datetime import UTC, datetime

import asammdf  # the test extra installs the vehicle-logs extra (python-can, cantools too)
import numpy as np
import pytest
from click.testing import CliRunner

from uahl import signals
from uahl.cli import main
from uahl.data.io import read_recording
from uahl.data.vehicle_logs import example as ex
from uahl.data.vehicle_logs import read_vehicle_log
from uahl.errors import DataError


def _run(*args):
    return CliRunner().invoke(main, list(map(str, args)))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli")
    result = _run("data", "log-example", out, "--seconds", 12, "--seed", 1)
    assert result.exit_code == 0, result.output
    return {p.name: p for p in out.iterdir()}


def test_log_example_writes_the_six_files(logs):
    assert {"car.dbc", "car.toml", "drive.mf4", "drive.blf", "drive.asc",
            "drive.can.mf4"} == set(logs)


@pytest.mark.parametrize("log", ["drive.blf", "drive.mf4", "drive.can.mf4"])
def test_map_template_guesses_the_example_map(logs, log, tmp_path):
    out = tmp_path / "guess.toml"
    result = _run("data", "map-template", logs[log], "--dbc", logs["car.dbc"], "--out", out)
    assert result.exit_code == 0, result.output
    assert "ESP_Gierrate" in result.output and "deg/s" in result.output
    guessed = tomllib.loads(out.read_text())["signals"]
    assert guessed == ex.example_map()["signals"]  # yaw rate's sign -1 found by physics


def test_map_template_fixes_undeclared_units_and_signs(original_mdf, tmp_path):
    result = _run("data", "map-template", original_mdf)
    assert result.exit_code == 0, result.output
    text = result.output[result.output.index("# Channel map"):]
    guessed = tomllib.loads(text)["signals"]
    assert {k: v["signal"] for k, v in guessed.items()} == ENGLISH_NAMES
    for key in signals.WHEEL_SPEED_KEYS:
        assert guessed[key]["unit"] == "m/s", key  # speedometer / wheels was 3.6
    assert guessed["yaw_rate"]["sign"] == 1
    assert guessed["lateral_acceleration"]["sign"] == -1  # a_y / (v yaw rate) was -1
    assert guessed["steering_wheel_angle"]["sign"] == 1


ENGLISH_NAMES = {
    "speedometer": "VehicleSpeed", "steering_wheel_angle": "SteeringWheelAngle",
    "yaw_rate": "YawRate", "lateral_acceleration": "LatAccel",
    "brake_pressure": "BrakePressure", "wheel_speed_fl": "WheelSpeed_FL",
    "wheel_speed_fr": "WheelSpeed_FR", "wheel_speed_rl": "WheelSpeed_RL",
    "wheel_speed_rr": "WheelSpeed_RR", "sideslip": "SideSlipAngle",
}  # fmt: skip


@pytest.fixture
def original_mdf(tmp_path):
    """An MDF4 with English names, wheel speeds in m/s without a declared unit, the lateral
    acceleration positive to the right, every channel in one 50 Hz group."""
    rec = ex.example_recording(12.0, seed=2)
    t = rec.time - rec.time[0]
    logged = {  # name: (values, unit)
        "VehicleSpeed": (rec.channel("speedometer") * 3.6, "km/h"),
        "SteeringWheelAngle": (np.degrees(rec.channel("steering_wheel_angle")), "deg"),
        "YawRate": (np.degrees(rec.channel("yaw_rate")), "deg/s"),
        "LatAccel": (-rec.channel("lateral_acceleration"), "m/s^2"),
        "BrakePressure": (rec.channel("brake_pressure") / 100, "bar"),
        **{f"WheelSpeed_{k[-2:].upper()}": (rec.channel(k), "") for k in
           signals.WHEEL_SPEED_KEYS},
        "SideSlipAngle": (np.degrees(rec.target), "deg"),
        "EngineSpeed": (np.full(t.size, 2000.0), "rpm"),
    }  # fmt: skip
    mdf = asammdf.MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(rec.time[0], tz=UTC)
    mdf.append([asammdf.Signal(v, t, name=n, unit=u) for n, (v, u) in logged.items()])
    path = tmp_path / "english.mf4"
    mdf.save(path)
    mdf.close()
    return path


def test_inspect_with_map_prints_the_sync_report(logs):
    result = _run("data", "inspect", logs["drive.blf"], "--map", logs["car.toml"],
                  "--dbc", logs["car.dbc"])  # fmt: skip
    assert result.exit_code == 0, result.output
    out = result.output
    assert "grid      " in out and "at 50 Hz" in out and "verdict   loads" in out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("steering_wheel_angle"))
    assert line.split()[1] == "LWI_Lenkradwinkel"
    assert float(line.split()[2]) == pytest.approx(100.0, rel=1e-3)  # measured rate, Hz


def test_convert_log_to_parquet_equals_the_reader(logs, tmp_path):
    out = tmp_path / "drive.parquet"
    result = _run("data", "convert", logs["drive.blf"], out, "--dbc", logs["car.dbc"],
                  "--map", logs["car.toml"])  # fmt: skip
    assert result.exit_code == 0, result.output
    back = read_recording(out)
    rec, _ = read_vehicle_log(logs["drive.blf"], channel_map=logs["car.toml"],
                              dbc=logs["car.dbc"])  # fmt: skip
    np.testing.assert_array_equal(back.inputs, rec.inputs)
    np.testing.assert_array_equal(back.target, rec.target)


def test_cli_errors_are_one_line(logs, tmp_path):
    cases = [
        (("data", "inspect", logs["drive.mf4"]), "needs a channel map"),
        (("data", "convert", logs["drive.blf"], tmp_path / "x.csv", "--map", logs["car.toml"]),
         "needs the car's DBC"),
        (("data", "inspect", logs["drive.mf4"], "--map", tmp_path / "none.toml"),
         "channel map does not exist"),
        (("data", "convert", logs["drive.mf4"], tmp_path / "x.csv", "--map", logs["car.toml"],
          "--fill-gaps"), "--gaps split"),
    ]  # fmt: skip
    for args, message in cases:
        result = _run(*args)
        assert result.exit_code == 2, result.output
        assert message in result.output and "Traceback" not in result.output


def test_bus_off_log_inspect_fails_and_convert_splits(tmp_path):
    result = _run("data", "log-example", tmp_path, "--seconds", 10, "--bus-off", 4.0, 0.6)
    assert result.exit_code == 0, result.output
    args = ("--map", tmp_path / "car.toml", "--dbc", tmp_path / "car.dbc")
    result = _run("data", "inspect", tmp_path / "drive.blf", *args)
    assert result.exit_code == 2
    assert "cut       t = 4.0" in result.output and "does NOT load" in result.output
    out = tmp_path / "split.csv"
    result = _run("data", "convert", tmp_path / "drive.asc", out, *args, "--gaps", "split")
    assert result.exit_code == 0, result.output
    # The written file keeps the time gap; reading it reports the gap (not a silent hold).
    with pytest.raises(DataError, match=r"gap of 0\.5\d s"):
        read_recording(out)
    assert len(read_recording(out, fill_gaps=True)) == pytest.approx(10 * 50, abs=2)


def test_docs_walkthrough_runs_as_written(tmp_path, monkeypatch):
    import re
    import shlex
    from pathlib import Path

    doc = (Path(__file__).parents[1] / "docs" / "vehicle-logs.md").read_text()
    block = re.search(r"## The walk-through.*?```bash\n(.*?)```", doc, re.S).group(1)
    commands = [shlex.split(line) for line in block.splitlines() if line.strip()]
    assert [c[:3] for c in commands] == [["uahl", "data", "log-example"],
                                         ["uahl", "data", "map-template"],
                                         ["uahl", "data", "inspect"],
                                         ["uahl", "data", "convert"]]  # fmt: skip
    monkeypatch.chdir(tmp_path)
    for argv in commands:
        result = _run(*argv[1:])
        assert result.exit_code == 0, f"{argv}\n{result.output}"
        if argv[2] == "inspect":
            assert "verdict   loads" in result.output
    guessed = tomllib.loads((tmp_path / "car.toml").read_text())["signals"]
    assert guessed == ex.example_map()["signals"]
    assert len(read_recording(tmp_path / "drive.parquet")) == 1499


@pytest.mark.slow
def test_simulated_recording_round_trip(tmp_path):
    """A recording of the simulator (small preset) logged and read back (slow: simulates)."""
    from uahl.data.io import write_revsted
    from uahl.simulate import generate_benchmark

    rec = generate_benchmark("small", seed=0)[0]
    source = write_revsted(rec, tmp_path / "sim.csv")
    result = _run("data", "log-example", tmp_path / "logs", "--from", source, "--seconds", 30)
    assert result.exit_code == 0, result.output
    original = read_recording(source)
    for log in ("drive.mf4", "drive.blf", "drive.can.mf4"):
        back, _ = read_vehicle_log(tmp_path / "logs" / log, channel_map=tmp_path / "logs" /
                                   "car.toml", dbc=tmp_path / "logs" / "car.dbc")  # fmt: skip
        n = len(back)
        assert n >= 30 * 50 - 1
        for j, key in enumerate(signals.INPUT_KEYS):
            err = np.abs(back.inputs[:, j] - original.inputs[:n, j]).max()
            assert err <= 0.5 * ex.resolution_si(key) * (1 + 1e-6), (log, key)


def test_log_example_from_a_recording_file(tmp_path):
    from uahl.data.io import write_revsted
    from uahl.data.synthetic import synthetic_recording

    source = write_revsted(synthetic_recording(600, seed=5, name="r5"), tmp_path / "r5.csv")
    result = _run("data", "log-example", tmp_path / "logs", "--from", source, "--seconds", 8)
    assert result.exit_code == 0, result.output
    back, _ = read_vehicle_log(tmp_path / "logs" / "drive.asc", channel_map=tmp_path / "logs" /
                               "car.toml", dbc=tmp_path / "logs" / "car.dbc")  # fmt: skip
    original = read_recording(source)
    assert len(back) in (400, 401)
    err = np.abs(back.channel("yaw_rate") - original.channel("yaw_rate")[: len(back)]).max()
    assert err <= 0.5 * ex.resolution_si("yaw_rate") * (1 + 1e-6)


@pytest.mark.parametrize(
    ("name", "key"),
    [(n, ch.key) for ch in (*signals.INPUT_CHANNELS, signals.TARGET) for n in ch.revsted_names]
    + [("WhlSpd_FL", "wheel_speed_fl"), ("WheelSpeedFrontLeft", "wheel_speed_fl"),
       ("Rad_hinten_rechts_Geschw", "wheel_speed_rr"), ("ESP_HL_Radgeschw", "wheel_speed_rl"),
       ("SAS_Angle", "steering_wheel_angle"), ("BrkPressure", "brake_pressure"),
       ("KBI_angez_Geschw", "speedometer"), ("AccLat", "lateral_acceleration"),
       ("Beta", "sideslip")],  # fmt: skip
)
def test_name_patterns_match_exactly_one_channel(name, key):
    import re

    from uahl.data.vehicle_logs.template import PATTERNS

    assert [k for k, p in PATTERNS.items() if re.search(p, name.lower())] == [key]
