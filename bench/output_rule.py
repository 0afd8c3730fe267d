"""The sensor's output rule on cached fusion data: lowest check CRPS vs one standard error.

For each cache (``bench/fusion_cache.py`` of a fitted sensor), every fusion the sensor
fits is fitted again exactly as ``uahl fit`` does (``FitConfig`` of the demo: GF at
K = 1–4; two processes), and the output is chosen on fusion_check twice: by the lowest
CRPS alone and by :func:`uahl.sensor.fit.choose_output` (the one-standard-error rule over
fusion_check's scenarios). Prints each choice, its check lead and standard error, and
the test MAE of every candidate (test is never used to choose)::

    python bench/output_rule.py CACHE [CACHE ...]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from uahl.fusion import fusion_matrix
from uahl.sensor.fit import FitConfig, FusionData, choose_output, fit_fusions
from uahl.signals import DEG


def load_set(cache: Path, name: str) -> FusionData:
    d = dict(np.load(cache / f"{name}.npz"))
    return FusionData(d, d["truth"], d["scenario"])


def main() -> None:
    for cache in map(Path, sys.argv[1:]):
        start = time.perf_counter()
        fit, check, test = (load_set(cache, n) for n in ("fusion_fit", "fusion_check", "test"))
        config = FitConfig(seed=0, workers=2, gf_components=(1, 2, 3, 4))
        fusions, choices = fit_fusions(fit, check, config, other_delta="delta_vm2_adaptive")
        rule = choices["sensor_output"]
        plain = choose_output(fusions, rule["check_scores"])["chosen"]  # lowest CRPS alone
        test_mae = {n: float(np.mean(np.abs(
            fusions[n].estimator.predict(fusion_matrix(test.columns, fusions[n].columns))
            - test.y)) / DEG) for n in rule["check_scores"]}  # fmt: skip
        scores = rule["check_scores"]
        lead = scores[rule["chosen"]]["crps_deg"] - scores[plain]["crps_deg"]
        se = rule["crps_difference_se_deg"].get(rule["chosen"], 0.0)
        print(f"{cache}: {len(np.unique(check.groups))} check scenarios; lowest check CRPS "
              f"{plain} (test MAE {test_mae[plain]:.3f}°), one-SE rule {rule['chosen']} "
              f"(test MAE {test_mae[rule['chosen']]:.3f}°; check CRPS {lead:+.4f}° from the "
              f"lowest, standard error {se:.4f}°); {time.perf_counter() - start:.0f} s")
        print("  test MAE: " + ", ".join(f"{n} {v:.3f}" for n, v in test_mae.items()))


if __name__ == "__main__":
    main()
