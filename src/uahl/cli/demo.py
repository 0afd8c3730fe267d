"""``uahl demo``: the whole pipeline on the embedded default benchmark."""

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
    help="Output folder: data/, sensor/, training/, report/.",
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
    "--workers", type=click.IntRange(1), default=2, show_default=True,
    help="Processes for the simulator and the fusion fits.",
)
@click.option(
    "--epochs",
    type=click.IntRange(1),
    default=3,  # = uahl.demo.DemoConfig.epochs (imported lazily: it pulls in torch)
    show_default=True,
    help="Epochs of every ML model (one budget for Table 1).",
)
@click.option(
    "--train-stride",
    type=click.IntRange(1),
    default=25,  # = DemoConfig.train_stride
    show_default=True,
    help="Every N-th training window, for every ML model.",
)
@click.option(
    "--eval-stride",
    type=click.IntRange(1),
    default=5,  # = DemoConfig.eval_stride
    show_default=True,
    help="Score every N-th test window.",
)
@click.option(
    "--ml-candidates",
    default=None,
    help="Networks tried as the ML component beside Informer* (comma list, or none; "
    "default: DemoConfig's), each with a Student-t head; the sensor keeps the one of the "
    "lowest validation MAE.",
)
@click.option("--no-baselines", is_flag=True, help="Skip training the Table 1 baselines.")
@click.option("--no-progress", is_flag=True, help="No progress bars.")
def demo(
    out_dir: Path,
    benchmark: str,
    hours: float | None,
    seed: int,
    workers: int,
    epochs: int,
    train_stride: int,
    eval_stride: int,
    ml_candidates: str | None,
    no_baselines: bool,
    no_progress: bool,
) -> None:
    """Simulate the benchmark, fit the sensor and the baselines, write the report.

    Prints Tables 1-3 and the uncertainty scores; leaves the sensor in OUT/sensor/.
    """
    from uahl.cli._options import model_list
    from uahl.demo import DemoConfig, run_demo

    run_demo(
        DemoConfig(
            out_dir=out_dir,
            benchmark=benchmark,
            hours=hours,
            seed=seed,
            workers=workers,
            epochs=epochs,
            train_stride=train_stride,
            eval_stride=eval_stride,
            progress=not no_progress,
            **({"baselines": ()} if no_baselines else {}),
            **({} if ml_candidates is None
               else {"ml_candidates": model_list(ml_candidates, "--ml-candidates")}),
        ),
        echo=click.echo,
    )


COMMANDS.append(demo)
