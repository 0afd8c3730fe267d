"""``uahl run SENSOR_DIR FOLDER --out DIR``: a fleet of drives (logic in
:mod:`uahl.evaluation.fleet`).

:func:`fleet_mode` decorates ``uahl run``'s callback: it adds ``--glob``, ``--workers``,
``--scheduler`` and ``--resume`` and sends a FOLDER to :func:`run_fleet_command`; a FILE
goes on to the command as before. :class:`RunOut` is ``--out``: a file for one FILE, a
folder for a FOLDER (the FILE argument is eager, so it is known when ``--out`` is read).
"""

from __future__ import annotations

import functools
from pathlib import Path

import click

from uahl.cli._options import OutPath
from uahl.errors import ConfigError

#: Exit status when some drives failed (each is in summary.csv with its error).
EXIT_SOME_FAILED = 1


class RunOut(OutPath):
    """``uahl run --out``: checked as a file (``OutPath("file")``) for one FILE and as a
    folder (``OutPath("dir")``) for a FOLDER of drives."""

    def __init__(self) -> None:
        super().__init__("file")

    def convert(self, value, param, ctx):  # noqa: ANN001
        source = None if ctx is None else ctx.params.get("file")
        kind = "dir" if source is not None and Path(source).is_dir() else "file"
        return OutPath(kind).convert(value, param, ctx)


_OPTIONS = [
    click.option("--glob", "pattern", default=None, metavar="PATTERN",
                 help="With a FOLDER: the drives, a glob below it ('*.mf4', '**/*.csv'; "
                      "default: every CSV, Parquet, MF4, BLF and ASC file in it)."),
    click.option("--workers", type=click.IntRange(1), default=None,
                 help="With a FOLDER: local processes, each loading the sensor once "
                      "[default: the cores]."),
    click.option("--scheduler", default=None, metavar="ADDRESS",
                 help="With a FOLDER: replay on a Dask cluster (tcp://host:8786; needs "
                      "uahl[fleet]) instead of local processes."),
    click.option("--resume", is_flag=True,
                 help="With a FOLDER: skip the drives already done in --out with the same "
                      "sensor, settings and file."),
]  # fmt: skip


def fleet_mode(callback):
    """Add the fleet options to ``uahl run``'s callback and dispatch a FOLDER."""

    @functools.wraps(callback)
    def run(*args, pattern, workers, scheduler, resume, **kwargs):
        if Path(kwargs["file"]).is_dir():
            return run_fleet_command(pattern=pattern, workers=workers, scheduler=scheduler,
                                     resume=resume, **kwargs)  # fmt: skip
        given = [name for name, value in (("--glob", pattern), ("--workers", workers),
                                          ("--scheduler", scheduler), ("--resume", resume))
                 if value]  # fmt: skip
        if given:
            raise ConfigError(f"{', '.join(given)} apply to a FOLDER of drives; "
                              f"{kwargs['file']} is one file")  # fmt: skip
        return callback(*args, **kwargs)

    for option in reversed(_OPTIONS):
        run = option(run)
    return run


def run_fleet_command(*, sensor_dir, file, out_file, strict, adapt, save_adaptation, backend,
                      fusion, onnx_dir, ml_every, channel_map, dbc, gaps, pattern, workers,
                      scheduler, resume) -> None:  # fmt: skip
    """Replay every drive of the folder ``file`` into the folder ``out_file``; print the
    table; exit 1 when some drives failed."""
    from uahl.evaluation.fleet import run_fleet
    from uahl.evaluation.fleet_records import format_table
    from uahl.evaluation.fleet_settings import ReadOptions, SensorSpec

    if save_adaptation:
        raise ConfigError("--save-adaptation keeps one drive's learning; with a FOLDER each "
                          "drive starts from SENSOR_DIR's state (run the drives one by one "
                          "to carry it on)")  # fmt: skip
    spec = SensorSpec(str(sensor_dir), backend=backend, fusion=fusion,
                      onnx_dir=None if onnx_dir is None else str(onnx_dir),
                      ml_every=ml_every, adapt=adapt)  # fmt: skip
    options = ReadOptions(strict=strict,
                          channel_map=None if channel_map is None else str(channel_map),
                          dbc=None if dbc is None else str(dbc), gaps=gaps)  # fmt: skip
    where = f"the Dask cluster at {scheduler}" if scheduler else None
    click.echo(f"uahl run: the drives of {file} → {out_file}/ (fusion {fusion or 'default'}, "
               f"backend {backend}{', on ' + where if where else ''})")  # fmt: skip
    try:
        fleet = run_fleet(file, out_file, spec, options, pattern=pattern, workers=workers,
                          scheduler=scheduler, resume=resume)  # fmt: skip
    except KeyboardInterrupt:
        click.echo(f"stopped: the drives done so far are in {Path(out_file) / 'summary.csv'}; "
                   f"the same command with --resume goes on from there", err=True)  # fmt: skip
        raise
    click.echo(format_table(fleet.results))
    click.echo(f"wrote {sum(r.ok for r in fleet.results)} drive(s) to {out_file}/ and "
               f"{fleet.summary_path}")  # fmt: skip
    if fleet.failed:
        click.echo(f"{len(fleet.failed)} drive(s) failed (their errors: {fleet.summary_path})",
                   err=True)  # fmt: skip
        click.get_current_context().exit(EXIT_SOME_FAILED)
