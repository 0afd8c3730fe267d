"""VMM-1 / VMM-2 quality on a simulated benchmark (test split) and on the real sample.

    .venv/bin/python bench/eval_vmm_quality.py [--hours 1.0] [--seed 0] [--data DIR]
        [--figure docs/figures/physics_hypothesis1.png]

Procedure (what a user without the true parameters would do): seeded scenario split
70:10:20 (uahl.data.splits); identify r_s, l_r, C_f, C_r on the training scenarios;
fit VMM-2's R on train and Q on validation for both measurement variants; report MAE,
MSE, MaxE (deg) on the test scenarios overall and in Table 2's conditions, plus
Hypothesis 1 on the test scenarios. The real sample: identified on itself (20 s only).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from uahl.data.io import load_dataset, read_recording
from uahl.data.splits import split_scenarios
from uahl.physics.api import vmm_outputs, vmm_quality
from uahl.physics.hypothesis import hypothesis1, hypothesis1_figure, vmm1_residuals
from uahl.physics.identification import IdentificationConfig, identify
from uahl.physics.noise import fit_vmm2
from uahl.physics.quality import errors_deg, format_table
from uahl.physics.vmm1 import vmm1
from uahl.signals import IDX

SHARED = Path(os.environ.get("UAHL_SHARED", Path(__file__).parents[2] / "shared"))
SAMPLE = SHARED / "data" / "revsted-sample" / "OBD_Sample.csv"


MAX_VALID_BETA = np.deg2rad(45.0)


def uncertainty_spearman(recs, outs) -> dict[str, float]:
    """Spearman rank correlation of each VMM uncertainty with its model's |error|."""
    truth = np.concatenate([r.target for r in recs])
    cat = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    e1, e2 = np.abs(cat["beta_vm1"] - truth), np.abs(cat["beta_vm2"] - truth)
    return {
        "delta_vm1": float(spearmanr(cat["delta_vm1"], e1).statistic),
        "delta_vm2": float(spearmanr(cat["delta_vm2"], e2).statistic),
        "delta_vm2_adaptive": float(spearmanr(cat["delta_vm2_adaptive"], e2).statistic),
    }


def scenario_recordings(recordings, ids):
    by_id = {sc.scenario_id: rec for rec in recordings for sc in rec.scenarios}
    return [by_id[i].scenario(i) for i in ids]


def drop_spun(recs, label: str):
    """Scenarios whose reference β exceeds 45° (the car spun: no sideslip sensor case)."""
    kept = [r for r in recs if np.max(np.abs(r.target)) <= MAX_VALID_BETA]
    for r in recs:
        if r not in kept:
            worst = np.rad2deg(np.max(np.abs(r.target)))
            print(f"{label}: left out {r.name} (max |β| = {worst:.0f}°)")
    return kept


def evaluate(train, val, test, label: str, figure: str | None = None) -> None:
    t0 = time.perf_counter()
    ident = identify(train, config=IdentificationConfig(n_boot=50))
    print(f"\n== {label}: identification on {sum(len(r) for r in train)} training samples")
    print(ident.report())
    params = ident.params
    fit = fit_vmm2(params, train, val)
    print(f"VMM-2 validation MAE (deg): {fit.validation_mae_deg} -> "
          f"{fit.model.config.measurement}")  # fmt: skip
    results = {}
    for name, model in fit.variants.items():
        n = model.noise
        # posterior weight on β̃: K_ββ = (P R⁻¹)_ββ = P_ββ / R_ββ for H = I and diagonal R
        gain = np.median(np.concatenate([o.var_beta for o in model.run_batch(
            [r.inputs for r in val])])) / n.r[0]  # fmt: skip
        bound = n.procedure.get("at_lower_bound") or "none"
        print(f"  {name:<13} R = diag({n.r[0]:.3g}, {n.r[2]:.3g}), Q = diag({n.q[0]:.3g}, "
              f"{n.q[2]:.3g}) (SI, per step); at lower bound: {bound}; "
              f"median gain on β̃ {gain:.2g}")  # fmt: skip
        outs = vmm_outputs(test, params, model)
        q = vmm_quality(test, outs)
        if not results:
            results["VMM-1"] = q["VMM-1"]
        results[f"VMM-2 ({name})"] = q["VMM-2"]
        rho = uncertainty_spearman(test, outs)
        print("  Spearman(δ, |e|) on test: " + ", ".join(f"{k} {v:.3f}" for k, v in rho.items()))
    print(f"test: {sum(len(r) for r in test)} samples, {len(test)} scenarios")
    print(format_table(results))
    parts = []
    for rec in test:
        o = vmm1(rec.inputs, params)
        parts.append(vmm1_residuals(rec.target, o.beta, rec.inputs[:, IDX["yaw_rate"]], o.yaw_rate))
    h = hypothesis1(
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] for p in parts]),
        segments=[len(r) for r in test],
    )
    print(h.summary())
    if figure:
        e_yaw, e_beta = (np.concatenate([p[i] for p in parts]) for i in (0, 1))
        print(f"wrote {hypothesis1_figure(e_yaw, e_beta, h, figure)}")
    print(f"({time.perf_counter() - t0:.1f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", type=str, default=None, help="a dataset folder instead")
    ap.add_argument("--figure", type=str, default=None, help="Hypothesis 1 figure (PNG)")
    args = ap.parse_args()
    if args.data:
        recordings = load_dataset(args.data)
    else:
        from uahl.simulate import BenchmarkConfig, generate_benchmark

        t0 = time.perf_counter()
        recordings = generate_benchmark(
            BenchmarkConfig.preset("default", hours=args.hours, seed=args.seed)
        )
        print(f"simulated {args.hours} h of the default mix in {time.perf_counter() - t0:.0f} s")
    split = split_scenarios(recordings, seed=args.seed)
    train, val, test = (
        scenario_recordings(recordings, ids) for ids in (split.train, split.validation, split.test)
    )
    label = (
        f"dataset {args.data} (split seed {args.seed})"
        if args.data
        else f"simulated benchmark ({args.hours} h, seed {args.seed})"
    )
    evaluate(train, val, test, label + ", all test scenarios", args.figure)
    kept = [drop_spun(r, n) for r, n in ((train, "train"), (val, "val"), (test, "test"))]
    if any(len(k) < len(r) for k, r in zip(kept, (train, val, test), strict=True)):
        evaluate(*kept, label + ", spun scenarios left out")
    else:
        print("\n(no scenario with reference |β| > 45°: nothing to leave out)")
    if SAMPLE.exists():
        real_sample(read_recording(SAMPLE))
    else:
        print(f"\n(real sample not found at {SAMPLE}; set UAHL_SHARED)")


def variant_errors(params, train, val, test, label: str) -> dict:
    """VMM-1 and every fitted VMM-2 variant on ``test``, VMM-2 fitted on train/val."""
    fit = fit_vmm2(params, train, val)
    truth = np.concatenate([r.target for r in test])
    vs = np.concatenate([r.inputs[:, IDX["speedometer"]] for r in test])
    ay = np.concatenate([r.inputs[:, IDX["lateral_acceleration"]] for r in test])
    results = {}
    for name, model in fit.variants.items():
        outs = vmm_outputs(test, params, model)
        if not results:
            beta1 = np.concatenate([o["beta_vm1"] for o in outs])
            results[f"VMM-1 {label}"] = errors_deg(truth, beta1, vs, ay)
        beta2 = np.concatenate([o["beta_vm2"] for o in outs])
        results[f"VMM-2 ({name}) {label}"] = errors_deg(truth, beta2, vs, ay)
        rho = uncertainty_spearman(test, outs)
        print(f"  {label} {name}: Spearman(δ, |e|) "
              + ", ".join(f"{k} {v:.3f}" for k, v in rho.items()))  # fmt: skip
    print(f"{label}: VMM-2 validation MAE (deg) {fit.validation_mae_deg} -> "
          f"{fit.model.config.measurement}")  # fmt: skip
    return results


def real_sample(rec) -> None:
    """Identified on the whole 20 s; VMM-2 noise on its first 70 %; scored on all of it,
    with the identified steering offset θ_0 applied and with θ_0 = 0 (the models before
    the offset was applied)."""
    from uahl.physics.api import split_for_fit

    ident = identify([rec], config=IdentificationConfig(n_boot=50))
    tr, va, how = split_for_fit([rec])
    print(f"\n== real sample ({how}; parameters identified on the whole 20 s)")
    print(ident.report())
    results = {}
    for label, params in (
        ("[θ0]", ident.params),
        ("[θ0=0]", ident.params.with_(steering_offset=0.0)),
    ):
        results.update(variant_errors(params, tr, va, [rec], label))
    print(format_table(results))


if __name__ == "__main__":
    main()
