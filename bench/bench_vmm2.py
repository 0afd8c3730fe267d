"""VMM-2 speed: the batched numpy filter over 0.9 M samples vs FilterPy step by step.

    .venv/bin/python bench/bench_vmm2.py [--recordings 300] [--steps 3000] [--repeats 5]

Both run the same filter (same Φ, Γθ_A, z, Q, R; FilterPy's Joseph-form update); FilterPy
runs on a slice (its cost per sample does not depend on the data) and is compared per
sample. Also times the one-sample streaming form. Medians over repeats, one thread.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
from helpers.reference_kf import filterpy_run  # noqa: E402
from uahl.physics.params import VehicleParams  # noqa: E402
from uahl.physics.vmm2 import Vmm2, Vmm2Noise  # noqa: E402
from uahl.signals import IDX  # noqa: E402


def synthetic_batch(n_rec: int, n_t: int, seed: int = 0) -> np.ndarray:
    """Plausible onboard signals (B, T, 9): varying speed through standstill, steering."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_t) * 0.02
    x = np.zeros((n_rec, n_t, 9))
    phase = rng.uniform(0, 2 * np.pi, (n_rec, 1))
    speed = np.clip(12 + 10 * np.sin(0.05 * t + phase), 0, None)
    sw = 1.2 * np.sin(0.6 * t + 2 * phase) + rng.normal(0, 0.01, (n_rec, n_t))
    yaw = speed * np.tan(sw / 20.5) / 1.873 + rng.normal(0, 0.004, (n_rec, n_t))
    x[..., IDX["speedometer"]] = speed * 1.05
    x[..., IDX["steering_wheel_angle"]] = sw
    x[..., IDX["yaw_rate"]] = yaw
    x[..., IDX["lateral_acceleration"]] = speed * yaw
    for key, side in (("fl", -1), ("fr", 1), ("rl", -1), ("rr", 1)):
        x[..., IDX[f"wheel_speed_{key}"]] = speed + side * 0.72 * yaw
    return x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--recordings", type=int, default=300)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--filterpy-steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    model = Vmm2(
        VehicleParams(), Vmm2Noise(q=(3e-8, 0, 1e-6), r=(1e-4, 0, 2e-5), p0=(1e-4, 0, 2e-5))
    )
    x = synthetic_batch(args.recordings, args.steps)
    n = x.shape[0] * x.shape[1]
    single = x[0, : args.filterpy_steps]
    model.filter_batch(x[:, :50])  # warm-up
    t_batch, t_prep, t_fp, ratios, cpu = [], [], [], [], []
    for _ in range(args.repeats):  # interleaved, so both see the same machine load
        c0 = time.process_time()
        t0 = time.perf_counter()
        prep = model.prepare(x)
        t1 = time.perf_counter()
        res = model.filter_prepared(prep)
        t2 = time.perf_counter()
        cpu.append(time.process_time() - c0)
        beta_fp = filterpy_run(model, single).states[:, 0]
        t3 = time.perf_counter()
        t_batch.append(t2 - t0)
        t_prep.append(t1 - t0)
        t_fp.append((t3 - t2) / len(single))
        ratios.append(t_fp[-1] / (t_batch[-1] / n))
    tb, tp, tf = (float(np.median(a)) for a in (t_batch, t_prep, t_fp))
    err = float(np.max(np.abs(beta_fp - res.beta[0, : len(single)])))
    stream = model.stream()
    rows = [tuple(r) for r in single]
    t0 = time.perf_counter()
    for r in rows:
        stream.update(r)
    t_stream = (time.perf_counter() - t0) / len(rows)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"samples: {n} ({args.recordings} recordings x {args.steps} steps); "
          f"load average {load:.1f} on {os.cpu_count()} cores")  # fmt: skip
    print(f"uahl VMM-2 batched:    {tb:.3f} s total ({tp:.3f} s measurement + exact ZOH of "
          f"every sample, {tb - tp:.3f} s filter loop), {tb / n * 1e9:.0f} ns/sample, "
          f"median of {args.repeats}")  # fmt: skip
    print(f"  CPU time of this process for it: {np.median(cpu):.3f} s (wall minus waiting for "
          "a core on a shared machine)")  # fmt: skip
    print(f"FilterPy step by step: {tf * 1e6:.1f} us/sample (on {len(single)} samples)")
    print(f"ratio FilterPy / uahl batched per sample: median {np.median(ratios):.0f}x "
          f"(range {min(ratios):.0f}-{max(ratios):.0f}x)")  # fmt: skip
    print(f"uahl streaming update(sample): {t_stream * 1e6:.1f} us/sample "
          f"({tf / t_stream:.1f}x FilterPy)")  # fmt: skip
    print(f"max |beta_uahl - beta_filterpy| on the slice: {err:.2e} rad")


if __name__ == "__main__":
    main()
