"""Batch prediction speed: ``predict_windows`` of this tree against a baseline checkout.

Both run in their own subprocess on the same synthetic windows and the same seeded
weights (compact preset), in turns, so that the load of the shared machine hits both
alike; each subprocess warms up first and then times one full pass. Prints the median
seconds and windows/s of each, the ratio baseline / this tree, the largest difference of
the predictions, and the fp32 sgemm peak of this machine (torch matmul loop) measured
before and after.

    python bench/bench_predict.py --baseline-src /path/to/old/checkout/src
    python bench/bench_predict.py --baseline-src OLD/src --model ann_sse --windows 50000
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

HERE_SRC = str(Path(__file__).resolve().parents[1] / "src")
KEYS = ("beta", "variance", "delta", "sigma", "nu")


def sgemm_peak(n: int = 1024, repeats: int = 20) -> float:
    """Best GFLOP/s of ``repeats`` n³ fp32 matmuls with the current thread setting."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = max(best, 2 * n**3 / (time.perf_counter() - t) / 1e9)
    return best


def worker(args: argparse.Namespace) -> None:
    """One timed pass of the importable ``uahl`` (old or new) on the seeded problem."""
    from uahl.data.synthetic import synthetic_recording
    from uahl.data.windows import Normalizer, WindowDataset
    from uahl.ml.pipeline import predict_windows
    from uahl.ml.registry import build_model, make_config

    if args.threads:
        torch.set_num_threads(args.threads)
    rows = args.windows + 105
    rec = synthetic_recording(rows, scenario_length=rows, noise=0.01)
    norm = Normalizer.fit([rec])
    ds = WindowDataset([rec], normalizer=norm)
    torch.manual_seed(0)
    model = build_model(args.model, make_config(args.model, "compact"))
    model.set_target_scaling(norm.target_mean, norm.target_std)
    model.eval()
    kw = {} if args.batch_size is None else {"batch_size": args.batch_size}
    warm = WindowDataset([rec], normalizer=norm, stride=max(1, len(ds) // 2000))
    with torch.inference_mode():
        predict_windows(model, warm, **kw)
        t, c = time.perf_counter(), time.process_time()
        pred = predict_windows(model, ds, **kw)
        seconds, cpu = time.perf_counter() - t, time.process_time() - c
    np.savez(args.out, **{k: v for k, v in pred.items() if k in KEYS})
    print(json.dumps({"seconds": seconds, "cpu": cpu, "windows": len(ds)}))


def run_worker(
    src: str, model: str, windows: int, batch_size: int | None, out: str, threads: int
) -> dict:
    env = {**os.environ, "PYTHONPATH": src}
    cmd = [sys.executable, __file__, "--worker", "--model", model, "--windows", str(windows)]
    cmd += ["--threads", str(threads)]
    cmd += ["--out", out] + ([] if batch_size is None else ["--batch-size", str(batch_size)])
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline-src", help="src/ folder of the baseline checkout")
    parser.add_argument("--model", default="informer_star")
    parser.add_argument("--windows", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline-batch-size", type=int, default=512, help="old default")
    parser.add_argument("--batch-size", type=int, default=None, help="new: default if unset")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return
    peaks = [sgemm_peak()]
    torch.set_num_threads(1)
    peaks1 = [sgemm_peak()]
    torch.set_num_threads(os.cpu_count() or 1)
    variants = {"new": (HERE_SRC, args.batch_size)}
    if args.baseline_src:
        variants = {"baseline": (args.baseline_src, args.baseline_batch_size), **variants}
    times: dict[str, list[float]] = {k: [] for k in variants}
    cpus: dict[str, list[float]] = {k: [] for k in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for key, (src, bs) in variants.items():
                res = run_worker(
                    src, args.model, args.windows, bs, f"{tmp}/{key}.npz", args.threads
                )
                times[key].append(res["seconds"])
                cpus[key].append(res["cpu"])
        preds = {k: dict(np.load(f"{tmp}/{k}.npz")) for k in variants}
    peaks.append(sgemm_peak())
    torch.set_num_threads(1)
    peaks1.append(sgemm_peak())
    print(
        f"model {args.model} (compact), {res['windows']} windows, {args.repeats} turns, "
        f"torch threads {args.threads or 'default'}"
    )
    print(
        f"fp32 sgemm peak (1024³, best of 20): {torch.get_num_threads()} thread "
        + ", ".join(f"{p:.1f}" for p in peaks1)
        + f" GFLOP/s; {os.cpu_count()} threads "
        + ", ".join(f"{p:.1f}" for p in peaks)
        + " GFLOP/s (before, after)"
    )
    for key, ts in times.items():
        med, cpu = statistics.median(ts), statistics.median(cpus[key])
        print(
            f"  {key:8s} wall median {med:7.2f} s ({res['windows'] / med:6.0f} windows/s), "
            f"CPU median {cpu:7.2f} s ({res['windows'] / cpu:6.0f} windows per CPU-s); "
            f"wall all: {', '.join(f'{t:.2f}' for t in ts)}"
        )
    if "baseline" in times:
        for what, d in (("wall", times), ("CPU", cpus)):
            ratio = statistics.median(d["baseline"]) / statistics.median(d["new"])
            print(f"  speed-up baseline / new ({what} time): {ratio:.2f}x")
        for k in preds["baseline"]:
            diff = np.abs(preds["baseline"][k] - preds["new"][k]).max()
            scale = np.abs(preds["baseline"][k]).max()
            print(f"  max |Δ{k}| = {diff:.3g} (max |{k}| {scale:.3g})")


if __name__ == "__main__":
    main()
