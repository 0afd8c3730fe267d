"""Quality of Informer*, vanilla Informer and the baselines on a simulated dataset.

Trains every model with a preset (default ``compact``) on the seeded scenario split of
DATA, predicts the test scenarios and prints MAE, MSE, MaxE at t = L in degrees (paper
"Evaluation metrics"), plus NLL and 90 % interval coverage for Informer*, and the
training time. All models share the split (seed) and the windows.

    .venv/bin/uahl simulate --preset default --out /tmp/uahl_default
    .venv/bin/python bench/quality_ml.py /tmp/uahl_default --out /tmp/uahl_quality
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy import stats

from uahl.data.io import load_dataset
from uahl.data.splits import write_split
from uahl.data.windows import WindowDataset
from uahl.metrics import interval_coverage, point_metrics, student_t_nll
from uahl.ml.checkpoint import load_model
from uahl.ml.pipeline import SPLIT_FILE, predict_windows, prepare_data
from uahl.ml.registry import MODEL_NAMES, make_config
from uahl.ml.trainer import TrainConfig, train

DEG = np.pi / 180


def _point_row(beta_pred: np.ndarray, beta_true: np.ndarray) -> dict[str, float]:
    """MAE (deg), MSE (deg²), MaxE (deg) at t = L, from ``uahl.metrics``."""
    m = point_metrics(beta_pred, beta_true)
    return {"mae_deg": m.mae_deg, "mse_deg2": m.mse_deg2, "maxe_deg": m.maxe_deg, "n": m.n}


def _uncertainty_row(
    beta_true: np.ndarray, mu: np.ndarray, sigma: np.ndarray, nu: np.ndarray
) -> dict[str, float]:
    """Student-t NLL with β in degrees and the 90 % central-interval coverage (inputs rad)."""
    y, m, s = (np.asarray(a, dtype=np.float64) / DEG for a in (beta_true, mu, sigma))
    half = s * stats.t.ppf(0.95, nu)
    return {
        "nll_deg": student_t_nll(m, s, nu, y),
        "coverage_90": interval_coverage(m - half, m + half, y),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--models", default=",".join(MODEL_NAMES))
    parser.add_argument("--preset", default="compact")
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--lr", type=float, default=None, help="override every model's lr")
    parser.add_argument(
        "--output", choices=("student_t", "point"), default=None, help="head (default: model's)"
    )
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    recordings = load_dataset(args.data)
    rows = []
    for name in args.models.split(","):
        model_config = make_config(name, args.preset, output=args.output)
        overrides = {"seed": args.seed, "progress": False}
        if args.epochs:
            overrides["epochs"] = args.epochs
        if args.lr:
            overrides["learning_rate"] = args.lr
        config = TrainConfig.preset(args.preset, model_config, **overrides)
        data = prepare_data(
            recordings,
            model_config,
            seed=config.seed,
            train_stride=config.train_stride,
            val_stride=config.val_stride,
        )
        write_split(args.out / name / SPLIT_FILE, data.split)  # for `uahl predict --scenarios`
        start = time.perf_counter()
        result = train(
            name,
            model_config,
            data.train,
            data.validation,
            normalizer=data.normalizer,
            out_dir=args.out / name,
            config=config,
        )
        seconds = time.perf_counter() - start
        model, normalizer, _ = load_model(args.out / name)
        test = WindowDataset(
            recordings,
            scenario_ids=data.split.test,
            encoder_length=model_config.encoder_length,
            context_length=model_config.context_length,
            forecast_length=model_config.forecast_length,
            normalizer=normalizer,
        )
        pred = predict_windows(model, test)  # t = L, eval mode, no autograd
        y = test.target[test.starts + (model_config.encoder_length - 1)].astype(np.float64)
        row = {
            "model": name,
            **_point_row(pred["beta"], y),
            "train_windows": len(data.train),
            "epochs": len(result.history),
            "best_epoch": result.best_epoch,
            "train_seconds": round(seconds, 1),
            "parameters": sum(p.numel() for p in model.parameters()),
        }
        if "sigma" in pred:
            row.update(_uncertainty_row(y, pred["beta"], pred["sigma"], pred["nu"]))
            row["mean_delta_deg2"] = float(np.mean(pred["delta"]) / DEG**2)
        rows.append(row)
        print(json.dumps(row), flush=True)

    print(
        f"\n{args.preset} preset, test split ({rows[0]['n']} windows at t = L), "
        f"{len(recordings)} recordings:"
    )
    print(
        f"{'model':14s} {'MAE °':>7s} {'MSE °²':>8s} {'MaxE °':>7s} {'NLL':>7s} "
        f"{'cov90':>6s} {'epochs':>6s} {'train s':>8s} {'params':>8s}"
    )
    for r in rows:
        nll = f"{r['nll_deg']:7.3f}" if "nll_deg" in r else f"{'—':>7s}"
        cov = f"{r['coverage_90']:6.3f}" if "coverage_90" in r else f"{'—':>6s}"
        print(
            f"{r['model']:14s} {r['mae_deg']:7.3f} {r['mse_deg2']:8.4f} {r['maxe_deg']:7.3f} "
            f"{nll} {cov} {r['epochs']:6d} {r['train_seconds']:8.1f} {r['parameters']:8d}"
        )


if __name__ == "__main__":
    main()
