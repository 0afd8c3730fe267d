"""MAE against training budget for Informer* and a baseline, and the Student-t NLL's
effect on the point error (issue 11 §4), scored by the one evaluator.

    python bench/evaluate_budget.py DATA_DIR [--models informer_star,ann_sse,informer]
        [--strides 200,100,50] [--epochs 1,3,5] [--seed 0] [--out bench-budget.json]

Every model is trained on the same seeded split with the compact preset, for each
(training-window stride, epochs) pair, and scored at t = L on every 2nd test window.
``informer`` is Informer* without the Student-t head (MSE loss): the pair isolates the
head's effect on the point error.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import torch

from uahl.data.splits import scenarios_of, split_scenarios
from uahl.data.windows import WindowDataset
from uahl.evaluation import Prediction, evaluate, window_set
from uahl.evaluation.run import load_data
from uahl.ml.pipeline import predict_windows
from uahl.sensor.fit import FitConfig
from uahl.sensor.training import train_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--models", default="informer_star,ann_sse,informer")
    ap.add_argument("--strides", default="200,100,50")
    ap.add_argument("--epochs", default="1,3,5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-stride", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("bench-budget.json"))
    args = ap.parse_args()

    recordings = load_data(args.data)
    split = split_scenarios(recordings, seed=args.seed)
    test = scenarios_of(recordings, split.test)
    rows = []
    for stride in (int(s) for s in args.strides.split(",")):
        for epochs in (int(e) for e in args.epochs.split(",")):
            config = FitConfig(seed=args.seed, epochs=epochs, train_stride=stride,
                               patience=epochs, progress=False)  # fmt: skip
            for name in args.models.split(","):
                with tempfile.TemporaryDirectory() as work:
                    model, norm, info = train_model(name, recordings, split, Path(work), config)
                w = model.window
                ws = window_set(test, (w.encoder_length, w.context_length, w.forecast_length),
                                stride=args.eval_stride)  # fmt: skip
                ds = WindowDataset(test, encoder_length=w.encoder_length,
                                   context_length=w.context_length,
                                   forecast_length=w.forecast_length, normalizer=norm,
                                   stride=args.eval_stride)  # fmt: skip
                with torch.inference_mode():
                    p = predict_windows(model, ds)
                pred = Prediction(p["beta"], p.get("variance"), p.get("nu"))
                ev = evaluate({name: pred}, ws)
                row = {"model": name, "train_stride": stride, "epochs": epochs,
                       "windows_seen": info["train_windows"] * info["epochs_run"],
                       **ev.table1[name], **ev.uncertainty.get(name, {}),
                       "train_seconds": info["seconds"]}  # fmt: skip
                rows.append(row)
                print(json.dumps(row))
    args.out.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
