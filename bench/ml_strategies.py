"""Training strategies of the ML component at one fixed budget: MAE / MaxE / coverage.

Every variant trains Informer* (compact sizes) for the same epochs on the same number of
windows per epoch (the demo's: 3 epochs, as many windows as every 25th training window)
on a benchmark folder with a fixed split, then scores the best epoch's model on the test
windows at ``--test-stride`` (the same subset for every variant): MAE and MaxE (deg) at
t = L, per Table 2 condition, and the coverage of the 90 % Student-t interval. One
variant per call (one training at a time on a shared machine); rows are appended to
``--out``. ``--checkpoint`` scores an existing model folder instead (no training).

    python bench/ml_strategies.py DATA --split SPLIT.json --variant fixed --out rows.json
    python bench/ml_strategies.py DATA --split SPLIT.json --variant fresh --out rows.json
    python bench/ml_strategies.py DATA --split SPLIT.json --checkpoint FOLDER --out rows.json

Variants (TrainConfig overrides, :data:`VARIANTS`): ``fixed`` (the same every-25th
windows each epoch, constant rate: the compact preset), ``fresh`` (new seeded draws each
epoch), ``*_rare*`` (rare-regime weights, exponent 0.5, 1 or 2), ``*_warm`` (one
point-loss warm-start epoch), ``*cosine*`` (the cosine decay);
``fresh_rare1_cosine_warm`` is :data:`uahl.ml.trainer.STUDENT_T_RECIPE`; ``beta_nll``,
``beta_nll1`` (β-NLL with exponent 0.5, 1) and ``recipe_beta_nll`` (the recipe with β-NLL
0.5); ``faithful`` (μ by the squared error, σ and ν by the NLL with μ's gradient stopped),
``warm_nll`` (the NLL after one squared-error epoch) and ``recipe_faithful``. ``--model``
trains another registered network (``ann_sse``, ``informer``, …) and ``--output point``
the same network for the mean alone (the bar the faithful head is held to). Where the
data hold the simulator's exact β (``uahl simulate --exact-beta``), the
row also has the MAE against it (``exact_mae_deg``, per condition). Model options
via ``--model-override`` (e.g. ``mirror=true``). The table in docs/ml.md, "Training
strategies", comes from this script.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from uahl.data.io import load_dataset
from uahl.data.splits import read_split
from uahl.data.window_rows import window_set
from uahl.data.windows import WindowDataset
from uahl.ml.checkpoint import load_model
from uahl.ml.pipeline import predict_windows, prepare_data
from uahl.ml.registry import make_config
from uahl.ml.student_t import central_interval
from uahl.ml.trainer import STUDENT_T_RECIPE, TrainConfig, train
from uahl.physics.quality import condition_masks
from uahl.signals import DEG, I_LAT_ACC, I_SPEEDOMETER

VARIANTS: dict[str, dict] = {
    "fixed": {"window_sampling": "fixed", "student_t_loss": "nll"},
    "fresh": {"window_sampling": "fresh"},
    "fresh_rare": {"window_sampling": "fresh", "rare_weight": 0.5},
    "fresh_warm": {"window_sampling": "fresh", "point_warmup_epochs": 1},
    "fresh_rare_warm": {"window_sampling": "fresh", "rare_weight": 0.5, "point_warmup_epochs": 1},
    "cosine": {"window_sampling": "fixed", "lr_schedule": "cosine"},
    "cosine_warm": {"window_sampling": "fixed", "lr_schedule": "cosine", "point_warmup_epochs": 1},
    "fresh_cosine": {"window_sampling": "fresh", "lr_schedule": "cosine"},
    "fresh_cosine_warm": {"window_sampling": "fresh", "lr_schedule": "cosine",
                          "point_warmup_epochs": 1},
    "fresh_rare_cosine_warm": {**STUDENT_T_RECIPE, "rare_weight": 0.5},
    "fresh_rare1_cosine_warm": dict(STUDENT_T_RECIPE),
    "fresh_rare2_cosine_warm": {**STUDENT_T_RECIPE, "rare_weight": 2.0},
    "beta_nll": {"window_sampling": "fixed", "nll_beta": 0.5, "student_t_loss": "nll"},
    "beta_nll1": {"window_sampling": "fixed", "nll_beta": 1.0, "student_t_loss": "nll"},
    "recipe_beta_nll": {**STUDENT_T_RECIPE, "nll_beta": 0.5, "student_t_loss": "nll"},
    "faithful": {"window_sampling": "fixed", "student_t_loss": "faithful"},
    "warm_nll": {"window_sampling": "fixed", "point_warmup_epochs": 1, "student_t_loss": "nll"},
    "recipe_faithful": {**STUDENT_T_RECIPE, "student_t_loss": "faithful"},
}


def test_windows(recordings, split, normalizer, cfg, stride: int) -> WindowDataset:
    return WindowDataset(
        recordings,
        scenario_ids=split.test,
        encoder_length=cfg.encoder_length,
        context_length=cfg.context_length,
        forecast_length=cfg.forecast_length,
        normalizer=normalizer,
        stride=stride,
    )


def exact_at(recordings, split, cfg, stride: int) -> np.ndarray | None:
    """The exact β at the test windows' t = L (the windows :func:`test_windows` cuts), or
    None when the data do not hold it."""
    ws = window_set(recordings, (cfg.encoder_length, cfg.context_length, cfg.forecast_length),
                    scenario_ids=split.test, stride=stride)  # fmt: skip
    return ws.exact


def score(model, test: WindowDataset, exact: np.ndarray | None = None) -> dict:
    """Point and interval scores at t = L on ``test`` (deg), with the predict seconds;
    with ``exact`` (the exact β at the same windows) also the MAE against it."""
    start = time.perf_counter()
    pred = predict_windows(model, test)
    seconds = time.perf_counter() - start
    at_l = test.starts + (test.encoder_length - 1)
    y = test.target[at_l].astype(np.float64)
    err = np.abs(pred["beta"] - y) / DEG
    raw = test.inputs[at_l].astype(np.float64) * test.normalizer.input_std
    raw = raw + test.normalizer.input_mean
    masks = condition_masks(raw[:, I_SPEEDOMETER], raw[:, I_LAT_ACC])
    row = {
        "test_windows": len(test),
        "mae_deg": float(err.mean()),
        "maxe_deg": float(err.max()),
        "mae_by_condition": {c: float(err[m].mean()) for c, m in masks.items() if m.any()},
        "predict_seconds": round(seconds, 1),
    }
    if exact is not None:
        if exact.shape != y.shape:
            raise ValueError("the exact β is not at the test windows")
        ex = np.abs(pred["beta"] - exact) / DEG
        row["exact_mae_deg"] = float(ex.mean())
        row["exact_mae_by_condition"] = {c: float(ex[m].mean()) for c, m in masks.items()
                                         if m.any()}  # fmt: skip
        row["reference_mae_deg"] = float(np.mean(np.abs(y - exact)) / DEG)
    if "sigma" in pred:
        lo, hi = central_interval(pred["beta"], pred["sigma"], pred["nu"], 0.9)
        row["coverage90"] = float(np.mean((y >= lo) & (y <= hi)))
        row["spearman_delta_abs_err"] = float(
            _spearman(pred["delta"], err) if len(err) > 2 else np.nan
        )
    return row


def score_on_test(model, normalizer, recordings, split, cfg, stride: int) -> dict:
    """:func:`score` on the test windows at ``stride``, with the exact β where present."""
    test = test_windows(recordings, split, normalizer, cfg, stride)
    return score(model, test, exact_at(recordings, split, cfg, stride))


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    import scipy.stats

    return float(scipy.stats.spearmanr(a, b).statistic)


def _overrides(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, value = pair.split("=", 1)
        out[key] = json.loads(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", help="benchmark folder (uahl simulate output)")
    parser.add_argument("--split", required=True, help="split.json to reuse")
    parser.add_argument("--variant", choices=sorted(VARIANTS), default="fixed")
    parser.add_argument("--checkpoint", help="score this model folder instead of training")
    parser.add_argument("--model-override", action="append", default=[], help="key=json")
    parser.add_argument("--model", default="informer_star", help="registered network")
    parser.add_argument("--output", choices=("student_t", "point"), default="student_t")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--train-stride", type=int, default=25)
    parser.add_argument("--test-stride", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--keep", help="copy the trained model folder here")
    parser.add_argument("--out", default="ml_strategies.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    recordings = load_dataset(args.data)
    split = read_split(args.split)
    model_overrides = _overrides(args.model_override)
    cfg = make_config(args.model, "compact", output=args.output, **model_overrides)
    load_before = os.getloadavg()
    if args.checkpoint:
        model, normalizer, _ = load_model(args.checkpoint)
        row = {"variant": f"checkpoint:{args.checkpoint}"}
        row.update(score_on_test(model, normalizer, recordings, split, cfg, args.test_stride))
    else:
        config = TrainConfig.preset(
            "compact",
            cfg,
            epochs=args.epochs,
            train_stride=args.train_stride,
            seed=args.seed,
            progress=False,
            **VARIANTS[args.variant],
        )
        data = prepare_data(
            recordings, cfg, split=split, train_stride=config.train_stride, val_stride=20
        )
        out_dir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="ml_strat_"))
        start = time.perf_counter()
        result = train(
            args.model,
            cfg,
            data.train,
            data.validation,
            normalizer=data.normalizer,
            out_dir=out_dir,
            config=config,
        )
        wall = time.perf_counter() - start
        model, normalizer, _ = load_model(out_dir)
        row = {
            "variant": args.variant,
            "model": args.model,
            "output": args.output,
            "model_overrides": model_overrides,
            "train_config": {k: v for k, v in config.to_dict().items() if k != "progress"},
            "train_windows_per_epoch": len(data.train),
            "best_epoch": result.best_epoch,
            "val_mae_deg": [round(h["val_mae_deg"], 4) for h in result.history],
            "train_wall_seconds": round(wall, 1),
            "train_seconds_in_trainer": round(result.train_seconds, 1),
        }
        row.update(score_on_test(model, normalizer, recordings, split, cfg, args.test_stride))
    row["load_average_before"] = [round(v, 2) for v in load_before]
    row["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    row["threads"] = args.threads
    print(json.dumps(row), flush=True)
    path = Path(args.out)
    rows = json.loads(path.read_text()) if path.is_file() else []
    path.write_text(json.dumps([*rows, row], indent=1) + "\n")


if __name__ == "__main__":
    main()
