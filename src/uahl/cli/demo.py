"""``uahl demo``: the main job on the embedded default benchmark."""

from pathlib import Path

import click

from uahl.cli._options import OutPath

COMMANDS: list[click.Command] = []


@click.command()
@click.option(
    "--out",
    "out_dir",
    type=OutPath("dir"),
    default=Path("uahl-demo"),
    show_default=True,
    help="Output folder.",
)
@click.option(
    "--benchmark",
    type=click.Choice(["default", "small"]),
    default="default",
    show_default=True,
    help="Simulator preset: default ≈5 h, small ≈4 min of data.",
)
@click.option("--hours", type=float, default=None, help="Override the benchmark duration.")
@click.option("--seed", type=int, default=0, show_default=True, help="One seed for everything.")
@click.option(
    "--workers", type=click.IntRange(1), default=2, show_default=True, help="Simulator processes."
)
@click.option(
    "--epochs",
    type=click.IntRange(1),
    default=None,
    help="Override the compact preset's 5 ML epochs (about 30 s each on 2 idle cores).",
)
@click.option("--no-progress", is_flag=True, help="No progress bars.")
def demo(
    out_dir: Path,
    benchmark: str,
    hours: float | None,
    seed: int,
    workers: int,
    epochs: int | None,
    no_progress: bool,
) -> None:
    """Simulate the benchmark, run VMM-1/VMM-2 and Informer*, print Tables 1-2.

    Says which stages of the paper are not in the package yet.
    """
    from uahl.demo import DemoConfig, run_demo

    run_demo(
        DemoConfig(out_dir=out_dir, benchmark=benchmark, hours=hours, seed=seed,
                   workers=workers, epochs=epochs, progress=not no_progress),
        echo=click.echo,
    )  # fmt: skip


COMMANDS.append(demo)
