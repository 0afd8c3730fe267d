"""Vehicle-log options and commands: ``--map/--dbc/--gaps`` for any command reading a
recording, ``uahl data map-template`` and ``uahl data log-example`` (logic in
:mod:`uahl.data.vehicle_logs`)."""

from __future__ import annotations

from pathlib import Path

import click

from uahl.atomic import atomic_path
from uahl.cli._options import OutPath
from uahl.data.vehicle_logs.sources import is_vehicle_log
from uahl.errors import DataError, UahlError


def vehicle_log_options(command):
    """Add ``--map``, ``--dbc`` and ``--gaps`` (keyword arguments ``channel_map``, ``dbc``,
    ``gaps``) to a command that reads a recording file; pass them to :func:`read_input`."""
    path = click.Path(exists=False, dir_okay=False, path_type=Path)
    options = [
        click.option("--map", "channel_map", type=path, default=None,
                     help="TOML channel map for an MDF4/BLF/ASC vehicle log "
                          "(docs/vehicle-logs.md)."),
        click.option("--dbc", type=path, default=None,
                     help="The car's DBC file, to decode a BLF/ASC CAN log."),
        click.option("--gaps", type=click.Choice(["error", "split"]), default="error",
                     show_default=True,
                     help="A vehicle log's signal gaps (bus-off): refuse the file, or cut "
                          "the gaps out (one scenario per part)."),
    ]  # fmt: skip
    for option in reversed(options):
        command = option(command)
    return command


def read_input(path: Path, channel_map: Path | None, dbc: Path | None, gaps: str = "error",
               **read_kwargs):  # fmt: skip
    """The recording of any input file: a vehicle log through its map, else CSV/Parquet."""
    from uahl.data.vehicle_logs import load_recording

    return load_recording(path, channel_map=channel_map, dbc=dbc, gaps=gaps, **read_kwargs)


def inspect_vehicle_log(path: Path, channel_map: Path | None, dbc: Path | None,
                        gaps: str) -> None:  # fmt: skip
    """``uahl data inspect LOG --map``: the sync report, the channels and the verdict."""
    import numpy as np

    from uahl import signals
    from uahl.data import validate
    from uahl.data.vehicle_logs import read_vehicle_log

    if channel_map is None or not is_vehicle_log(path):
        read_input(path, channel_map, dbc, gaps)  # raises the reason
    rec, report = read_vehicle_log(path, channel_map=channel_map, dbc=dbc, gaps="split")
    click.echo(report.to_text())
    click.echo(f"recording {len(rec)} rows, {rec.duration:.3f} s, {len(rec.scenarios)} "
               f"part(s), target {'yes' if rec.has_target else 'no'}")  # fmt: skip
    click.echo("channels  (SI)")
    for key in (*signals.INPUT_KEYS, *((signals.TARGET.key,) if rec.has_target else ())):
        v = rec.channel(key)
        unit = "kPa" if key == "brake_pressure" else signals.BY_KEY[key].si_unit
        click.echo(f"  {key:<22} {unit:<12} min {np.min(v):>11.4g}  "
                   f"max {np.max(v):>11.4g}  mean {np.mean(v):>11.4g}")  # fmt: skip
    click.echo(f"physics   {validate.physics_ratios(rec.inputs).to_text()}")
    if report.cut and gaps == "error":
        click.echo("verdict   does NOT load as it is (gaps; --gaps split cuts them out)")
        raise DataError(f"{len(report.cut)} gap(s) where a signal has no current sample; "
                        f"use --gaps split", file=str(path))  # fmt: skip
    click.echo("verdict   loads")


@click.command("map-template")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--dbc", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The car's DBC file (BLF/ASC logs).")  # fmt: skip
@click.option("--out", type=OutPath("file"), default=None,
              help="Write the guessed map here (default: print it).")  # fmt: skip
def map_template_cmd(file: Path, dbc: Path | None, out: Path | None) -> None:
    """List the signals of a vehicle log FILE (units, rates) and guess its channel map.

    Guesses come from signal names and vehicle physics (yaw rate vs steering and lateral
    acceleration signs, speedometer vs wheel-speed ratio); confirm every line.
    """
    from uahl.data.vehicle_logs.template import map_template

    template = map_template(file, dbc)
    click.echo(template.listing())
    if out is None:
        click.echo()
        click.echo(template.to_toml())
        return
    try:
        with atomic_path(out) as tmp:
            tmp.write_text(template.to_toml())
    except OSError as exc:
        raise UahlError(f"cannot write {out}: {exc.strerror or exc}") from exc
    found = sum(k in template.entries for k in template.comments)
    click.echo(f"wrote {out} ({found} of {len(template.comments)} channels guessed)")


@click.command("log-example")
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--from", "source", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="A recording (ReV-StED/canonical CSV/Parquet) to log "
                                 "instead of the synthetic drive.")  # fmt: skip
@click.option("--seconds", type=click.FloatRange(min=2.0), default=30.0, show_default=True,
              help="Length of the synthetic drive (or the first seconds of --from).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--bus-off", type=(float, float), default=None,
              help="START DURATION (s after the start) of a bus-off: no frames then.")
def log_example_cmd(out_dir: Path, source: Path | None, seconds: float, seed: int,
                    bus_off: tuple[float, float] | None) -> None:  # fmt: skip
    """Write an example car's DBC, channel map and MDF4/BLF/ASC logs to OUT_DIR."""
    from uahl.data import io
    from uahl.data.vehicle_logs.example import example_recording, write_example_logs

    if source is None:
        rec = example_recording(seconds, seed=seed)
    else:
        rec = io.read_recording(source)
        rec = rec.slice(0, min(len(rec), int(seconds * rec.sample_rate) + 1))
    for path in write_example_logs(rec, out_dir, seed=seed, bus_off=bus_off).values():
        click.echo(f"wrote {path}")


#: Registered on the ``data`` group by :mod:`uahl.cli.data_cmds`.
VEHICLE_LOG_COMMANDS: list[click.Command] = [map_template_cmd, log_example_cmd]
