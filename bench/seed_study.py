"""The demo's study for several seeds: mean ± sd of every estimator's scores.

Runs ``uahl demo`` (:func:`uahl.demo.run_demo`) once per seed, each into its own folder
(``OUT/seed_N``; a finished seed's ``report/tables.json`` is reused, so a rerun
continues), and prints, per estimator of Table 1, MAE, MaxE and (where it has a
predictive distribution) the 90 % coverage as mean ± sd over the seeds, and the MAE
against the simulator's exact β (the demo's data hold it), with the reference's own
error as the row "the reference itself"::

    python bench/seed_study.py --out /tmp/seeds --seeds 0 1 2 [--benchmark small]

The full default study costs three demos (about 25 min on idle cores); ``--benchmark
small`` shows the procedure in minutes.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from uahl.demo import DemoConfig, run_demo


def tables_for(seed: int, out: Path, benchmark: str) -> dict:
    folder = out / f"seed_{seed}"
    path = folder / "report" / "tables.json"
    if not path.is_file():
        run_demo(DemoConfig(out_dir=folder, seed=seed, benchmark=benchmark, progress=False),
                 echo=lambda _m: None)  # fmt: skip
    return json.loads(path.read_text())


def _mean_sd(values: list[float]) -> str:
    if not values:
        return "–"
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.fmean(values):.3f} ± {sd:.3f}"


def _scores() -> dict[str, list[float]]:
    return {"mae_deg": [], "maxe_deg": [], "coverage90": [], "exact_mae_deg": []}


def summary(all_tables: dict[int, dict]) -> dict[str, dict[str, list[float]]]:
    """Estimator → score → one value per seed (Table 1's estimators; the sensor's output
    under the name ``UAHL (sensor output)``, whichever fusion it was)."""
    out: dict[str, dict[str, list[float]]] = {}
    for tables in all_tables.values():
        unc = tables.get("uncertainty", {})
        exact = tables.get("exact_beta") or {}
        for name, row in tables["table1"].items():
            key = "UAHL (sensor output)" if name.startswith("UAHL (sensor output") else name
            entry = out.setdefault(key, _scores())
            entry["mae_deg"].append(row["mae_deg"])
            entry["maxe_deg"].append(row["maxe_deg"])
            if name in unc:
                entry["coverage90"].append(unc[name]["coverage90"])
            if name in exact.get("table1", {}):
                entry["exact_mae_deg"].append(exact["table1"][name]["mae_deg"])
        if exact:
            ref = out.setdefault("the reference itself", _scores())
            ref["exact_mae_deg"].append(exact["reference_error"]["mae_deg"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--benchmark", default="default", choices=("default", "small"))
    args = ap.parse_args()
    all_tables = {s: tables_for(s, args.out, args.benchmark) for s in args.seeds}
    rows = summary(all_tables)
    print(f"{len(args.seeds)} seeds {args.seeds}, {args.benchmark} benchmark (mean ± sd)")
    print(f"{'estimator':<40}{'MAE (deg)':>18}{'MaxE (deg)':>18}{'coverage 90 %':>18}"
          f"{'MAE vs exact β':>18}")
    for name, s in rows.items():
        print(f"{name:<40}{_mean_sd(s['mae_deg']):>18}{_mean_sd(s['maxe_deg']):>18}"
              f"{_mean_sd(s['coverage90']):>18}{_mean_sd(s['exact_mae_deg']):>18}")
    outputs = {s: t.get("default_fusion") for s, t in all_tables.items()}
    print("sensor output per seed: " + ", ".join(f"{s} {o}" for s, o in outputs.items()))
    (args.out / "seed_study.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
