"""Whole-recording entry points of the model-based branch, used by the CLI and the fusion.

``vmm_outputs`` gives the fusion inputs h = [β_vm1, δ_vm1, β_vm2, δ_vm2] (SI) for a batch of
recordings; ``vmm_frame`` the same for one recording in file units; ``vmm_quality`` the
VMM accuracy table (Table 1/2 style); ``split_for_fit`` the train/validation recordings
for fitting VMM-2's noise.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from uahl.data.recording import Recording
from uahl.errors import DataError
from uahl.physics.params import VehicleParams
from uahl.physics.quality import errors_deg
from uahl.physics.vmm1 import vmm1
from uahl.physics.vmm2 import Vmm2
from uahl.signals import DEG, IDX

OUTPUT_KEYS = ("beta_vm1", "delta_vm1", "beta_vm2", "delta_vm2", "delta_vm2_adaptive")


def vmm_outputs(
    recordings: Sequence[Recording], params: VehicleParams, model: Vmm2
) -> list[dict[str, np.ndarray]]:
    """Per recording: β_vm1 (rad), δ_vm1 (rad/s), β_vm2 (rad), δ_vm2 = P_ββ (rad²), and
    δ_vm2_adaptive (rad², :meth:`Vmm2.delta_adaptive`: P_ββ scaled by the innovations).

    VMM-2 runs batched over all recordings at once, each at its measured sample period
    (:meth:`Vmm2.for_period`).
    """
    out2 = model.run_batch([r.inputs for r in recordings], [r.stored_period for r in recordings])
    result = []
    for rec, o2 in zip(recordings, out2, strict=True):
        o1 = vmm1(rec.inputs, params)
        at_rate = model.for_period(p) if (p := rec.stored_period) is not None else model
        result.append(
            {
                "beta_vm1": o1.beta,
                "delta_vm1": o1.delta,
                "beta_vm2": o2.beta,
                "delta_vm2": o2.delta,
                "delta_vm2_adaptive": at_rate.delta_adaptive(rec.inputs, o2),
            }
        )
    return result


def vmm_frame(rec: Recording, outputs: dict[str, np.ndarray]) -> pd.DataFrame:
    """One recording's VMM outputs in file units: deg, deg/s, deg² (δ_vm2_adaptive too)."""
    frame = pd.DataFrame(
        {
            "time": rec.time,
            "beta_vm1_deg": outputs["beta_vm1"] / DEG,
            "delta_vm1_deg_s": outputs["delta_vm1"] / DEG,
            "beta_vm2_deg": outputs["beta_vm2"] / DEG,
            "delta_vm2_deg2": outputs["delta_vm2"] / DEG**2,
        }
    )
    if "delta_vm2_adaptive" in outputs:
        frame["delta_vm2_adaptive_deg2"] = outputs["delta_vm2_adaptive"] / DEG**2
    if rec.has_target:
        frame["beta_true_deg"] = rec.target / DEG
    return frame


def vmm_quality(
    recordings: Sequence[Recording], outputs: Sequence[dict[str, np.ndarray]]
) -> dict[str, dict[str, dict[str, float]]]:
    """MAE/MSE/MaxE (deg) of VMM-1 and VMM-2, overall and in Table 2's conditions."""
    if not all(r.has_target for r in recordings):
        raise DataError("quality figures need ground-truth β in every recording")
    truth = np.concatenate([r.target for r in recordings])
    vs = np.concatenate([r.inputs[:, IDX["speedometer"]] for r in recordings])
    ay = np.concatenate([r.inputs[:, IDX["lateral_acceleration"]] for r in recordings])
    return {
        name: errors_deg(truth, np.concatenate([o[key] for o in outputs]), vs, ay)
        for name, key in (("VMM-1", "beta_vm1"), ("VMM-2", "beta_vm2"))
    }


def split_for_fit(
    recordings: Sequence[Recording],
    train_ids: Sequence[str] | None = None,
    validation_ids: Sequence[str] | None = None,
    *,
    seed: int = 0,
) -> tuple[list[Recording], list[Recording], str]:
    """Train and validation scenario recordings, and how they were chosen.

    Given ids: those scenarios. Otherwise the project's seeded scenario split
    (:func:`uahl.data.splits.split_scenarios`); with fewer than two scenarios in all (a
    single short file), the first 70 % of each recording trains and the rest validates.
    """
    from uahl.data.splits import split_scenarios

    scenarios = {sc.scenario_id: (rec, sc) for rec in recordings for sc in rec.scenarios}
    if train_ids is None or validation_ids is None:
        if len(scenarios) >= 2:
            split = split_scenarios(list(recordings), seed=seed)
            train_ids, validation_ids = split.train, split.validation
            how = f"scenario split 70:10:20 (seed {seed}): train → R, validation → Q"
        else:
            train, val = [], []
            for rec in recordings:
                cut = int(0.7 * len(rec))
                if cut < 10 or len(rec) - cut < 10:
                    raise DataError("recording too short to fit VMM-2's noise", file=rec.source)
                train.append(rec.slice(0, cut, name=f"{rec.name}[train]"))
                val.append(rec.slice(cut, len(rec), name=f"{rec.name}[validation]"))
            return train, val, "single scenario: first 70 % → R, last 30 % → Q"
    else:
        how = "given split: train → R, validation → Q"
    missing = [s for s in (*train_ids, *validation_ids) if s not in scenarios]
    if missing:
        raise DataError(f"scenario id(s) not in the data: {missing[:5]}")

    def pick(ids: Sequence[str]) -> list[Recording]:
        return [scenarios[s][0].scenario(s) for s in ids]

    train, val = pick(train_ids), pick(validation_ids)
    if not train or not val:
        raise DataError("need at least one training and one validation scenario")
    return train, val, how
