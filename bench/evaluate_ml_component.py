"""UAHL-DF with Informer* (the paper's ML component) and with another registered model
given a Student-t head, side by side on the same split (issue 11 §4).

    python bench/evaluate_ml_component.py DATA_DIR --out DIR [--other ann_sse]
        [--epochs 3] [--train-stride 100] [--seed 0]

Fits DIR/sensor-informer_star and DIR/sensor-OTHER with ``uahl.sensor.fit.fit_sensor``
(one split, one budget), scores both with the one evaluator on the test scenarios and
prints Table 1 of each with the fusions' uncertainty scores.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from uahl.data.splits import split_scenarios
from uahl.evaluation.run import load_data, run_evaluation
from uahl.sensor.fit import FitConfig, fit_sensor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--other", default="ann_sse")
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--train-stride", type=int, default=100)
    ap.add_argument("--eval-stride", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    recordings = load_data(args.data)
    split = split_scenarios(recordings, seed=args.seed)
    side_by_side = {}
    for model in ("informer_star", args.other):
        config = FitConfig(ml_model=model, seed=args.seed, epochs=args.epochs,
                           train_stride=args.train_stride, fusion_stride=2,
                           progress=False)  # fmt: skip
        sensor = args.out / f"sensor-{model}"
        fit_sensor(recordings, sensor, config, split=split)
        ev = run_evaluation(sensor, args.data, args.out / f"report-{model}",
                            stride=args.eval_stride)  # fmt: skip
        side_by_side[model] = {
            "table1": ev.evaluation.table1,
            "uncertainty": ev.evaluation.uncertainty,
        }
    (args.out / "ml_component.json").write_text(json.dumps(side_by_side, indent=1) + "\n")
    for model, t in side_by_side.items():
        print(model)
        for name, row in t["table1"].items():
            print(f"  {name:<26} MAE {row['mae_deg']:.3f}  MaxE {row['maxe_deg']:.3f}")


if __name__ == "__main__":
    main()
