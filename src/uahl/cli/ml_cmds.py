"""``uahl train`` and ``uahl predict`` (thin: the logic is in :mod:`uahl.ml.pipeline`)."""

from __future__ import annotations

import os
from pathlib import Path

import click

from uahl.cli._options import SPLIT_OPTION, OutPath
from uahl.ml.registry import MODEL_NAMES


@click.command("train")
@click.argument("data", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--model", type=click.Choice(MODEL_NAMES), default="informer_star", show_default=True
)
@click.option(
    "--preset",
    type=click.Choice(["compact", "paper"]),
    default="compact",
    show_default=True,
    help="paper: d=512, H=8, lr 1e-4, batch 128, 20 epochs on every window; "
    "compact: d=64, H=4 on every 50th window, at most 5 epochs.",
)
@click.option(
    "--out",
    "out_dir",
    type=OutPath("dir"),
    required=True,
    help="Checkpoint folder (model.safetensors, config.json, normalizer.json, "
    "train_log.csv, split.json, last/).",
)
@click.option("--epochs", type=click.IntRange(min=1), default=None)
@click.option("--batch-size", type=click.IntRange(min=1), default=None)
@click.option("--lr", "learning_rate", type=click.FloatRange(min=0, min_open=True), default=None)
@click.option("--seed", type=int, default=None, help="One seed for split, weights, order.")
@click.option(
    "--stride",
    "train_stride",
    type=click.IntRange(min=1),
    default=None,
    help="Use every N-th training window.",
)
@click.option("--patience", type=click.IntRange(min=1), default=None)
@click.option(
    "--checkpoint-every",
    type=click.IntRange(min=0),
    default=None,
    help="Also save the resume state every N steps.",
)
@SPLIT_OPTION
@click.option(
    "--attention",
    type=click.Choice(["prob", "full"]),
    default=None,
    help="Informer attention (default: prob, the paper's ProbSparse).",
)
@click.option(
    "--output",
    type=click.Choice(["student_t", "point"]),
    default=None,
    help="Output head: student_t (NLL, gives δ_ml) or point (MSE). Default: informer_star "
    "student_t, the others point (the paper's).",
)
@click.option("--resume", is_flag=True, help="Continue from OUT/last exactly where it stopped.")
@click.option("--device", default=None, help="cpu or cuda[:i] (default: cuda if available).")
@click.option("--no-progress", is_flag=True)
def train_cmd(
    data,
    model,
    preset,
    out_dir,
    epochs,
    batch_size,
    learning_rate,
    seed,
    train_stride,
    patience,
    checkpoint_every,
    split_file,
    attention,
    output,
    resume,
    device,
    no_progress,
):
    """Train MODEL on the dataset folder DATA (a manifest.json folder or CSV/Parquet files).

    Data-parallel: torchrun --nproc_per_node 2 --no-python uahl train DATA --out DIR …
    """
    from uahl.ml.pipeline import train_on_folder

    train_overrides = {
        k: v
        for k, v in {
            "epochs": epochs,
            "batch_size": batch_size,
            "learning_rate": learning_rate,
            "seed": seed,
            "train_stride": train_stride,
            "patience": patience,
            "checkpoint_every": checkpoint_every,
        }.items()
        if v is not None
    }
    if no_progress:
        train_overrides["progress"] = False
    model_overrides = {"attention": attention} if attention and model.startswith("informer") else {}
    if output is not None:
        model_overrides["output"] = output
    result = train_on_folder(
        data,
        out_dir,
        model=model,
        preset=preset,
        split_file=split_file,
        model_overrides=model_overrides,
        train_overrides=train_overrides,
        resume=resume,
        device=device,
        echo=click.echo if int(os.environ.get("RANK", "0")) == 0 else None,
    )
    if int(os.environ.get("RANK", "0")) != 0:
        return  # under torchrun, one summary
    best = result.history[result.best_epoch - 1] if result.history else None
    click.echo(
        f"{model}: {len(result.history)} epoch(s) in {result.train_seconds:.1f} s; best epoch "
        f"{result.best_epoch} (val loss {result.best_val_loss:.4f}"
        + (f", val MAE {best['val_mae_deg']:.3f} deg" if best else "")
        + f"); checkpoint {out_dir}"
    )


@click.command("predict")
@click.argument("checkpoint", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("data", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--out",
    "out_file",
    type=OutPath("file"),
    required=True,
    help="CSV: recording, scenario_id, row, time, beta_ml_deg, delta_ml_deg2, …",
)
@click.option(
    "--scenarios",
    type=click.Choice(["all", "train", "validation", "test", "fusion_fit", "fusion_check"]),
    default="all",
    show_default=True,
    help="Which scenarios (split of the checkpoint).",
)
@click.option("--batch-size", type=click.IntRange(min=1), default=512, show_default=True)
def predict_cmd(checkpoint, data, out_file, scenarios, batch_size):
    """β (deg) and δ_ml (deg², clipped at 1) at t = L for every window of DATA."""
    from uahl.ml.pipeline import predict_folder

    frame = predict_folder(checkpoint, data, out_file, scenarios=scenarios, batch_size=batch_size)
    click.echo(f"wrote {out_file} ({len(frame)} rows)")


COMMANDS: list[click.Command] = [train_cmd, predict_cmd]
