"""Does δ_ml grow where the error grows? The novelty term on the benchmark and real data.

Takes a trained Informer* folder, calibrates the epistemic novelty term
(:mod:`uahl.ml.novelty`: Mahalanobis distance of the head's features to the training
windows', gain chosen on the validation windows) on the benchmark's split, and scores
the model with and without it: on the test windows (``--test-stride``) and zero-shot on a
real recording folder (every window): MAE, mean δ_ml, the Spearman rank correlation of
|error| and δ_ml, the 90 % coverage, and the cost per window of the prediction.

    python bench/ml_epistemic.py MODEL DATA --split SPLIT.json --real REAL --out rows.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import scipy.stats
import torch

from uahl.data.io import load_dataset
from uahl.data.splits import read_split
from uahl.data.windows import WindowDataset
from uahl.evaluation.run import load_data
from uahl.ml import checkpoint as ckpt
from uahl.ml import novelty
from uahl.ml.pipeline import predict_windows
from uahl.ml.registry import build_model, config_from_dict
from uahl.ml.student_t import central_interval
from uahl.signals import DEG


def with_novelty(folder: str):
    """The saved model rebuilt with ``epistemic="mahalanobis"`` (its weights, gain 0)."""
    data = ckpt.read_config(folder)
    config = config_from_dict(data["model"], {**data["config"], "epistemic": "mahalanobis"})
    model = build_model(data["model"], config)
    weights = ckpt._read_tensors(Path(folder) / ckpt.MODEL_FILE)
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if unexpected or any("novelty" not in k for k in missing):
        raise SystemExit(f"weights do not fit: missing {missing}, unexpected {unexpected}")
    normalizer = ckpt.Normalizer.load(Path(folder) / ckpt.NORMALIZER_FILE)
    return model.eval(), normalizer


def windows(recordings, ids, normalizer, w, stride: int, skip_nan: bool = True):
    return WindowDataset(
        recordings,
        scenario_ids=ids,
        encoder_length=w.encoder_length,
        context_length=w.context_length,
        forecast_length=w.forecast_length,
        normalizer=normalizer,
        stride=stride,
        skip_nan_target=skip_nan,
    )


def scores(model, ds: WindowDataset) -> dict:
    start = time.perf_counter()
    pred = predict_windows(model, ds)
    per_window_ms = (time.perf_counter() - start) / max(len(ds), 1) * 1e3
    y = ds.target[ds.starts + ds.encoder_length - 1].astype(np.float64)
    ok = np.isfinite(y)
    err = np.abs(pred["beta"] - y)[ok] / DEG
    delta = pred["delta"][ok] / DEG**2
    lo, hi = central_interval(pred["beta"], pred["sigma"], pred["nu"], 0.9)
    return {
        "windows": int(ok.sum()),
        "mae_deg": float(err.mean()),
        "maxe_deg": float(err.max()),
        "mean_delta_deg2": float(delta.mean()),
        "median_delta_deg2": float(np.median(delta)),
        "share_delta_at_clip": float(np.mean(delta >= 0.999)),
        "spearman_abs_err_delta": float(scipy.stats.spearmanr(err, delta).statistic),
        "coverage90": float(np.mean(((y >= lo) & (y <= hi))[ok])),
        "predict_ms_per_window": round(per_window_ms, 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="trained Informer* folder")
    parser.add_argument("data", help="benchmark folder")
    parser.add_argument("--split", required=True)
    parser.add_argument("--real", required=True, help="real recording folder (zero-shot)")
    parser.add_argument("--train-stride", type=int, default=25)
    parser.add_argument("--test-stride", type=int, default=25)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default="ml_epistemic.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    model, normalizer = with_novelty(args.model)
    recordings = load_dataset(args.data)
    split = read_split(args.split)
    w = model.window
    train = windows(recordings, split.train, normalizer, w, args.train_stride)
    val = windows(recordings, split.validation, normalizer, w, 20)
    test = windows(recordings, split.test, normalizer, w, args.test_stride)
    real_recs = load_data(args.real)
    real = windows(real_recs, None, normalizer, w, 1, skip_nan=True)
    start = time.perf_counter()
    summary = novelty.calibrate(model, train, val)
    calibrate_s = time.perf_counter() - start
    row: dict = {"model": args.model, "calibration": summary,
                 "calibrate_seconds": round(calibrate_s, 1)}  # fmt: skip
    gain = float(model.novelty.gain)
    for label, g in (("aleatoric", 0.0), ("with_novelty", gain)):
        model.novelty.gain.fill_(g)
        row[label] = {"test": scores(model, test), "real": scores(model, real)}
    row["load_average_before"] = [round(v, 2) for v in load_before]
    row["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps(row, indent=1), flush=True)
    path = Path(args.out)
    rows = json.loads(path.read_text()) if path.is_file() else []
    path.write_text(json.dumps([*rows, row], indent=1) + "\n")


if __name__ == "__main__":
    main()
