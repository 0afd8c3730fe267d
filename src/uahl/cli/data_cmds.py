"""``uahl data ...``: inspect, convert and split recordings (thin wrappers, logic in uahl.data)."""

from __future__ import annotations

from pathlib import Path

import click

from uahl.data import io
from uahl.data.inspect import inspect_file
from uahl.data.splits import split_scenarios, write_split
from uahl.errors import UahlError


@click.group("data")
def data() -> None:
    """Recording files: inspect, convert between CSV/Parquet and schemas, split."""


@data.command("inspect")
@click.argument("file", type=click.Path(path_type=Path))
def inspect_cmd(file: Path) -> None:
    """Print duration, rate, channel ranges, gaps and problems of FILE.

    On a dataset folder: its Table 2 condition shares next to ReV-StED's.
    Exits with status 2 and a one-line error when the file would not load as it is.
    """
    if file.is_dir():
        from uahl.data.conditions import condition_shares, shares_table

        click.echo(shares_table(condition_shares(io.load_dataset(file)), file.name))
        return
    report = inspect_file(file)
    click.echo(report.to_text())
    if report.error is not None:
        raise report.error


@data.command("convert")
@click.argument("source", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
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
def convert_cmd(source: Path, target: Path, fill_gaps: bool, schema: str) -> None:
    """Read SOURCE (ReV-StED or canonical, CSV or Parquet) and write TARGET.

    The output format follows TARGET's suffix (.csv or .parquet); written atomically.
    """
    rec = io.read_recording(source, fill_gaps=fill_gaps)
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
@click.argument("output", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--seed", type=int, default=0, show_default=True)
def split_cmd(dataset: Path, output: Path, seed: int) -> None:
    """Split the scenarios of DATASET 70/10/20 by duration and write the OUTPUT manifest."""
    recordings = io.load_dataset(dataset)
    split = split_scenarios(recordings, seed=seed)
    try:
        write_split(output, split)
    except OSError as exc:
        raise UahlError(f"cannot write {output}: {exc.strerror or exc}") from exc
    total = sum(split.durations.values())
    parts = ", ".join(
        f"{name} {len(getattr(split, name))} ({split.duration(name) / total:.1%})"
        for name in ("train", "validation", "test")
    )
    click.echo(f"wrote {output}: {parts} of {total:.1f} s")


COMMANDS: list[click.Command] = [data]
