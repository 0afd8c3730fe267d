"""Transfer to other cars, measured: a Smart-fitted sensor on the Golf and the Sprinter.

    nice -n 10 python bench/bench_transfer.py --out /tmp/uahl-transfer
        [--hours 1] [--seed 5] [--epochs 3] [--train-stride 25] [--minutes 5 15 30]
        [--table docs/transfer_table.md] [--figure docs/figures/transfer.png]

Reduced budget (two CPU cores shared): each car's data is ``--hours`` of the default
mix (seed ``--seed``; ``uahl simulate --hours 1 --seed 5 --vehicle CAR``), each sensor the
compact preset with ``--epochs`` epochs at ``--train-stride``, D_f every 4th window, no
baselines and no ablations, (d)'s fine-tuning on every 10th window of the k minutes,
scores at every 10th test window — the same budget for the source (Smart) sensor and for the
target-trained ceilings. Steps per target car, all scored on the target's held-out test
scenarios (the seeded 70:10:20 split, the same for every step):

(a) the Smart sensor as it is; (b) ``uahl fit DATA --init SMART --vehicle CAR``: physics
re-identified on the target's onboard data (no β), ML and fusions unchanged; (c) plus
``--finetune-minutes k``: the fusions refitted on k minutes with β; (d) plus
``--finetune-ml``: the ML model fine-tuned on the same k minutes; k = ``--minutes``;
ceiling: a sensor fitted on the target car itself (``uahl fit DATA --vehicle CAR``).

Prints (and writes as Markdown) MAE, MaxE and 90 % coverage of the ML component, VMM-1,
VMM-2 and the sensor's output (its default fusion, chosen on fusion-check, named) per
step with the step's ML variance scale (``uahl.sensor.ml_trust``), the load average before
and after, and the wall time of each stage. Everything is cached under ``--out``: a rerun
only adds what is missing.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from uahl.data.io import load_dataset
from uahl.data.splits import scenarios_of, split_scenarios
from uahl.metrics import gaussian_interval, interval_coverage, unit_quantile
from uahl.sensor.bundle import batch_estimates, load
from uahl.sensor.fit import FitConfig, fit_sensor
from uahl.sensor.transfer import TransferConfig, transfer_sensor
from uahl.signals import DEG
from uahl.simulate import benchmark_config, generate_benchmark
from uahl.simulate.vehicle_choice import choose_vehicle

SOURCE = "smart_fortwo"
TARGETS = ("vw_golf", "mercedes_sprinter")
COMPONENTS = (("ML", "beta_ml", "variance_ml"), ("VMM-1", "beta_vm1", None),
              ("VMM-2", "beta_vm2", "delta_vm2"), ("output", "beta", "variance"))
"""The sensor's output is its default fusion (chosen on its fusion-check data); the
table names it and the ML variance scale of the step (uahl.sensor.ml_trust)."""


def _data(out: Path, car: str, hours: float, seed: int):
    folder = out / f"data_{car}"
    if not (folder / "manifest.json").is_file():
        generate_benchmark(benchmark_config("default", car, hours=hours, seed=seed),
                           out_dir=folder, workers=2)
    return folder, load_dataset(folder)


def _fitted(out: Path, car: str, folder: Path, recs, args) -> Path:
    sensor = out / f"sensor_{car}"
    if not (sensor / "manifest.json").is_file():
        config = FitConfig(epochs=args.epochs, train_stride=args.train_stride,
                           fusion_stride=4, ablations=False, progress=False)
        fit_sensor(recs, sensor, config, echo=lambda _m: None, resume=True,
                   vehicle=choose_vehicle(None, folder))
    return sensor


def _transferred(out: Path, source: Path, car: str, folder: Path, recs, minutes: float,
                 ml: bool, ml_stride: int) -> Path:
    name = f"{car}_b" if not minutes else f"{car}_{'d' if ml else 'c'}{minutes:g}"
    sensor = out / f"transfer_{name}"
    if not (sensor / "manifest.json").is_file():
        transfer_sensor(source, recs, sensor, choose_vehicle(None, folder),
                        TransferConfig(finetune_minutes=minutes, finetune_ml=ml,
                                       ml_stride=ml_stride),
                        echo=lambda _m: None)
    return sensor


def scores(sensor: Path, test_recs, stride: int) -> dict[str, dict[str, float]]:
    """MAE, MaxE (deg) and 90 % coverage per component on the test recordings, at every
    ``stride``-th window (where the sensor's output exists)."""
    bundle = load(sensor, baselines=False)
    est = batch_estimates(bundle, test_recs, fusions=[bundle.default_fusion], stride=stride)
    truth = np.concatenate([r.target for r in test_recs])
    out = {}
    for label, key, var in COMPONENTS:
        beta = np.concatenate([e[key] for e in est])
        ok = np.isfinite(beta) & np.isfinite(truth) & np.isfinite(
            np.concatenate([e["beta"] for e in est]))  # the rows where the sensor answers
        err = np.abs(beta[ok] - truth[ok]) / DEG
        row = {"mae": float(err.mean()), "maxe": float(err.max()), "cov90": float("nan")}
        if var is not None:
            if var == "variance_ml" and "variance_ml_model" in est[0]:
                var = "variance_ml_model"  # the model's own, not the online ML trust's
            v = np.concatenate([e[var] for e in est])[ok]
            if key == "beta":  # the output: its Student-t interval (the fusion's ν)
                nu = bundle.fusions[bundle.default_fusion].nu
                half = unit_quantile(0.95, nu) * np.sqrt(v)
                lo, hi = beta[ok] - half, beta[ok] + half
            else:
                lo, hi = gaussian_interval(beta[ok], v, 0.9)
            row["cov90"] = float(interval_coverage(lo, hi, truth[ok]))
        out[label] = row
    out["fusion"] = bundle.default_fusion
    out["ml_variance_scale"] = bundle.ml_variance_scale
    return out


def fusion_maes(sensor: Path, test_recs, stride: int) -> dict[str, float]:
    """MAE (deg) of every component and every fusion of a sensor on the test recordings."""
    bundle = load(sensor, baselines=False)
    est = batch_estimates(bundle, test_recs, stride=stride)
    truth = np.concatenate([r.target for r in test_recs])
    ok = np.isfinite(np.concatenate([e["beta_ml"] for e in est])) & np.isfinite(truth)
    keys = ["beta_ml", "beta_vm1", "beta_vm2", *[f"beta_{n}" for n in bundle.fusions]]
    return {k.removeprefix("beta_"): float(np.mean(np.abs(
        np.concatenate([e[k] for e in est])[ok] - truth[ok])) / DEG) for k in keys}


def fusions_table(out: Path, stride: int) -> None:
    """``--fusions``: every fusion's MAE for the sensors already in ``out``."""
    for car in TARGETS:
        recs = load_dataset(out / f"data_{car}")
        test = scenarios_of(recs, split_scenarios(recs, seed=0).test)
        for name in ("sensor_smart_fortwo", f"transfer_{car}_b", f"sensor_{car}",
                     *sorted(p.name for p in out.glob(f"transfer_{car}_[cd]*"))):
            if (out / name / "manifest.json").is_file():
                maes = fusion_maes(out / name, test, stride)
                print(f"{car} {name}: " + ", ".join(f"{k} {v:.3f}" for k, v in maes.items()),
                      flush=True)


def _cell(scores_of_step: dict, label: str, cov: bool = True) -> str:
    r = scores_of_step[label]
    text = f"{r['mae']:.3f}° / {r['maxe']:.2f}°"
    return text + (f" / {r['cov90']:.0%}" if cov else "")


def _table(results: dict, minutes) -> str:
    lines = []
    for car, steps in results.items():
        ceiling = steps["ceiling"]["output"]["mae"]
        lines += [f"\n**{car}** (test scenarios of its own data; output MAE / ceiling in the "
                  "last column)\n",
                  "| step | ML variance × | ML MAE / MaxE / cov90 | VMM-1 MAE / MaxE | "
                  "VMM-2 MAE / MaxE / cov90 | output | output MAE / MaxE / cov90 | "
                  "output / ceiling |",
                  "|---|---|---|---|---|---|---|---|"]
        for step, s in steps.items():
            lines.append(f"| {step} | {s['ml_variance_scale']:.3g} | {_cell(s, 'ML')} | "
                         f"{_cell(s, 'VMM-1', False)} | {_cell(s, 'VMM-2')} | {s['fusion']} | "
                         f"{_cell(s, 'output')} | {s['output']['mae'] / ceiling:.2f} |")
    return "\n".join(lines) + "\n"


def _figure(results: dict, minutes, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 3.8), sharey=True)
    for ax, (car, steps) in zip(np.atleast_1d(axes), results.items(), strict=True):
        ceiling = steps["ceiling"]["output"]["mae"]
        ax.axhline(ceiling, color="k", lw=1, label="target-trained ceiling")
        ax.axhline(1.3 * ceiling, color="k", lw=1, ls=":", label="1.3 × ceiling")
        ax.axhline(steps["(a) as is"]["output"]["mae"], color="tab:red", ls="--",
                   label="(a) Smart sensor as is")
        ax.axhline(steps["(b) physics re-identified"]["output"]["mae"],
                   color="tab:blue", ls="--", label="(b) physics re-identified")
        for tag, color, label in (("c", "tab:green", "(c) + fusion refit"),
                                  ("d", "tab:purple", "(d) + ML fine-tuned")):
            ks = [k for k in minutes if f"({tag}) k = {k:g} min" in steps]
            ys = [steps[f"({tag}) k = {k:g} min"]["output"]["mae"] for k in ks]
            ax.plot(ks, ys, "o-", color=color, label=label)
        ax.set_xlim(0, max(minutes) + 2)
        ax.set_title(car)
        ax.set_xlabel("k, minutes of the target car with β")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("output MAE on the target's test scenarios [°]")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/uahl-transfer"))
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--train-stride", type=int, default=25)
    ap.add_argument("--minutes", type=float, nargs="+", default=[5, 15, 30])
    ap.add_argument("--score-stride", type=int, default=10,
                    help="score every N-th test window")
    ap.add_argument("--ml-stride", type=int, default=10,
                    help="every N-th window of the k minutes fine-tunes the ML model")
    ap.add_argument("--table", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--fusions", action="store_true",
                    help="only print every fusion's MAE for the sensors already in --out")
    args = ap.parse_args()
    if args.fusions:
        return fusions_table(args.out, args.score_stride)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    t0 = time.perf_counter()
    folder, recs = _data(args.out, SOURCE, args.hours, args.seed)
    source = _fitted(args.out, SOURCE, folder, recs, args)
    print(f"source sensor ({SOURCE}) ready after {time.perf_counter() - t0:.0f} s", flush=True)
    results: dict = {car: {} for car in TARGETS}

    def score(car, step, path, test):
        results[car][step] = s = scores(path, test, args.score_stride)
        o = s["output"]
        print(f"  {car} {step:<28} output ({s['fusion']}, ML variance × "
              f"{s['ml_variance_scale']:.3g}) MAE {o['mae']:.4f}° MaxE {o['maxe']:.2f}° "
              f"cov90 {o['cov90']:.1%}; ML {s['ML']['mae']:.4f}° VMM-2 "
              f"{s['VMM-2']['mae']:.4f}° ({time.perf_counter() - t0:.0f} s)", flush=True)
        (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")

    targets = {}
    for car in TARGETS:  # first what the 1.3 × ceiling target needs: (a), (b), the ceiling
        folder, recs = _data(args.out, car, args.hours, args.seed)
        test = scenarios_of(recs, split_scenarios(recs, seed=0).test)
        targets[car] = folder, recs, test
        score(car, "(a) as is", source, test)
        score(car, "(b) physics re-identified",
              _transferred(args.out, source, car, folder, recs, 0, False, args.ml_stride), test)
        score(car, "ceiling", _fitted(args.out, car, folder, recs, args), test)
    for k in args.minutes:
        for tag, ml in (("c", False), ("d", True)):
            for car, (folder, recs, test) in targets.items():
                score(car, f"({tag}) k = {k:g} min",
                      _transferred(args.out, source, car, folder, recs, k, ml, args.ml_stride),
                      test)
    order = ["(a) as is", "(b) physics re-identified",
             *[f"({t}) k = {k:g} min" for t in "cd" for k in args.minutes], "ceiling"]
    results = {car: {step: steps[step] for step in order if step in steps}
               for car, steps in results.items()}
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    table = _table(results, args.minutes)
    print(table)
    if args.table:
        args.table.write_text(table)
    if args.figure:
        _figure(results, args.minutes, args.figure)
    print(f"total {time.perf_counter() - t0:.0f} s; load average after: "
          f"{os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
