"""Fusion designs compared on cached fusion inputs (``bench/fusion_cache.py``).

Each design is fitted on the cached fusion-fit rows (or cross-fitted over fusion-fit and
fusion-check), recalibrated on fusion-check (out-of-fold rows for a cross-fit), and
scored on fusion-check, the test windows and the real recording: MAE / MaxE (deg),
90 % coverage (overall and per Table 2 condition), NLL and CRPS::

    python bench/fusion_designs.py CACHE [NAME ...]

NAME picks designs by substring (default: all). The table in docs/fusion.md, "Design
measurements", comes from this script on the default benchmark's seed-0 sensor.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from uahl import metrics
from uahl.evaluation.scores import Prediction, uncertainty_scores
from uahl.fusion import (
    CONTEXT_COLUMNS,
    EF_COLUMNS,
    H_COLUMNS,
    PF_COLUMNS,
    ComponentFusion,
    DeepFusion,
    ExpertFusion,
    GaussianMixtureFusion,
    PrecisionFusion,
    cross_fit,
    fusion_matrix,
)
from uahl.signals import DEG

HC = H_COLUMNS + CONTEXT_COLUMNS
LOGU = {"clip_estimates": False, "log_uncertainty": True}
GATE = {"gate": True, "loss": "l1", **LOGU}
K = (1, 2, 3, 4, 6, 8)
# name → (make, columns, protocol): "fit" (fusion-fit, recalibrated on check), "check"
# (fit takes the check rows to choose), "cross" (cross-fitted).
DESIGNS = {
    "DF paper (every input clipped)": (lambda: DeepFusion(), H_COLUMNS, "fit"),
    "DF, β unclipped": (lambda: DeepFusion(clip_estimates=False, columns=H_COLUMNS),
                        H_COLUMNS, "fit"),
    "DF, β unclipped, clipped-log δ": (lambda: DeepFusion(**LOGU, columns=H_COLUMNS),
                                       H_COLUMNS, "fit"),
    "DF, clipped-log δ + context": (lambda: DeepFusion(**LOGU, columns=HC), HC, "fit"),
    "gated DF, L2": (lambda: DeepFusion(**{**GATE, "loss": "l2"}, columns=H_COLUMNS),
                     H_COLUMNS, "fit"),
    "gated DF, L1": (lambda: DeepFusion(**GATE, columns=H_COLUMNS), H_COLUMNS, "fit"),
    "gated DF, L1 + context": (lambda: DeepFusion(**GATE, columns=HC), HC, "fit"),
    "gated DF, L1 + context + 0.5° correction": (
        lambda: DeepFusion(**GATE, correction=0.5 * DEG, columns=HC), HC, "fit"),
    "DF, β unclipped, cross-fitted": (
        lambda: DeepFusion(clip_estimates=False, columns=H_COLUMNS), H_COLUMNS, "cross"),
    "gated DF, L1, cross-fitted": (lambda: DeepFusion(**GATE, columns=H_COLUMNS),
                                   H_COLUMNS, "cross"),
    "gated DF, L1 + context, cross-fitted": (lambda: DeepFusion(**GATE, columns=HC), HC,
                                             "cross"),
    "gated DF, L1 + context, cross-fitted, seed 1": (
        lambda: DeepFusion(**GATE, columns=HC, random_state=1), HC, "cross"),
    "gated DF, L1 + context, hidden (10,), cross-fitted": (
        lambda: DeepFusion(**GATE, columns=HC, hidden=(10,)), HC, "cross"),
    "gated DF, L1 + context, weight decay 1e-4, 50 epochs, cross-fitted": (
        lambda: DeepFusion(**GATE, columns=HC, weight_decay=1e-4, epochs=50), HC, "cross"),
    "EF paper rule": (lambda: ExpertFusion(), EF_COLUMNS, "fit"),
    "EF rule chosen on check": (lambda: ExpertFusion(choose_on_check=True), EF_COLUMNS,
                                "check"),
    "GF, β unclipped, 3 EM starts, K by CRPS": (
        lambda: GaussianMixtureFusion(candidates=K, clip_estimates=False, columns=H_COLUMNS,
                                      n_init=3, selection="crps"), H_COLUMNS, "check"),
    "GF, clipped-log δ, 3 EM starts, K by CRPS": (
        lambda: GaussianMixtureFusion(candidates=K, **LOGU, columns=H_COLUMNS, n_init=3,
                                      selection="crps"), H_COLUMNS, "check"),
    "GF, clipped-log δ, 3 EM starts, K by ln p": (
        lambda: GaussianMixtureFusion(candidates=K, **LOGU, columns=H_COLUMNS, n_init=3),
        H_COLUMNS, "check"),
    "PF: precision-weighted ML, VMM-1, VMM-2, maps per condition": (
        lambda: PrecisionFusion(columns=PF_COLUMNS), PF_COLUMNS, "fit"),
    "PF: precision-weighted ML, VMM-2, maps per condition": (
        lambda: PrecisionFusion(components=("ml", "vm2"), columns=PF_COLUMNS), PF_COLUMNS,
        "fit"),
    "ML alone (δ_ml mapped, recalibrated)": (lambda: ComponentFusion("ml"),
                                             ("beta_ml", "delta_ml"), "fit"),
    "VMM-2 alone (P_ββ mapped, recalibrated)": (lambda: ComponentFusion("vm2"),
                                                ("beta_vm2", "delta_vm2"), "fit"),
}


def load(cache: Path, name: str) -> dict:
    return dict(np.load(cache / f"{name}.npz"))


def score(beta, var, d) -> dict:
    y = d["truth"]
    u = uncertainty_scores(Prediction(beta, var), y)
    inside = np.abs(beta - y) <= 1.6448536269514722 * np.sqrt(var)
    masks = metrics.table2_masks(d["speed"], d["lat_acc"]).values()
    return {"mae": float(np.mean(np.abs(beta - y)) / DEG),
            "maxe": float(np.max(np.abs(beta - y)) / DEG), "cov": u["coverage90"],
            "nll": u["nll"], "crps": u["crps_deg"],
            "cov_by_condition": [float(np.mean(inside[m])) if m.any() else float("nan")
                                 for m in masks]}  # fmt: skip


def run(make, cols, protocol, sets) -> tuple[dict, dict]:
    fit, check = sets["fusion_fit"], sets["fusion_check"]
    Xf, Xc = fusion_matrix(fit, cols), fusion_matrix(check, cols)
    if protocol == "cross":
        est, (b, v) = cross_fit(make, Xf, fit["truth"], Xc, check["truth"])
    else:
        est = make()
        if protocol == "check":
            est.fit(Xf, fit["truth"], X_check=Xc, y_check=check["truth"])
        else:
            est.fit(Xf, fit["truth"])
        est.recalibrate(Xc, check["truth"])
        b, v = est.predict(Xc, return_var=True)
    out = {"fusion_check": score(b, v, check)}
    for name in ("test", "real"):
        if name in sets:
            beta, var = est.predict(fusion_matrix(sets[name], cols), return_var=True)
            out[name] = score(beta, var, sets[name])
    return est, out


def _cell(r: dict) -> str:
    return f"{r['mae']:.3f} / {r['maxe']:.2f} / {r['cov']:.3f}"


def main() -> None:
    cache = Path(sys.argv[1])
    wanted = sys.argv[2:]
    sets = {n: load(cache, n) for n in ("fusion_fit", "fusion_check", "test", "real")
            if (cache / f"{n}.npz").is_file()}  # fmt: skip
    print("| design | check MAE / MaxE / cov | check CRPS | test MAE / MaxE / cov | test CRPS "
          "| test cov by condition | real MAE / MaxE / cov | s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, (make, cols, protocol) in DESIGNS.items():
        if wanted and not any(w in name for w in wanted):
            continue
        start = time.perf_counter()
        _, r = run(make, cols, protocol, sets)
        t = r["test"]
        print(f"| {name} | {_cell(r['fusion_check'])} | {r['fusion_check']['crps']:.3f} | "
              f"{_cell(t)} | {t['crps']:.3f} | "
              + ", ".join(f"{c:.2f}" for c in t["cov_by_condition"])
              + f" | {_cell(r['real']) if 'real' in r else '–'} | "
              f"{time.perf_counter() - start:.0f} |", flush=True)


if __name__ == "__main__":
    main()
