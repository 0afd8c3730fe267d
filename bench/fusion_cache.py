"""Cache the fusion inputs of a fitted sensor, to compare fusion designs in seconds.

For the sensor's fusion-fit, fusion-check and test scenarios (and optionally a real
recording, scored whole), every window's component columns at t = L (β_ml, δ_ml, the
ML variance and ν, β_vm1, δ_vm1, β_vm2, δ_vm2 and the other VMM-2 δ), the speedometer,
a_y, the truth, the scenario id and its maneuver are written to one ``.npz`` per set::

    python bench/fusion_cache.py SENSOR DATA OUT [--real FOLDER] [--test-stride 5]

``bench/fusion_designs.py`` fits and scores fusion designs on these files.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from uahl.data.splits import read_split, scenarios_of
from uahl.data.window_rows import window_set
from uahl.evaluation.run import load_data
from uahl.sensor import load
from uahl.sensor.fit import components

KEYS = ("beta_ml", "delta_ml", "variance_ml", "nu_ml", "beta_vm1", "delta_vm1",
        "beta_vm2", "delta_vm2", "delta_vm2_paper", "delta_vm2_adaptive")  # fmt: skip


def cache_set(bundle, recs, stride: int, maneuvers: dict, out: Path) -> int:
    w = bundle.window
    ws = window_set(recs, (w.encoder_length, w.context_length, w.forecast_length),
                    stride=stride)  # fmt: skip
    comp = components(bundle, recs, stride=stride)
    arrays = {k: ws.at([c[k] for c in comp]) for k in KEYS if k in comp[0]}
    arrays.update(speed=ws.speed, lat_acc=ws.lat_acc, truth=ws.truth,
                  scenario=ws.scenario.astype(str),
                  maneuver=np.array([maneuvers.get(s, "") for s in ws.scenario], dtype=str))
    np.savez(out, **arrays)
    return len(ws)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sensor")
    ap.add_argument("data")
    ap.add_argument("out")
    ap.add_argument("--real", default=None)
    ap.add_argument("--test-stride", type=int, default=5)
    ap.add_argument("--fusion-stride", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(2)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bundle = load(args.sensor, baselines=False)
    split = read_split(Path(args.sensor) / "split.json")
    recordings = load_data(args.data)
    sets = {"fusion_fit": args.fusion_stride, "fusion_check": args.fusion_stride,
            "test": args.test_stride}  # fmt: skip
    for name, stride in sets.items():
        start = time.perf_counter()
        n = cache_set(bundle, scenarios_of(recordings, getattr(split, name)), stride,
                      split.maneuvers, out / f"{name}.npz")  # fmt: skip
        print(f"{name}: {n} windows (stride {stride}) in {time.perf_counter() - start:.0f} s")
    if args.real:
        recs = [r.scenario(sc.scenario_id) for r in load_data(args.real) for sc in r.scenarios]
        n = cache_set(bundle, recs, 1, {}, out / "real.npz")
        print(f"real: {n} windows")


if __name__ == "__main__":
    main()
