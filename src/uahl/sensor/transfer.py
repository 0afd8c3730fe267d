"""A fitted sensor moved to another car (``uahl fit DATA --init SENSOR_DIR``).

The paper leaves the transfer to other vehicles open; the steps here are the ones
``bench/bench_transfer.py`` measures (docs/transfer.md):

(b) **physics re-identified on the target car's onboard data** (no β): the steering ratio
    and offset from ``identify`` on DATA's training and validation scenarios, with the
    target car's wheelbase, mass and the rest from ``--vehicle`` (a preset, or a file and
    the generic prior); VMM-1 / VMM-2 run on these parameters with the source sensor's
    noise; the ML model and the fusions stay as they are, but the ML variance is scaled
    by how much more the ML model disagrees with the re-identified VMM-2 on the target's
    onboard data than it did on the source's (:mod:`uahl.sensor.ml_trust`; no β needed),
    so that the fusions lean on the physics where the ML model does not transfer; at a
    scale of ``ML_FREE_SCALE`` or more the output becomes the best ML-free fusion on the
    source's fusion-check (an EF that trusts VMM-2 blends the ML model in by VMM-2's δ,
    which no ML scale reaches);
(c) ``finetune_minutes = k`` > 0: the fusions (EF, DF, GF) refitted on k minutes of the
    target car **with β** (whole scenarios of the training and validation part, in a
    seeded order, alternately to fusion-fit and fusion-check), and the output chosen
    again on the target's fusion-check minutes;
(d) ``finetune_ml``: before (c), the ML model fine-tuned on the same k minutes (the
    source normaliser kept, a few epochs at a small learning rate).

The source's test scenarios are never touched; the target's split is written beside the
sensor as usual, its test part the scenarios that (b)–(d) did not use.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from uahl.config import Config, Constraints, Interval
from uahl.data.recording import Recording
from uahl.data.splits import SplitManifest, scenarios_of, split_scenarios, write_split
from uahl.data.windows import WindowDataset
from uahl.errors import DataError
from uahl.sensor.bundle import SensorBundle, load, save


@dataclass(frozen=True)
class TransferConfig(Config):
    """What (b)–(d) use (module docstring)."""

    finetune_minutes: float = 0.0
    finetune_ml: bool = False
    ml_epochs: int = 3
    ml_learning_rate: float = 1e-4
    ml_batch_size: int = 64
    ml_stride: int = 2
    """Every N-th window of the k minutes trains the ML model."""
    fusion_stride: int = 1
    seed: int = 0

    _constraints: ClassVar[Constraints] = {
        "finetune_minutes": [Interval(float, 0.0, None)],
        "finetune_ml": [bool],
        "ml_epochs": [Interval(int, 1, None)],
        "ml_learning_rate": [Interval(float, 0.0, None, closed="neither")],
        "ml_batch_size": [Interval(int, 1, None)],
        "ml_stride": [Interval(int, 1, None)],
        "fusion_stride": [Interval(int, 1, None)],
        "seed": [Interval(int, 0, None)],
    }

    def _check(self) -> None:
        if self.finetune_ml and self.finetune_minutes <= 0:
            from uahl.errors import ConfigError

            raise ConfigError("fine-tuning the ML model needs finetune_minutes > 0 (the k "
                              "minutes with β it trains on)")  # fmt: skip


def onboard_only(recordings: Sequence[Recording]) -> list[Recording]:
    """The recordings without β (what a car without a reference sensor records)."""
    return [Recording(name=r.name, time=r.time, inputs=r.inputs, scenarios=r.scenarios,
                      source=r.source) for r in recordings]  # fmt: skip


def first_minutes(split: SplitManifest, minutes: float, seed: int) -> list[str]:
    """Whole training / validation scenarios, in a seeded order, until ``minutes`` of
    driving are reached (the last one completes it)."""
    pool = [*split.train, *split.validation]
    order = np.random.default_rng(seed).permutation(len(pool))
    chosen, total = [], 0.0
    for i in order:
        if total >= minutes * 60.0:
            break
        chosen.append(pool[i])
        total += split.durations.get(pool[i], 0.0)
    return chosen


def reidentify(bundle: SensorBundle, recordings: Sequence[Recording], vehicle,
               echo: Callable[[str], None]) -> dict:
    """(b): r_s and θ_0 from the onboard signals, the rest from ``vehicle``; VMM-2 keeps
    its noise. Returns what was identified (for the manifest)."""
    from uahl.physics.identification import identify

    ident = identify(onboard_only(recordings), vehicle.params, vehicle=vehicle.name,
                     prior_fields=vehicle.supplied_by_prior)
    for line in ident.used_lines():
        echo("  " + line)
    bundle.params = ident.params
    bundle.vmm2 = bundle.vmm2.with_(params=ident.params)
    return {e.name: [e.value, e.low, e.high] for e in ident.estimates.values()}


def ml_trust_check(bundle: SensorBundle, recordings: Sequence[Recording], source: dict | None,
                   echo: Callable[[str], None], stride: int = 4) -> dict:  # fmt: skip
    """Scale the ML variance by how much more the ML model and the re-identified VMM-2
    disagree on the target's onboard data than on the source's D_f
    (:mod:`uahl.sensor.ml_trust`); every ``stride``-th window. Returns the record."""
    from uahl.sensor.fit import components
    from uahl.sensor.ml_trust import disagreement_by_condition, pooled, variance_scale

    if source is None:
        echo("  the source sensor has no ML/VMM-2 disagreement reference (fitted by an "
             "earlier version): the ML variance is left unscaled")  # fmt: skip
        bundle.ml_variance_scale = 1.0
        return {"scale": 1.0, "reason": "no reference in the source sensor"}
    bundle.ml_variance_scale = 1.0  # measure the model as it is
    target = pooled([disagreement_by_condition(c)
                     for c in components(bundle, onboard_only(recordings), stride=stride)])
    out = variance_scale(source, target)
    bundle.ml_variance_scale = out["scale"]
    ratio = "–" if out["ratio"] is None else f"{out['ratio']:.2f}"
    echo(f"  ML vs VMM-2 on the target car: mean square gap {ratio} × the source's in "
         f"conditions {out['conditions']}; ML variance × {out['scale']:.3g}")  # fmt: skip
    return {**out, "target": target, "source": source, "stride": stride}


ML_FREE_SCALE = 10.0
"""An ML variance scale at which (b) takes the ML model out of the output: the ML/VMM-2
gap an order of magnitude beyond the source's. The Smart's model on the Golf and the
Sprinter: × 275 (docs/transfer.md)."""


def ml_free_output(bundle: SensorBundle, echo: Callable[[str], None]) -> dict:
    """(b) with an ML model that does not transfer: the output becomes the fusion that
    reads no ML column with the lowest CRPS on the source's fusion-check (the choice the
    source's fit recorded; its single VMMs are among them). Returns the record."""
    scores = ((bundle.manifest.get("choices") or {}).get("sensor_output") or {}).get(
        "check_scores", {})
    ml_columns = {"beta_ml", "delta_ml", "variance_ml", "beta_gap"}
    free = [n for n, f in bundle.fusions.items()
            if n in scores and scores[n].get("eligible", True)
            and not ml_columns & set(f.columns)]  # fmt: skip
    if not free:
        echo("  no ML-free fusion with a check score in the source sensor: the output stays "
             f"{bundle.default_fusion}")  # fmt: skip
        return {"chosen": bundle.default_fusion, "reason": "no ML-free candidate"}
    chosen = min(free, key=lambda n: (scores[n]["crps_deg"], scores[n]["mae_deg"]))
    was, bundle.default_fusion = bundle.default_fusion, chosen
    echo(f"  the ML model does not transfer (variance × ≥ {ML_FREE_SCALE:g}): the output is "
         f"{bundle.fusions[chosen].display} instead of {bundle.fusions[was].display}")
    return {"chosen": chosen, "was": was, "candidates": free,
            "rule": f"ML variance scale >= {ML_FREE_SCALE:g}: the ML-free fusion with the "
                    "lowest source fusion-check CRPS"}  # fmt: skip


def finetune_ml(bundle: SensorBundle, recordings: Sequence[Recording], config: TransferConfig,
                echo: Callable[[str], None]) -> dict:  # fmt: skip
    """(d): a few epochs of the model's own loss on the k minutes (source normaliser)."""
    w = bundle.window
    ds = WindowDataset(list(recordings), encoder_length=w.encoder_length,
                       context_length=w.context_length, forecast_length=w.forecast_length,
                       normalizer=bundle.normalizer, stride=config.ml_stride)  # fmt: skip
    if len(ds) == 0:
        raise DataError("no ML windows in the fine-tuning minutes (scenarios too short)")
    model = bundle.ml_model
    model.train()
    torch.manual_seed(config.seed)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.ml_learning_rate)
    losses = []
    for _epoch in range(config.ml_epochs):
        total = 0.0
        for idx in torch.randperm(len(ds)).split(config.ml_batch_size):
            batch = ds.get_batch(idx)
            loss = model.sample_losses(model(batch), batch["y"]).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / len(ds))
    model.eval()
    echo(f"  fine-tuned {bundle.ml_name} on {len(ds)} windows, {config.ml_epochs} epochs: "
         f"loss {losses[0]:.4g} → {losses[-1]:.4g}")  # fmt: skip
    return {"windows": len(ds), "epochs": config.ml_epochs, "loss": losses,
            "learning_rate": config.ml_learning_rate}  # fmt: skip


def refit_fusions(bundle: SensorBundle, recordings: Sequence[Recording], ids: list[str],
                  config: TransferConfig, echo: Callable[[str], None]) -> dict:  # fmt: skip
    """(c): EF, DF, GF (no ablations) on the k minutes, alternately fit / check."""
    from uahl.sensor.fit import FitConfig, _uncertainty_key, fit_fusions, fusion_data

    fit_ids, check_ids = ids[0::2], ids[1::2]
    if not check_ids:
        raise DataError(f"{len(ids)} scenario(s) in the fine-tuning minutes: need two or "
                        "more (fusion-fit and fusion-check)")  # fmt: skip
    fit_recs, check_recs = scenarios_of(recordings, fit_ids), scenarios_of(recordings, check_ids)
    key, has_adaptive = _uncertainty_key(bundle, fit_recs, bundle.uncertainty_key)
    d_fit = fusion_data(bundle, fit_recs, stride=config.fusion_stride)
    d_check = fusion_data(bundle, check_recs, stride=config.fusion_stride)
    other = None
    if has_adaptive:
        other = "delta_vm2_paper" if key == "delta_vm2_adaptive" else "delta_vm2_adaptive"
    fusions, choices = fit_fusions(d_fit, d_check, FitConfig(seed=config.seed, ablations=False),
                                   other_delta=other)
    echo(f"  refitted {', '.join(fusions)} on {len(d_fit)} windows, checked on {len(d_check)}")
    bundle.fusions = {**bundle.fusions, **fusions}
    # The output chosen again, on the target's own fusion-check minutes.
    bundle.default_fusion = choices["sensor_output"]["chosen"]
    bundle.manifest = {**bundle.manifest, "choices": {
        **(bundle.manifest.get("choices") or {}), "sensor_output": choices["sensor_output"]}}
    echo("  output: " + choices["sensor_output"]["display"] + " (lowest check CRPS on the "
         "target car)")  # fmt: skip
    return {"fusion_fit_windows": len(d_fit), "fusion_check_windows": len(d_check), **choices}


def transfer_sensor(init_dir: str | Path, recordings: Sequence[Recording],
                    out_dir: str | Path, vehicle, config: TransferConfig | None = None, *,
                    split: SplitManifest | None = None,
                    echo: Callable[[str], None] = print) -> SensorBundle:  # fmt: skip
    """Steps (b)–(d) (module docstring) from the sensor in ``init_dir`` to ``out_dir``."""
    config = config or TransferConfig()
    recordings = list(recordings)
    bundle = load(init_dir)
    split = split or split_scenarios(recordings, seed=config.seed)
    source_car = bundle.manifest.get("vehicle") or {}
    echo(f"  from the sensor in {init_dir} (fitted on "
         f"{source_car.get('name', 'smart_fortwo')}) to {vehicle.name}: " + vehicle.note)
    pool = scenarios_of(recordings, [*split.train, *split.validation])
    record = {"init": str(init_dir), "source_vehicle": source_car.get("name"),
              "identified_onboard": reidentify(bundle, pool, vehicle, echo),
              "config": config.to_dict()}  # fmt: skip
    used: list[str] = []
    if config.finetune_minutes > 0:
        used = first_minutes(split, config.finetune_minutes, config.seed)
        minutes = sum(split.durations.get(s, 0.0) for s in used) / 60.0
        record["finetune_scenarios"], record["finetune_minutes_used"] = used, minutes
        echo(f"  {minutes:.1f} min of the target car with β ({len(used)} scenarios)")
        if config.finetune_ml:
            record["ml_finetune"] = finetune_ml(bundle, scenarios_of(recordings, used),
                                                config, echo)
    # Measured after any fine-tuning, on the onboard data the fine-tuning did not see
    # (all of the pool when it used it all).
    unseen = [s for s in [*split.train, *split.validation] if s not in set(used)]
    reference = (bundle.manifest.get("fusion_data") or {}).get("ml_vmm2_disagreement")
    record["ml_trust"] = ml_trust_check(
        bundle, scenarios_of(recordings, unseen) if unseen else pool, reference, echo)
    if config.finetune_minutes > 0:
        record["fusions"] = refit_fusions(bundle, recordings, used, config, echo)
    elif bundle.ml_variance_scale >= ML_FREE_SCALE:
        record["output"] = ml_free_output(bundle, echo)
    bundle.manifest = {**bundle.manifest, "vehicle": vehicle.to_dict(), "transfer": record}
    bundle.adaptation = {}
    save(bundle, out_dir)
    rest = [s for s in [*split.train, *split.validation] if s not in set(used)]
    write_split(Path(out_dir) / "split.json", SplitManifest(
        train=used, validation=rest, test=list(split.test), seed=split.seed,
        durations=split.durations, maneuvers=split.maneuvers, method="transfer"))
    return bundle

