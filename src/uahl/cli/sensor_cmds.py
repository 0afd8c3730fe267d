"""``uahl fit``, ``uahl evaluate``, ``uahl reproduce`` (thin: the logic is in
:mod:`uahl.sensor.fit`, :mod:`uahl.evaluation.run` and :mod:`uahl.demo`)."""

from __future__ import annotations

import os
from pathlib import Path

import click

from uahl.cli._options import SPLIT_OPTION, OutPath
from uahl.cli._vehicle import VEHICLE_OPTION
from uahl.ml.registry import BASELINES, MODEL_NAMES

COMMANDS: list[click.Command] = []


def _trust_prior() -> float:
    from uahl.sensor.ml_trust import PRIOR_S  # lazily: uahl.sensor imports torch

    return PRIOR_S


@click.command("fit")
@click.argument("data", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=OutPath("dir"),
    required=True,
    help="Sensor folder (JSON + safetensors).",
)
@click.option(
    "--preset",
    type=click.Choice(["compact", "paper"]),
    default="compact",
    show_default=True,
    help="ML sizes and training budget.",
)
@SPLIT_OPTION
@click.option(
    "--ml-model",
    type=click.Choice(MODEL_NAMES),
    default="informer_star",
    show_default=True,
    help="The sensor's ML component (given a Student-t head).",
)
@click.option(
    "--ml-candidates",
    default="none",
    show_default=True,
    help="Further networks tried as the ML component (comma list), each with a Student-t "
    "head on the same budget; the one of the lowest MAE against the reference on the "
    "validation split is kept.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--epochs", type=click.IntRange(1), default=None, help="Epochs of every model.")
@click.option(
    "--train-stride",
    type=click.IntRange(1),
    default=None,
    help="Every N-th training window, for every model.",
)
@click.option(
    "--baselines",
    default="none",
    show_default=True,
    help="Baselines to train with the same budget: none, all or a comma list.",
)
@click.option(
    "--fusion-stride",
    type=click.IntRange(1),
    default=1,
    show_default=True,
    help="Every N-th fusion-fit / fusion-check window enters D_f.",
)
@VEHICLE_OPTION
@click.option(
    "--init", "init_dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Start from this fitted sensor (another car's): re-identify the physics on DATA's "
    "onboard signals (no β needed), keep its ML model and fusions.",
)
@click.option(
    "--finetune-minutes", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
    help="With --init: refit the fusions on this many minutes of DATA with β.",
)
@click.option(
    "--finetune-ml", is_flag=True,
    help="With --init and --finetune-minutes: fine-tune the ML model on the same minutes.",
)
@click.option(
    "--ml-trust-prior", type=click.FloatRange(min=0.0, min_open=True), default=_trust_prior,
    show_default="uahl.sensor.ml_trust.PRIOR_S, 2 s",
    help="Seconds of prior of the online ML trust (the drive's ML/VMM-2 disagreement "
    "against D_f's scales the ML variance before every fusion).",
)
@click.option("--no-ml-trust", is_flag=True, help="A sensor without the online ML trust.")
@click.option("--workers", type=click.IntRange(min=1), default=min(2, os.cpu_count() or 1),
              show_default=True,
              help="Processes for the fusion fits (the fitted fusions do not depend on it).")
@click.option("--resume", is_flag=True, help="Continue interrupted trainings.")
@click.option("--no-progress", is_flag=True)
def fit(
    data: Path,
    out_dir: Path,
    preset: str,
    split_file,
    ml_model: str,
    ml_candidates: str,
    seed: int,
    epochs,
    train_stride,
    baselines: str,
    fusion_stride: int,
    vehicle: str | None,
    init_dir: Path | None,
    finetune_minutes: float,
    finetune_ml: bool,
    ml_trust_prior: float,
    no_ml_trust: bool,
    workers: int,
    resume: bool,
    no_progress: bool,
) -> None:
    """Split, identify, fit VMM-2, train the ML model, build D_f, fit EF / DF / GF.

    Prints the car (--vehicle, the data's manifest, or the announced default) and the
    vehicle parameters used (identified, given, or from the generic prior)."""
    from uahl.data.continuous import prepare as prepare_split
    from uahl.errors import ConfigError
    from uahl.evaluation.run import load_data
    from uahl.sensor.fit import FitConfig, fit_sensor
    from uahl.simulate.vehicle_choice import choose_vehicle

    names = {"none": (), "all": BASELINES}.get(baselines)
    if names is None:
        names = tuple(b.strip() for b in baselines.split(",") if b.strip())
        if not set(names) <= set(BASELINES):
            raise ConfigError(f"--baselines: unknown {sorted(set(names) - set(BASELINES))}")
    from uahl.cli._options import model_list

    config = FitConfig(
        preset=preset,
        ml_model=ml_model,
        ml_candidates=model_list(ml_candidates, "--ml-candidates"),
        seed=seed,
        epochs=epochs,
        train_stride=train_stride,
        baselines=names,
        fusion_stride=fusion_stride,
        ml_trust_prior_s=None if no_ml_trust else ml_trust_prior,
        progress=not no_progress,
        workers=workers,
    )
    car = choose_vehicle(vehicle, data)
    chosen = prepare_split(data, split_file, load_scenario_data=load_data)
    click.echo(chosen.choice.describe())
    if init_dir is not None or finetune_minutes or finetune_ml:
        _transfer(init_dir, chosen, out_dir, car, finetune_minutes, finetune_ml, seed)
        return
    _, report = fit_sensor(
        chosen.recordings, out_dir, config, split=chosen.split, resume=resume, echo=click.echo,
        vehicle=car,
    )
    click.echo(f"wrote the sensor to {out_dir} (stages [s]: {report.timings_s})")


def _transfer(init_dir, chosen, out_dir, car, minutes: float, ml: bool, seed: int) -> None:
    """``fit --init``: the sensor of another car moved to this one (uahl.sensor.transfer)."""
    from uahl.errors import ConfigError
    from uahl.sensor.transfer import TransferConfig, transfer_sensor

    if init_dir is None:
        raise ConfigError("--finetune-minutes / --finetune-ml start from a fitted sensor: "
                          "add --init SENSOR_DIR")  # fmt: skip
    config = TransferConfig(finetune_minutes=minutes, finetune_ml=ml, seed=seed)
    transfer_sensor(init_dir, chosen.recordings, out_dir, car, config, split=chosen.split,
                    echo=click.echo)
    click.echo(f"wrote the sensor to {out_dir} (from {init_dir})")


@click.command("evaluate")
@click.argument("sensor_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("data", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--scenarios",
    default="test",
    show_default=True,
    help="A split of the sensor's split.json (test, validation, …) or all. "
    "Data without the sensor's scenarios (a real file) is scored whole.",
)
@click.option(
    "--report",
    "report_dir",
    type=OutPath("dir"),
    default=Path("uahl-report"),
    show_default=True,
)
@click.option(
    "--stride",
    type=click.IntRange(1),
    default=1,
    show_default=True,
    help="Score every N-th window.",
)
@click.option(
    "--protocol",
    type=click.Choice(["revsted-ssa-1"]),
    default=None,
    help="Also score every estimator as the public benchmark does: causal runs over the "
    "time-continuous test pieces of DATA, RMSE/MAE/P95/MaxE gated at 5 km/h and by speed "
    "(tables.json 'protocol', a report section beside the published scores).",
)
@click.option(
    "--export-predictions",
    "export_dir",
    type=OutPath("dir"),
    default=None,
    help="With --protocol: HDF5 prediction files per test recording (beta_deg), the "
    "streaming sensor's in DIR, each estimator's in DIR/NAME (needs uahl[protocol]).",
)
@click.option(
    "--reference-shift",
    "reference_shift",
    type=click.FloatRange(-5.0, 5.0),
    default=0.0,
    metavar="SECONDS",
    help="Correct a stated clock offset of the reference β: read it SECONDS later "
    "(positive: it comes late) before scoring. The reference's lag after the sensor's "
    "output is measured and flagged outside ±0.2 s either way.",
)
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def evaluate(sensor_dir: Path, data: Path, scenarios: str, report_dir: Path, stride: int,
             protocol: str | None, export_dir: Path | None, reference_shift: float,
             no_progress: bool) -> None:  # fmt: skip
    """Score the sensor, its fusions and baselines: report.md, figures, tables.json.

    Prints (and reports) the lag of the reference β after the sensor's output: a lag
    beyond its tolerance is a clock offset between the reference and the onboard log,
    which --reference-shift corrects."""
    from uahl.errors import ConfigError
    from uahl.evaluation.report import format_tables
    from uahl.evaluation.run import run_evaluation

    if export_dir is not None and protocol is None:
        raise ConfigError("--export-predictions writes the files of a protocol: add "
                          "--protocol revsted-ssa-1")  # fmt: skip
    if reference_shift and protocol is not None:
        raise ConfigError("--reference-shift applies to the window scores, not to a "
                          "protocol's own run: leave out --protocol")  # fmt: skip
    from uahl.progress import Heartbeat

    click.echo(f"evaluate {sensor_dir} on {data}: {scenarios} scenarios, every "
               f"{'' if stride == 1 else f'{stride}th '}window (--stride {stride})")  # fmt: skip
    _warn_distribution(sensor_dir, data, click.echo)
    if protocol is None:  # a bar over the windows scored (a line every 10 s in a log)
        ev = run_evaluation(sensor_dir, data, report_dir, scenarios=scenarios, stride=stride,
                            echo=click.echo, progress=not no_progress,
                            reference_shift_s=reference_shift)  # fmt: skip
    else:
        with Heartbeat(click.echo, "evaluate") as beat:  # a line every 15 s while scoring
            from uahl.evaluation.protocol import evaluate_with_protocol, format_scores

            ev, run = evaluate_with_protocol(sensor_dir, data, report_dir, protocol=protocol,
                                             export_dir=export_dir, scenarios=scenarios,
                                             stride=stride, echo=beat.echo)  # fmt: skip
    if protocol is not None:
        click.echo(format_scores(run))
    click.echo(format_tables(ev))
    click.echo(f"wrote {report_dir / 'report.md'} and {report_dir / 'tables.json'}")


def _warn_distribution(sensor_dir: Path, data: Path, echo) -> None:
    """A warning per channel of a data file that cannot be the trained signal (a brake
    switch where pressures were trained, a dead channel, another unit)."""
    from uahl.data.io import onboard_files, read_as_logged
    from uahl.data.manifest import MANIFEST_NAME
    from uahl.data.validate import check_distribution
    from uahl.data.windows import Normalizer
    from uahl.errors import DataError

    if data.is_dir() and (data / MANIFEST_NAME).is_file():
        return  # a benchmark folder: the data the sensor was fitted on
    files = onboard_files(data) if data.is_dir() else [data]
    normalizer = Normalizer.load(sensor_dir / "ml" / "normalizer.json")
    for file in files:
        try:
            rec = read_as_logged(file, physics_checks=False)
        except DataError:
            continue  # the evaluation's own reading says why
        for finding in check_distribution(rec.inputs, normalizer):
            echo(f"warning: {file.name}: {finding.message} ({finding.label}); its scores "
                 f"do not measure the sensor on the signal it was trained on")  # fmt: skip


@click.command("reproduce")
@click.option(
    "--preset", type=click.Choice(["paper", "compact"]), default="paper", show_default=True
)
@click.option(
    "--out",
    "out_dir",
    type=OutPath("dir"),
    default=Path("uahl-reproduce"),
    show_default=True,
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--workers", type=click.IntRange(1), default=2, show_default=True)
@click.option("--no-progress", is_flag=True)
def reproduce(preset: str, out_dir: Path, seed: int, workers: int, no_progress: bool) -> None:
    """The demo at the paper's sizes (meant for a GPU); rerun to resume."""
    from uahl.demo import DemoConfig, run_demo

    kw = dict(out_dir=out_dir, seed=seed, workers=workers, progress=not no_progress)
    config = DemoConfig.paper(**kw) if preset == "paper" else DemoConfig(resume=True, **kw)
    run_demo(config, echo=click.echo)


COMMANDS += [fit, evaluate, reproduce]
