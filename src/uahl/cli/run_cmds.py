"""``uahl run``, ``uahl stream``, ``uahl export``: the streaming sensor from the shell."""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import click

from uahl import signals
from uahl.cli._fleet import RunOut, fleet_mode
from uahl.cli._options import OutPath
from uahl.cli.data_cmds import shift_for_a_file, shifted
from uahl.cli.vehicle_log_cmds import read_input, vehicle_log_options
from uahl.errors import ConfigError, DataError
from uahl.evaluation.fleet import csv_line as _line
from uahl.evaluation.fleet import replay_to_csv

_BACKEND = click.option(
    "--backend",
    type=click.Choice(["torch", "onnx"]),
    default="torch",
    show_default=True,
    help="ML runtime (onnx: needs `uahl export` first).",
)
_FUSION = click.option("--fusion", default=None, help="Fusion by name (default: the sensor's).")
_ONNX_DIR = click.option(
    "--onnx-dir",
    type=click.Path(file_okay=False),
    default=None,
    help="ONNX export folder (default: SENSOR_DIR/onnx).",
)
_EVERY = click.option(
    "--ml-every",
    type=click.IntRange(1),
    default=1,
    show_default=True,
    help="Run the ML model every k-th tick (forecasts in between).",
)


def _sensor(sensor_dir, backend, fusion, onnx_dir, ml_every=1, adapt=False):
    import torch

    from uahl.sensor import VirtualSensor

    torch.set_num_threads(1)  # a sensor's latency: one thread (see docs/sensor.md)
    kwargs = {"ml_every": ml_every, "adapt": adapt}
    if onnx_dir is not None:
        kwargs["onnx_dir"] = onnx_dir
    return VirtualSensor.load(sensor_dir, backend=backend, fusion=fusion, **kwargs)


@click.command("run")
@click.argument("sensor_dir", type=click.Path(exists=True, file_okay=False))
@click.argument("file", type=click.Path(exists=True), metavar="FILE|FOLDER", is_eager=True)
@click.option(
    "--out",
    "out_file",
    required=True,
    type=RunOut(),
    help="CSV with one row per nominal tick (a folder for a FOLDER: one CSV per drive).",
)
@click.option(
    "--strict",
    is_flag=True,
    help="Refuse a damaged file (gaps, NaN, impossible values) instead of replaying it.",
)
@click.option(
    "--adapt",
    is_flag=True,
    help="Learn VMM-2's steering offset, steering ratio and cornering-stiffness factor "
    "online while replaying, starting from what SENSOR_DIR saved for its car; prints them "
    "at the end.",
)
@click.option(
    "--save-adaptation",
    is_flag=True,
    help="With --adapt: keep what was learnt in SENSOR_DIR/adaptation/CAR.json, where the "
    "next --adapt run (and VirtualSensor(adapt=True)) starts from it.",
)
@_BACKEND
@_FUSION
@_ONNX_DIR
@_EVERY
@vehicle_log_options
@shift_for_a_file  # --shift CHANNEL=SECONDS (one FILE)
@fleet_mode  # a FOLDER: every drive in it (uahl.cli._fleet)
def run_cmd(
    sensor_dir, file, out_file, strict, adapt, save_adaptation, backend, fusion, onnx_dir,
    ml_every, channel_map, dbc, gaps, shifts=(),
):  # fmt: skip
    """Replay one recording FILE (CSV or Parquet, ReV-StED or canonical) through the sensor.

    FILE may also be an MDF4/BLF/ASC vehicle log read through --map (and --dbc).
    The rows go through the streaming sensor as the car would have sent them: gaps,
    NaN or impossible values, spikes, stuck channels and dead wheel sensors are repaired
    and flagged, not refused (--strict refuses them). Writes one row per nominal 50 Hz
    tick: time, beta_deg, its 90 % interval, the fused and component estimates, the
    status bits and the flags by name (e.g. gap|yaw_rate_nan|ml_fallback); with a
    reference β in FILE also beta_true_deg. Ends with one line of what was flagged.
    A lag between tied signals is flagged; --shift CHANNEL=SECONDS corrects a stated one.

    A FOLDER replays every drive in it (--glob) into --out DIR/<drive>.csv, each as if
    run alone, on --workers local processes or a Dask cluster (--scheduler), with
    DIR/summary.csv (rows, flags by kind, MAE and 90 % coverage against a reference β);
    a drive that fails is listed with its error (exit status 1); --resume skips those done.
    """
    from uahl.data.timing_checks import run_findings
    from uahl.data.validate import check_distribution

    if strict:
        rec = shifted(read_input(Path(file), channel_map, dbc, gaps, allow_target_nan=True),
                      shifts)  # fmt: skip
    else:
        rec = shifted(read_input(Path(file), channel_map, dbc, gaps, as_logged=True), shifts)
        for note in rec.notes:
            click.echo(f"note: {note}", err=True)
    if save_adaptation and not adapt:
        raise ConfigError("--save-adaptation keeps what --adapt learnt: add --adapt")
    sensor = _sensor(sensor_dir, backend, fusion, onnx_dir, ml_every, adapt=adapt)
    findings = check_distribution(rec.inputs, sensor.bundle.normalizer)
    for finding in findings:
        click.echo(f"warning: {finding.message}; flagged {finding.label}", err=True)
    timing = run_findings(rec.time, rec.inputs)  # lags between tied signals, the rate
    for label, message in timing:
        click.echo(f"warning: {message}; flagged {label}", err=True)
    labels = [*(f.label for f in findings), *(label for label, _ in timing)]
    summary, _ = replay_to_csv(sensor, rec, labels, out_file)
    click.echo(f"{summary.ticks} ticks → {out_file} (fusion {sensor.fusion_name}, backend "
               f"{backend})")  # fmt: skip
    click.echo(summary.line())
    if adapt:
        click.echo(adaptation_line(sensor.vehicle, sensor.adaptation))
        if save_adaptation:
            sensor.save_adaptation(sensor_dir)
            click.echo(f"saved to {Path(sensor_dir) / 'adaptation' / (sensor.vehicle + '.json')}")


def adaptation_line(vehicle: str, adaptation) -> str:
    """One line: each adapted parameter, its prior, and whether it is learnt and valid."""
    from uahl.signals import DEG

    p, prior = adaptation.params(), adaptation.prior
    learned, valid = adaptation.learned(), adaptation.valid()
    cells = [
        ("steering_offset", f"{p.steering_offset / DEG:.3f}°",
         f"{prior.steering_offset / DEG:.3f}°"),
        ("steering_ratio", f"{p.steering_ratio:.3f}", f"{prior.steering_ratio:.3f}"),
        ("stiffness_factor", f"{adaptation.stiffness_factor:.3f}", "1.000"),
    ]  # fmt: skip
    parts = []
    for key, value, was in cells:
        state = "learnt" if learned[key] else "too little evidence yet"
        parts.append(f"{key} {value} (prior {was}; {state}{'' if valid[key] else ', invalid'})")
    return f"adaptation of {vehicle}: " + ", ".join(parts)


def _stdin_columns(header: list[str]):
    """Canonical key → (column index, file-to-SI factor) of a stdin CSV header."""
    from uahl.data.io import resolve_columns

    schema, mapping = resolve_columns(header, "<stdin>")
    index = {name: i for i, name in enumerate(header)}
    out = {}
    for key in (signals.TIME.key, *signals.INPUT_KEYS):
        factor = 1.0 if schema == "canonical" else signals.BY_KEY[key].to_si
        out[key] = (index[mapping[key]], factor)
    return out


def _number(cells: list[str], i: int) -> float:
    try:
        return float(cells[i])
    except (IndexError, ValueError):
        return math.nan  # a damaged cell: the sensor substitutes the channel


def ragged_tick(sensor, line: int, got: int, want: int):
    """A stdin row with the wrong field count, stepped as a missing sample and flagged
    ``ragged_row`` (the first one also named on stderr)."""
    if not getattr(sensor, "_ragged_named", False):
        click.echo(f"warning: <stdin> line {line}: {got} field(s), the header has {want}: "
                   f"treated as a missing sample (flag ragged_row), never shifted into "
                   f"other columns", err=True)  # fmt: skip
        sensor._ragged_named = True
    est = sensor.step(None)
    est.faults = (*est.faults, "ragged_row")
    return est


@click.command("stream")
@click.argument("sensor_dir", type=click.Path(exists=True, file_okay=False))
@_BACKEND
@_FUSION
@_ONNX_DIR
@_EVERY
def stream_cmd(sensor_dir, backend, fusion, onnx_dir, ml_every):
    """Read CSV rows (header first; ReV-StED or canonical columns) on stdin and write one
    estimate line per row on stdout, flushed, for piping from a logger."""
    from uahl.sensor.stream import ROW_COLUMNS
    from uahl.sensor.stream_checks import StreamChecks

    sensor = _sensor(sensor_dir, backend, fusion, onnx_dir, ml_every)
    reader = csv.reader(sys.stdin)
    header = next(reader, None)
    if header is None:
        raise DataError("no CSV header on stdin", file="<stdin>")
    columns = _stdin_columns([h.strip() for h in header])
    checks = StreamChecks(sensor.dt)
    out = sys.stdout
    out.write(",".join(ROW_COLUMNS) + "\n")
    out.flush()
    for cells in reader:
        if not cells:
            continue
        if len(cells) != len(header):  # a field missing or extra: no cell is in its column
            est = ragged_tick(sensor, reader.line_num, len(cells), len(header))
            out.write(",".join(_line(est.row())) + "\n")
            out.flush()
            continue
        t = _number(cells, columns["time"][0])
        x = [_number(cells, i) * f for i, f in (columns[k] for k in signals.INPUT_KEYS)]
        est = sensor.step(x, t if math.isfinite(t) else None)
        for message in checks.add(t, x):  # units, scales, lags, rate per block
            click.echo(f"warning: {message}", err=True)
        if checks.labels:
            est.faults = (*est.faults, *checks.labels)
        out.write(",".join(_line(est.row())) + "\n")
        out.flush()


@click.command("export")
@click.argument("sensor_dir", type=click.Path(exists=True, file_okay=False))
@click.option(
    "--onnx",
    "onnx_dir",
    required=True,
    type=OutPath("dir"),
    help="Output folder for ml.onnx, fusion_DF.onnx and onnx.json.",
)
def export_cmd(sensor_dir, onnx_dir):
    """Export the sensor's ML model (static window) and DF net as ONNX."""
    from uahl.sensor import load
    from uahl.sensor.onnx_export import export_onnx

    out = export_onnx(load(sensor_dir, baselines=False), onnx_dir)
    click.echo(f"ONNX export → {Path(out)}: " + ", ".join(sorted(p.name for p in out.iterdir())))


COMMANDS = [run_cmd, stream_cmd, export_cmd]
