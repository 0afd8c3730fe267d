"""The sensor's output rule on cached fusion data: each candidate's check CRPS, its
stressed CRPS and the choice, next to test and (when cached) the real recording.

For each cache (``bench/fusion_cache.py`` of a fitted sensor), every fusion the sensor
fits is fitted again exactly as ``uahl fit`` does (``FitConfig`` of the demo: GF at
K = 1–4; two processes), and the output is chosen on fusion_check by
:func:`uahl.sensor.fit.choose_output`: bounded fusions and components only, one standard
error over fusion_check's scenarios, then the lowest worst CRPS with one component's
error doubled. Prints per candidate its check CRPS, its standard error against the
lowest, its stressed CRPS per component, and MAE / MaxE / 90 % coverage on test and on
the real recording (neither is used to choose), both with the sensor's online ML trust
(:mod:`uahl.sensor.ml_trust`, per cached scenario in row order; the test rows at every
``TEST_STRIDE``-th window as the demo scores them, the real ones at every window)::

    python bench/output_rule.py CACHE [CACHE ...]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from uahl.fusion import fusion_matrix
from uahl.ml.student_t import scaled_delta_ml
from uahl.sensor.fit import FitConfig, FusionData, check_scores, fit_fusions
from uahl.sensor.ml_trust import (
    PRIOR_S,
    OnlineReference,
    causal_scale,
    disagreement_by_condition,
    pooled,
)
from uahl.signals import SAMPLE_RATE_HZ

TEST_STRIDE = 5  # the demo's evaluation stride


def load_set(cache: Path, name: str) -> FusionData:
    d = dict(np.load(cache / f"{name}.npz"))
    return FusionData(d, d["truth"], d["scenario"])


def trusted(data: FusionData, reference: OnlineReference, stride: int) -> FusionData:
    """``data`` with δ_ml and the ML variance as the online ML trust scales them."""
    c = dict(data.columns)
    s = np.ones(len(data))
    for key in np.unique(data.groups):
        rows = np.flatnonzero(data.groups == key)
        s[rows] = causal_scale(reference, c["beta_ml"][rows], c["beta_vm2"][rows],
                               c["speed"][rows], c["lat_acc"][rows], stride / SAMPLE_RATE_HZ)
    c["variance_ml"], c["delta_ml"] = scaled_delta_ml(c["variance_ml"], s)
    return FusionData(c, data.y, data.groups)


def scores(fusion, data: FusionData) -> str:
    beta, var = fusion.estimator.predict(fusion_matrix(data.columns, fusion.columns),
                                         return_var=True)  # fmt: skip
    s = check_scores(beta, var, data.y, fusion.nu)  # the fit's own
    return f"{s['mae_deg']:.3f} / {s['maxe_deg']:.2f} / {s['coverage90']:.3f}"


def main() -> None:
    for cache in map(Path, sys.argv[1:]):
        start = time.perf_counter()
        fit, check, test = (load_set(cache, n) for n in ("fusion_fit", "fusion_check", "test"))
        real = load_set(cache, "real") if (cache / "real.npz").exists() else None
        reference = OnlineReference.from_stats(pooled(
            [disagreement_by_condition(d.columns) for d in (fit, check)]), PRIOR_S)
        test = trusted(test, reference, TEST_STRIDE)
        real = None if real is None else trusted(real, reference, 1)
        config = FitConfig(seed=0, workers=2, gf_components=(1, 2, 3, 4))
        fusions, choices = fit_fusions(fit, check, config, other_delta="delta_vm2_adaptive")
        rule = choices["sensor_output"]
        se = rule["crps_difference_se_deg"]
        print(f"{cache}: {len(np.unique(check.groups))} check scenarios; lowest bounded check "
              f"CRPS {rule['lowest_crps']}; output {rule['chosen']}; "
              f"{time.perf_counter() - start:.0f} s")
        print(f"  {'candidate':12s} {'CRPS':>7s} {'SE':>7s} {'×2 ml':>7s} {'×2 vm1':>7s} "
              f"{'×2 vm2':>7s} | test MAE / MaxE / cov | real MAE / MaxE / cov")
        for name, s in rule["check_scores"].items():
            st = s.get("stressed_crps_deg", {})
            cells = " ".join(f"{st[c]:7.4f}" if c in st else f"{'–':>7s}"
                             for c in ("ml", "vm1", "vm2"))  # fmt: skip
            mark = "*" if name == rule["chosen"] else (" " if s["eligible"] else "-")
            se_cell = f"{se[name]:7.4f}" if name in se else f"{'–':>7s}"
            print(f"{mark} {name:12s} {s['crps_deg']:7.4f} {se_cell} {cells} | "
                  f"{scores(fusions[name], test)} | "
                  f"{scores(fusions[name], real) if real is not None else '–'}")
        print("  (* the output; - not eligible: unbounded)")


if __name__ == "__main__":
    main()
