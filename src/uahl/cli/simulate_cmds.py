"""``uahl simulate``: write the embedded benchmark dataset (ReV-StED schema + manifest)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import click

from uahl.cli._options import OutPath
from uahl.errors import UahlError
from uahl.simulate.vehicles import VEHICLES


@click.command("simulate")
@click.option("--hours", type=click.FloatRange(min=0.001), default=None,
              help="Total duration (default: the preset's, 5 h for 'default').")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", "out_dir", type=OutPath("dir"), required=True,
              help="Dataset folder to write (created).")
@click.option("--preset", type=click.Choice(["default", "small"]), default="default",
              show_default=True)
@click.option("--raw-streams", is_flag=True,
              help="Also write the raw multi-rate streams (Correvit 500 Hz, IMU 100 Hz, CAN).")
@click.option("--format", "file_format", type=click.Choice(["csv", "parquet"]), default="csv",
              show_default=True)
@click.option("--include-truth", is_flag=True,
              help="Append the exact simulator states (sim_*) to every file.")
@click.option("--exact-beta", is_flag=True,
              help="Append only the exact β (sim_beta, rad) to every file: `uahl evaluate` "
              "then also scores against it and reports the reference's own error.")
@click.option("--vehicle", default=next(iter(VEHICLES)), show_default=True,
              metavar="PRESET|FILE",
              help="The simulated car: " + "; ".join(f"{k}: {p.description}"
                                                    for k, p in VEHICLES.items())
              + "; or a TOML/JSON file with VehicleParams fields in SI (at least wheelbase "
              "and mass; a generic prior supplies the rest, the preset of the nearest "
              "wheelbase the tyres, drivetrain, lock and sensor positions).")
@click.option("--workers", type=click.IntRange(min=1), default=min(2, os.cpu_count() or 1),
              show_default=True, help="Processes.")
@click.option("--layout", type=click.Choice(["benchmark", "revsted"]), default="benchmark",
              show_default=True,
              help="revsted: a stand-in for the full ReV-StED, ReVSTED_recording_1 … _7 with "
              "its lengths (--hours scales them), names, units and quirks; no manifest.")
@click.option("--steering-offset", "steering_offset_deg", type=float, default=10.9,
              show_default=True, help="--layout revsted: the steering wheel's zero offset, deg.")
@click.option("--variation", type=click.Choice(["sessions", "nominal"]), default="sessions",
              show_default=True,
              help="sessions: each test session draws its tyre stiffness, payload, rear "
              "alignment and road slope (the real car's spread); nominal: every scenario "
              "drives the nominal car on a flat road (a controlled experiment: one set of "
              "correct parameters).")
def simulate(hours, seed, out_dir, preset, raw_streams, file_format, include_truth, exact_beta,
             vehicle, workers, layout, steering_offset_deg, variation):
    """Simulate the benchmark: the paper's maneuvers and a test-track day's low-speed driving,
    5 drivers, dry and wet; prints its Table 2 condition shares and its envelope
    (steering, β, a_y, yaw rate, speed) next to ReV-StED's, and every scenario the
    loss-of-control guard re-drew or dropped.
    With --layout revsted: seven recordings shaped like the full ReV-StED."""
    from uahl.data.recording import EXACT_BETA
    from uahl.progress import progress_bar

    if exact_beta and not include_truth:
        include_truth = (EXACT_BETA,)
    if layout == "revsted":
        if vehicle not in VEHICLES:
            raise UahlError("--layout revsted simulates a preset car: --vehicle "
                            + "|".join(VEHICLES))  # fmt: skip
        if raw_streams or preset != "default" or variation != "sessions":
            raise UahlError("--raw-streams, --preset and --variation do not apply to "
                            "--layout revsted")
        return _simulate_revsted(hours, seed, out_dir, file_format, include_truth, vehicle,
                                 workers, steering_offset_deg)  # fmt: skip

    from uahl.data.conditions import condition_shares, shares_table
    from uahl.data.inspect import envelope, envelope_table
    from uahl.simulate.benchmark import generate_benchmark_full, plan_scenarios, write_benchmark

    overrides = {"seed": seed, "raw_streams": raw_streams}
    if hours is not None:
        overrides["hours"] = hours
    config = _vehicle_config(preset, vehicle, overrides)
    if variation == "nominal":
        from dataclasses import replace

        from uahl.simulate.config import VariationParams

        config = replace(config, variation=VariationParams.nominal())
    # Fail before minutes of simulation, not after, when the folder cannot be written.
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UahlError(f"cannot create the output folder {out_dir}: {exc.strerror}") from exc
    n = len(plan_scenarios(config))
    start = time.perf_counter()
    with progress_bar(total=100.0, desc=f"simulate {n} scenarios", unit="%",
              bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f}% [{elapsed}<{remaining}]") as bar:
        bench = generate_benchmark_full(config, workers=workers,
                                        on_progress=lambda f: bar.update(100.0 * f))
        bar.update(bar.total - bar.n)  # the last partial second of each batch
    simulated = time.perf_counter() - start
    try:
        write_benchmark(bench, out_dir, file_format=file_format, include_truth=include_truth)
    except OSError as exc:
        raise UahlError(f"cannot write the dataset to {out_dir}: {exc.strerror or exc}") from exc
    rows = sum(len(r) for r in bench.recordings)
    click.echo(
        f"wrote {len(bench.recordings)} recordings, {n} scenarios, {rows} rows "
        f"({rows / config.output_rate_hz / 3600:.2f} h) to {out_dir} "
        f"(simulated in {simulated:.1f} s, total {time.perf_counter() - start:.1f} s)"
    )
    title = f"{config.vehicle_name}, seed {seed}"
    click.echo(shares_table(condition_shares(bench.recordings), title))
    click.echo(envelope_table(envelope(bench.recordings), title))
    for note in bench.guard:
        click.echo(f"guard: {note['scenario_id']} ({note['driver']}) {note['action']}: "
                   f"{note['reason']}")
    click.echo(f"guard: {len(bench.guard)} scenario(s) left the stable envelope "
               "(re-drawn or dropped, listed in manifest.json under simulator.guard)")


def _vehicle_config(preset: str, vehicle: str, overrides: dict):
    """The benchmark's config for a preset car, or for a vehicle file's car (its
    parameters, the nearest preset's simulator-only parts and sensor positions)."""
    from dataclasses import replace

    from uahl.simulate.vehicle_choice import choose_vehicle, sim_vehicle
    from uahl.simulate.vehicles import benchmark_config

    if vehicle in VEHICLES:
        return benchmark_config(preset, vehicle, **overrides)
    choice = choose_vehicle(vehicle)
    car, base = sim_vehicle(choice)
    click.echo(f"{choice.note}; tyres, drivetrain, lock and sensor positions of {base}")
    config = benchmark_config(preset, base, **overrides)
    return replace(config, vehicle=car, vehicle_name=choice.name)


def _simulate_revsted(hours, seed, out_dir, file_format, include_truth, vehicle, workers,
                      steering_offset_deg) -> None:  # fmt: skip
    from uahl.signals import DEG
    from uahl.simulate.revsted_layout import RevstedLayout, generate_layout, summary, write_layout

    layout = RevstedLayout(seed=seed, hours=hours, vehicle=vehicle,
                           steering_offset=steering_offset_deg * DEG)  # fmt: skip
    start = time.perf_counter()
    recordings = generate_layout(layout, workers=workers, include_truth=include_truth)
    try:
        write_layout(recordings, out_dir, layout, file_format=file_format,
                     include_truth=include_truth)  # fmt: skip
    except OSError as exc:
        raise UahlError(f"cannot write the dataset to {out_dir}: {exc.strerror or exc}") from exc
    click.echo(f"wrote {summary(recordings, layout)}\nto {out_dir} "
               f"({time.perf_counter() - start:.1f} s)")  # fmt: skip


def _noise_recordings(path: Path) -> list:
    from uahl.data.io import load_dataset, read_recording

    if path.is_dir():
        return load_dataset(path, cut=False)
    return [read_recording(path)]


@click.command("noise-fidelity")
@click.argument("real", type=click.Path(exists=True, path_type=Path))
@click.option("--against", "against", type=click.Path(exists=True, file_okay=False,
              path_type=Path), default=None,
              help="A simulated dataset folder to compare with (default: simulate --hours "
              "now, in memory, with the exact β).")
@click.option("--hours", type=click.FloatRange(min=0.01), default=1.0, show_default=True,
              help="Length of the simulation made when --against is not given.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--vehicle", default=next(iter(VEHICLES)), show_default=True,
              metavar="PRESET|FILE", help="The simulated car (as in `uahl simulate`).")
@click.option("--workers", type=click.IntRange(min=1), default=min(2, os.cpu_count() or 1),
              show_default=True, help="Processes for the simulation.")
@click.option("--json", "json_out", type=OutPath("file"), default=None,
              help="Also write the table and both noise profiles as JSON (atomically).")
def noise_fidelity(real, against, hours, seed, vehicle, workers, json_out):
    """Noise fidelity: the reference β's white level and colour (PSD bands, the second
    difference's autocorrelation) and every onboard signal's quantisation step and white
    level, measured on REAL (a ReV-StED-schema file or folder: the real sample, the full
    dataset, your own car) against a simulation, with the bounds the simulator's defaults
    are held to. Rows with the speedometer in 11–37 km/h only. Where the simulation holds
    the exact β, also its own motion content and the reference's error (the floor)."""
    import json

    from uahl.atomic import write_text_atomic
    from uahl.data.noise_fidelity import (
        fidelity_json,
        fidelity_rows,
        format_fidelity,
        measure_noise,
        profile_lines,
        reference_floor,
    )

    real_recs = _noise_recordings(real)
    if against is not None:
        sim_recs = _noise_recordings(against)
        sim_name = str(against)
    else:
        from uahl.simulate.benchmark import generate_benchmark

        config = _vehicle_config("default", vehicle, {"seed": seed, "hours": hours})
        sim_recs = generate_benchmark(config, workers=workers)
        sim_name = f"a {hours:g}-h simulation ({config.vehicle_name}, seed {seed})"
    real_profile, sim_profile = measure_noise(real_recs), measure_noise(sim_recs)
    if real_profile.rows == 0 or sim_profile.rows == 0:
        raise UahlError(f"no rows with the speedometer in 11–37 km/h in "
                        f"{real if real_profile.rows == 0 else sim_name}: nothing to measure")
    rows = fidelity_rows(real_profile, sim_profile)
    floor = reference_floor(sim_recs)
    click.echo(f"real: {real} ({real_profile.rows} rows in band); sim: {sim_name} "
               f"({sim_profile.rows} rows in band)")
    click.echo(format_fidelity(rows))
    for line in profile_lines("sim", sim_profile):
        click.echo(line)
    if floor is not None:
        click.echo(f"sim reference's own error against the exact β (the floor of every "
                   f"Table 1 MAE), v ≥ 5 km/h: {floor:.4f}°")
    missed = [r.quantity for r in rows if r.within is False]
    click.echo("every bounded row within its bound" if not missed
               else f"outside the bound: {'; '.join(missed)}")
    if json_out is not None:
        write_text_atomic(json_out, json.dumps(
            fidelity_json(rows, real_profile, sim_profile, floor), indent=2,
            allow_nan=False, default=float) + "\n")
        click.echo(f"wrote {json_out}")


COMMANDS: list[click.Command] = [simulate, noise_fidelity]
