"""Test MAE against the training budget, and the effect of the loss (Student-t NLL vs MSE).

For each (model, output head, training stride) one training run goes through the listed
epoch counts by exact resume (the weights after e epochs equal those of a straight e-epoch
run), and after each the test windows are scored at t = L with the current weights (not
the best epoch's, so every row is the budget it names). Budget = windows seen = epochs ×
training windows. Same split, seed and windows for every run; compact preset sizes.

    uahl simulate --preset small --hours 0.25 --out data/small
    python bench/ml_budget.py data/small --out budget.json
    python bench/ml_budget.py data/small --models informer_star:student_t,ann_sse:point \
        --strides 20,5 --epochs 1,2,4
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from uahl.data.io import load_dataset
from uahl.data.windows import WindowDataset
from uahl.ml.checkpoint import load_model
from uahl.ml.pipeline import predict_windows, prepare_data
from uahl.ml.registry import make_config
from uahl.ml.trainer import LAST_DIR, TrainConfig, train
from uahl.signals import DEG

DEFAULT_MODELS = "informer_star:student_t,informer_star:point,ann_sse:point,ann_sse:student_t"


def score(model_dir: Path, test: WindowDataset) -> dict[str, float]:
    """MAE / MaxE in deg at t = L of the weights in ``model_dir``; NLL-free point metrics."""
    model, _, _ = load_model(model_dir)
    pred = predict_windows(model, test)
    y = test.target[test.starts + (test.encoder_length - 1)].astype(np.float64)
    err = np.abs(pred["beta"] - y) / DEG
    return {"mae_deg": float(err.mean()), "maxe_deg": float(err.max())}


def run_one(name: str, output: str, stride: int, epochs: list[int], data, args) -> list[dict]:
    """One training sequence through ``epochs``; a row per epoch count."""
    cfg = make_config(name, "compact", output=output)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        prepared = prepare_data(
            data["recordings"], cfg, split=data["split"], train_stride=stride, val_stride=20
        )
        test = WindowDataset(
            data["recordings"],
            scenario_ids=data["split"].test,
            encoder_length=cfg.encoder_length,
            context_length=cfg.context_length,
            forecast_length=cfg.forecast_length,
            normalizer=prepared.normalizer,
            stride=args.test_stride,
        )
        start = time.perf_counter()
        for k, e in enumerate(epochs):
            config = TrainConfig.preset(
                "compact", cfg, epochs=e, train_stride=stride, patience=1000, progress=False
            )
            train(
                name,
                cfg,
                prepared.train,
                prepared.validation,
                normalizer=prepared.normalizer,
                out_dir=tmp,
                config=config,
                resume=k > 0,
            )
            row = {
                "model": name,
                "output": output,
                "learning_rate": config.learning_rate,
                "train_stride": stride,
                "epochs": e,
                "train_windows": len(prepared.train),
                "windows_seen": e * len(prepared.train),
                "test_windows": len(test),
                "train_seconds": round(time.perf_counter() - start, 1),
                **score(Path(tmp) / LAST_DIR, test),
            }
            print(json.dumps(row), flush=True)
            rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", help="dataset folder (uahl simulate output)")
    parser.add_argument("--out", default="ml_budget.json")
    parser.add_argument("--models", default=DEFAULT_MODELS, help="name:output,…")
    parser.add_argument("--strides", default="20,5", help="training strides (every N-th window)")
    parser.add_argument("--epochs", default="1,2,4", help="epoch counts, increasing")
    parser.add_argument("--test-stride", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from uahl.data.splits import split_scenarios

    recordings = load_dataset(args.data)
    data = {"recordings": recordings, "split": split_scenarios(recordings, seed=args.seed)}
    epochs = sorted(int(e) for e in args.epochs.split(","))
    rows = []
    for spec in args.models.split(","):
        name, output = spec.split(":")
        for stride in (int(s) for s in args.strides.split(",")):
            rows += run_one(name, output, stride, epochs, data, args)
            Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")
    print(
        f"{'model':14s} {'loss':9s} {'stride':>6s} {'epochs':>6s} {'seen':>8s} "
        f"{'MAE °':>7s} {'MaxE °':>7s}"
    )
    for r in rows:
        loss = "NLL" if r["output"] == "student_t" else "MSE"
        print(
            f"{r['model']:14s} {loss:9s} {r['train_stride']:6d} {r['epochs']:6d} "
            f"{r['windows_seen']:8d} {r['mae_deg']:7.3f} {r['maxe_deg']:7.2f}"
        )


if __name__ == "__main__":
    main()
