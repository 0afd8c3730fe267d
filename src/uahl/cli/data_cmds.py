"""``uahl data ...``: inspect, convert and split recordings (thin wrappers, logic in uahl.data)."""

from __future__ import annotations

import functools
from pathlib import Path

import click

from uahl.cli._options import SPLIT_METHODS, OutPath
from uahl.cli.vehicle_log_cmds import (
    VEHICLE_LOG_COMMANDS,
    inspect_vehicle_log,
    is_vehicle_log,
    read_input,
    vehicle_log_options,
)
from uahl.data import io, resample
from uahl.data.inspect import inspect_file
from uahl.data.splits import split_scenarios, write_split
from uahl.errors import ConfigError, UahlError


@click.group("data")
def data() -> None:
    """Recording files: inspect, convert between CSV/Parquet and schemas, split."""


@data.command("inspect")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--sensor", "sensor_dir", type=click.Path(exists=True, file_okay=False,
              path_type=Path), default=None,
              help="A sensor folder: also test each channel against the range it was "
                   "trained on.")  # fmt: skip
@vehicle_log_options
def inspect_cmd(file: Path, sensor_dir: Path | None, channel_map: Path | None, dbc: Path | None,
                gaps: str) -> None:  # fmt: skip
    """Print duration, rate, channel ranges, gaps and problems of FILE.

    Names a channel that cannot be the signal a sensor was trained on (constant, only two
    values such as a brake switch, with --sensor: far outside its training range).
    On a dataset folder: its Table 2 condition shares and its envelope (steering, β,
    a_y, yaw rate, speed) next to ReV-StED's.
    Exits with status 2 and a one-line error when the file would not load as it is.
    """
    if file.is_dir():
        from uahl.data.conditions import condition_shares, shares_table
        from uahl.data.inspect import envelope, envelope_table

        recordings = io.load_dataset(file)
        click.echo(shares_table(condition_shares(recordings), file.name))
        click.echo(envelope_table(envelope(recordings), file.name))
        return
    if channel_map is not None or is_vehicle_log(file):  # docs/vehicle-logs.md
        return inspect_vehicle_log(file, channel_map, dbc, gaps)
    normalizer = None
    if sensor_dir is not None:
        from uahl.data.windows import Normalizer

        normalizer = Normalizer.load(sensor_dir / "ml" / "normalizer.json")
    report = inspect_file(file, normalizer=normalizer)
    click.echo(report.to_text())
    if report.error is not None:
        raise report.error


SHIFT_OPTION = click.option(
    "--shift", "shifts", multiple=True, metavar="CHANNEL=SECONDS",
    help="Correct a stated clock offset: read CHANNEL (a canonical key, or sideslip for the "
    "reference) SECONDS later (positive: it comes late). Repeatable.")


def shifted(rec, shifts):
    """``rec`` with the ``--shift`` offsets corrected (:mod:`uahl.data.shift`)."""
    from uahl.data.shift import parse_shift, shift_channels

    return shift_channels(rec, dict(parse_shift(s) for s in shifts))


def shift_for_a_file(callback):
    """``--shift`` on a command whose FILE may be a FOLDER (``uahl run``): passed on for
    a FILE; for a FOLDER left out, and refused in one line when given (each drive of a
    folder is read on its own)."""

    @functools.wraps(callback)
    def command(*args, shifts=(), **kwargs):
        if Path(kwargs["file"]).is_dir():
            if shifts:
                raise ConfigError(f"--shift corrects a stated offset of one FILE; "
                                  f"{kwargs['file']} is a folder")  # fmt: skip
            return callback(*args, **kwargs)
        return callback(*args, shifts=shifts, **kwargs)

    return SHIFT_OPTION(command)


@data.command("check")
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@SHIFT_OPTION
@vehicle_log_options
def check_cmd(file: Path, shifts, channel_map, dbc, gaps) -> None:
    """Print every consistency and timing check of FILE with its measured value and
    tolerance: units, signs and scales between the channels (a_y vs v·yaw rate, the rear
    track, speedometer vs wheels, the steering ratio), the lags between tied signals and
    the sample rate. Exits with status 2 when a check fails."""
    from uahl.data.check_report import check_recording

    if is_vehicle_log(file):
        rec = read_input(file, channel_map, dbc, gaps, as_logged=True)
    else:
        rec = io.read_as_logged(file, physics_checks=False)
    report = check_recording(shifted(rec, shifts))
    click.echo(report.to_text())
    if report.refused or report.failed:
        raise UahlError(f"{file}: {len(report.failed)} check(s) outside their tolerance"
                        + (" (refused when read)" if report.refused else ""))


@data.command("convert")
@click.argument("source", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("target", type=OutPath("file"))
@click.option(
    "--fill-gaps",
    is_flag=True,
    help="Linearly interpolate time gaps (up to 1 s) onto the regular grid before writing.",
)
@click.option(
    "--schema",
    type=click.Choice(["canonical", "revsted"]),
    default="canonical",
    show_default=True,
    help="canonical: SI columns named by the signal keys; revsted: dataset names and units.",
)
@click.option(
    "--resample",
    "rate_hz",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Put the recording on a regular grid at this rate (Hz), each grid time taking the "
    "closest preceding sample (uahl.data.resample).",
)
@SHIFT_OPTION
@vehicle_log_options
def convert_cmd(
    source: Path,
    target: Path,
    fill_gaps: bool,
    schema: str,
    rate_hz: float | None,
    shifts,
    channel_map,
    dbc,
    gaps,
) -> None:
    """Read SOURCE (ReV-StED or canonical, CSV or Parquet) and write TARGET.

    The output format follows TARGET's suffix (.csv or .parquet); written atomically
    (an existing TARGET is replaced; a folder is refused, see uahl.cli._options).
    SOURCE may be an MDF4/BLF/ASC vehicle log read through --map (and --dbc).
    """
    rec = shifted(read_input(source, channel_map, dbc, gaps, fill_gaps=fill_gaps), shifts)
    if rate_hz is not None:
        rec, _ = resample(rec, rate_hz)
    for note in rec.notes:
        click.echo(f"note: {note}")
    writer = io.write_canonical if schema == "canonical" else io.write_revsted
    try:
        writer(rec, target)
    except OSError as exc:
        raise UahlError(f"cannot write {target}: {exc.strerror or exc}") from exc
    filled = int(rec.extra["gap_filled"].sum()) if "gap_filled" in rec.extra else 0
    note = f", {filled} gap row(s) interpolated" if filled else ""
    click.echo(f"wrote {target} ({len(rec)} rows, {schema} schema{note})")


@data.command("split")
@click.argument("dataset", type=click.Path(file_okay=False, path_type=Path))
@click.argument("output", type=OutPath("file"))
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--split",
    "method",
    type=click.Choice(SPLIT_METHODS),
    default=None,
    help="time-continuous: recordings in index order cut 70/10/20 (ReV-StED's protocol), "
    "printed as pieces; scenario: whole scenarios 70/10/20 by duration, stratified, seeded. "
    "Default: time-continuous for the seven ReVSTED_recording_N files, else scenario.",
)
@click.option("--every-maneuver", is_flag=True,
              help="Scenario split: every maneuver with at least three scenarios gets one in "
              "train, validation and test (and, with two validation scenarios, one in each "
              "fusion half), so that the fusions see it.")
def split_cmd(dataset: Path, output: Path, seed: int, method: str | None,
              every_maneuver: bool) -> None:  # fmt: skip
    """Split DATASET and write the OUTPUT manifest (the method's name is printed)."""
    from uahl.data import continuous

    choice = continuous.choose(dataset, method)
    click.echo(choice.describe())
    if choice.method == continuous.TIME_CONTINUOUS:
        recordings = continuous.load_in_index_order(dataset)
        for note in (f"{r.name}: {n}" for r in recordings for n in r.notes):
            click.echo(f"note: {note}")
        split = continuous.split_time_continuous(recordings)
        _write_split(output, split)
        click.echo(continuous.pieces_table(split))
        click.echo(f"wrote {output}")
        return
    split = split_scenarios(io.load_dataset(dataset), seed=seed, every_maneuver=every_maneuver)
    _write_split(output, split)
    total = sum(split.durations.values())
    parts = ", ".join(
        f"{name} {len(getattr(split, name))} ({split.duration(name) / total:.1%})"
        for name in ("train", "validation", "test")
    )
    click.echo(f"wrote {output}: {parts} of {total:.1f} s")


def _write_split(output: Path, split) -> None:
    try:
        write_split(output, split)
    except OSError as exc:
        raise UahlError(f"cannot write {output}: {exc.strerror or exc}") from exc


for _command in VEHICLE_LOG_COMMANDS:
    data.add_command(_command)

COMMANDS: list[click.Command] = [data]
