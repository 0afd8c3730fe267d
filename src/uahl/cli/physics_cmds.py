"""CLI commands of the model-based branch: ``identify``, ``vmm2-fit``, ``vmm``, ``hypothesis1``.

Thin: every command loads data, calls a function of :mod:`uahl.physics` and prints or
writes its result (atomically). Units at this edge: deg, deg/s, km/h.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from uahl.cli._options import OutPath, output_file
from uahl.cli._vehicle import VEHICLE_OPTION, chosen_params

COMMANDS: list[click.Command] = []


def _load(data: str):
    from uahl.data.io import load_dataset, read_recording

    path = Path(data)
    return load_dataset(path) if path.is_dir() else [read_recording(path)]


def _params(path: str | None):
    from uahl.physics.params import VehicleParams

    # A bad file is a DataError/ConfigError from the loader itself (uahl.config).
    return VehicleParams() if path is None else VehicleParams.load(path)


_DATA = click.argument("data", type=click.Path(exists=True, dir_okay=True))
_PARAMS = click.option(
    "--params", "params_file", type=click.Path(exists=True, dir_okay=False), default=None,
    help="Vehicle parameters JSON (from `uahl identify`); default: Smart Fortwo.",
)  # fmt: skip


@click.command()
@_DATA
@_PARAMS
@VEHICLE_OPTION
@click.option("--out", type=OutPath("file"), default=None, help="Write params JSON.")
@click.option("--n-boot", type=click.IntRange(10), default=100, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
def identify(data: str, params_file: str | None, vehicle: str | None, out: str | None,
             n_boot: int, seed: int) -> None:  # fmt: skip
    """Identify the steering ratio (onboard signals) and, with ground-truth β, l_r, C_f, C_r.

    DATA is a ReV-StED/canonical file or a dataset folder. Only r_s / wheelbase is
    observable onboard: the car (--vehicle, the folder's manifest, or the announced
    default) gives the wheelbase. Prints estimates with 95 % block-bootstrap confidence
    intervals and which parameters the data determined, the car gave or the prior
    supplied; --out writes a file that --params accepts.
    """
    from uahl.physics.identification import IdentificationConfig
    from uahl.physics.identification import identify as run

    choice, params = chosen_params(vehicle, params_file, data)
    result = run(_load(data), params, IdentificationConfig(n_boot=n_boot, seed=seed),
                 vehicle=choice.name, prior_fields=choice.supplied_by_prior)
    click.echo(result.report())
    if out:
        result.params.save(out)
        click.echo(f"wrote {out}")


@click.command("vmm2-fit")
@_DATA
@_PARAMS
@VEHICLE_OPTION
@click.option("--out", type=OutPath("file"), required=True, help="Model JSON.")
@click.option(
    "--objective", type=click.Choice(["mse", "nll"]), default="mse", show_default=True,
    help="Q minimises validation β MSE (needs β) or the innovation NLL (onboard only).",
)  # fmt: skip
@click.option(
    "--split", "split_file", type=click.Path(exists=True, dir_okay=False), default=None,
    help="Split JSON (uahl.data.splits); default: the seeded scenario split.",
)  # fmt: skip
@click.option("--seed", type=int, default=0, show_default=True)
def vmm2_fit(
    data: str, params_file: str | None, vehicle: str | None, out: str, objective: str,
    split_file: str | None, seed: int,
) -> None:
    """Estimate VMM-2's R (train) and Q (validation), choose the measurement, save the model."""
    from uahl.physics.api import split_for_fit
    from uahl.physics.noise import fit_vmm2

    recordings = _load(data)
    train_ids = val_ids = None
    if split_file:
        from uahl.data.splits import read_split

        split = read_split(split_file)
        train_ids, val_ids = split.train, split.validation
    train, val, how = split_for_fit(recordings, train_ids, val_ids, seed=seed)
    _, params = chosen_params(vehicle, params_file, data)
    fit = fit_vmm2(params, train, val, objective=objective)
    for name, mae in fit.validation_mae_deg.items():
        n = fit.variants[name].noise
        click.echo(f"validation MAE {name:<13} {mae:.4f} deg  (q_beta {n.q[0]:.3g}, "
                   f"R_beta {n.r[0]:.3g} rad²)")  # fmt: skip
    click.echo(f"chosen measurement: {fit.model.config.measurement} ({how})")
    noise = fit.model.noise
    click.echo(f"Q = diag({noise.q[0]:.3g}, {noise.q[2]:.3g}), R = diag({noise.r[0]:.3g}, "
               f"{noise.r[2]:.3g}) (SI, per step)")  # fmt: skip
    if "q_beta" in noise.procedure.get("at_lower_bound", []):
        click.echo(
            "note: q_beta is at its search's lower bound: the filter trusts the model and "
            "all but ignores the β̃ measurement (both variants then give almost the same β)"
        )
    fit.model.save(out)
    click.echo(f"wrote {out}")


@click.command()
@_DATA
@_PARAMS
@click.option(
    "--model", "model_file", type=click.Path(exists=True, dir_okay=False), default=None,
    help="VMM-2 model JSON (from `uahl vmm2-fit`); default: data-sheet noise, --params.",
)  # fmt: skip
@click.option(
    "--out", type=OutPath("file_or_dir"), default=None,
    help="Output file (.csv/.parquet) for one recording, or a folder for a dataset.",
)  # fmt: skip
def vmm(data: str, params_file: str | None, model_file: str | None, out: str | None) -> None:
    """Run VMM-1 and VMM-2: write β_vm1, δ_vm1, β_vm2, δ_vm2; print their errors if β exists."""
    from uahl.atomic import atomic_path
    from uahl.physics.api import vmm_frame, vmm_outputs, vmm_quality
    from uahl.physics.quality import format_table
    from uahl.physics.vmm2 import Vmm2

    recordings = _load(data)
    params = _params(params_file)
    if model_file:
        model = Vmm2.load(model_file)
        if params_file:
            model = model.with_(params=params)
        params = model.params
    else:
        model = Vmm2(params)
        click.echo("note: no --model; VMM-2 uses data-sheet noise (fit one with vmm2-fit)")
    outputs = vmm_outputs(recordings, params, model)
    if out:
        target = Path(out)
        for rec, o in zip(recordings, outputs, strict=True):
            path = output_file(target, f"{rec.name}_vmm.csv", many=len(recordings) > 1)
            frame = vmm_frame(rec, o)
            with atomic_path(path) as tmp:
                if path.suffix.lower() == ".parquet":
                    frame.to_parquet(tmp, index=False)
                else:
                    frame.to_csv(tmp, index=False)
            click.echo(f"wrote {path}")
    if all(r.has_target for r in recordings):
        click.echo(format_table(vmm_quality(recordings, outputs)))


@click.command()
@_DATA
@_PARAMS
@click.option("--figure", type=OutPath("file"), default=None, help="PNG path.")
@click.option("--json", "json_out", type=OutPath("file"), default=None)
def hypothesis1(data: str, params_file: str | None, figure: str | None, json_out: str | None):
    """Hypothesis 1: correlation of VMM-1's yaw-rate and sideslip residuals (needs β)."""
    import numpy as np

    from uahl.atomic import write_text_atomic
    from uahl.errors import DataError
    from uahl.physics.hypothesis import hypothesis1 as run
    from uahl.physics.hypothesis import hypothesis1_figure, vmm1_residuals
    from uahl.physics.vmm1 import vmm1 as run_vmm1
    from uahl.signals import IDX

    recordings = _load(data)
    if not all(r.has_target for r in recordings):
        raise DataError("hypothesis1 needs ground-truth β in every recording")
    params = _params(params_file)
    parts = []
    for rec in recordings:
        o = run_vmm1(rec.inputs, params)
        parts.append(vmm1_residuals(rec.target, o.beta, rec.inputs[:, IDX["yaw_rate"]], o.yaw_rate))
    e_yaw = np.concatenate([p[0] for p in parts])
    e_beta = np.concatenate([p[1] for p in parts])
    result = run(e_yaw, e_beta, segments=[len(r) for r in recordings])
    click.echo(result.summary())
    if figure:
        click.echo(f"wrote {hypothesis1_figure(e_yaw, e_beta, result, figure)}")
    if json_out:
        write_text_atomic(json_out, json.dumps(result.to_dict(), indent=2) + "\n")
        click.echo(f"wrote {json_out}")


COMMANDS.extend([identify, vmm2_fit, vmm, hypothesis1])
