"""Benchmark: WindowDataset over 0.9 M samples (the size of ReV-StED) — build time,
batching speed and memory — plus writing/reading those samples as ReV-StED files.

Run: ``.venv/bin/python bench/bench_windows.py [--samples 900000] [--repeats 3]``

Prints medians over repeats. Memory is measured twice: tracemalloc peak during the build
(numpy reports its allocations to tracemalloc) and the process RSS growth.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import torch

from uahl.data.io import read_recording, write_revsted
from uahl.data.splits import split_scenarios
from uahl.data.synthetic import synthetic_recording
from uahl.data.windows import Normalizer, WindowDataset


def rss_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def make_recordings(n_samples: int, per_recording: int = 15_000):
    """Recordings of 5 min each, cut into scenarios of 20-60 s (many scenarios)."""
    recs = []
    rng = np.random.default_rng(0)
    k = 0
    while sum(len(r) for r in recs) < n_samples:
        n = min(per_recording, n_samples - sum(len(r) for r in recs))
        length = int(rng.integers(1000, 3000))
        recs.append(
            synthetic_recording(n, name=f"rec{k:03d}", seed=k, scenario_length=length, noise=0.01)
        )
        k += 1
    return recs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=900_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batches", type=int, default=1000)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--skip-io", action="store_true", help="skip the file I/O timing")
    args = parser.parse_args()
    torch.set_num_threads(1)

    recs = make_recordings(args.samples)
    n_total = sum(len(r) for r in recs)
    n_scen = sum(len(r.scenarios) for r in recs)
    raw_bytes = sum(r.inputs.nbytes + r.target.nbytes + r.time.nbytes for r in recs)
    print(f"recordings: {len(recs)}, scenarios: {n_scen}, samples: {n_total}")
    print(f"recording arrays (float64, not part of the dataset): {raw_bytes / 2**20:.1f} MiB")

    split = split_scenarios(recs, seed=0)
    t_fit = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        norm = Normalizer.fit(recs, split.train)
        t_fit.append(time.perf_counter() - t0)
    print(f"Normalizer.fit on train ({len(split.train)} scenarios): "
          f"{statistics.median(t_fit):.3f} s")  # fmt: skip

    t_build, peaks, rss_growth = [], [], []
    ds = None
    for _ in range(args.repeats):
        del ds
        gc.collect()
        rss0 = rss_bytes()
        tracemalloc.start()
        t0 = time.perf_counter()
        ds = WindowDataset(recs, normalizer=norm)  # all scenarios: the 0.9 M-sample case
        t_build.append(time.perf_counter() - t0)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        rss_growth.append(rss_bytes() - rss0)
    print(f"WindowDataset build (all scenarios): {statistics.median(t_build):.3f} s, "
          f"{len(ds)} windows")  # fmt: skip
    print(f"  dataset arrays (inputs f32 + target + index + metadata): "
          f"{ds.nbytes() / 2**20:.1f} MiB ({ds.nbytes() / len(ds):.1f} B/window)")  # fmt: skip
    print(f"  tracemalloc peak during build: {statistics.median(peaks) / 2**20:.1f} MiB")
    print(f"  RSS growth of first build: {rss_growth[0] / 2**20:.1f} MiB")

    rng = np.random.default_rng(1)
    batches = [rng.integers(0, len(ds), args.batch_size) for _ in range(args.batches)]
    t_batch = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for idx in batches:
            ds.get_batch(idx)
        t_batch.append(time.perf_counter() - t0)
    per_batch = statistics.median(t_batch) / args.batches
    print(f"get_batch: {args.batches} batches of {args.batch_size}: "
          f"{statistics.median(t_batch):.3f} s ({per_batch * 1e3:.3f} ms/batch)")  # fmt: skip

    # Side by side: the per-item path a default DataLoader would take (getitem + stack).
    n_item_batches = max(args.batches // 20, 1)
    t_item = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for idx in batches[:n_item_batches]:
            items = [ds[int(i)] for i in idx]
            {k: torch.stack([it[k] for it in items]) for k in items[0]}
        t_item.append(time.perf_counter() - t0)
    per_item_batch = statistics.median(t_item) / n_item_batches
    print(f"__getitem__ + stack: {per_item_batch * 1e3:.3f} ms/batch "
          f"(get_batch is {per_item_batch / per_batch:.1f}x faster)")  # fmt: skip

    t_train = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        train = WindowDataset(recs, scenario_ids=split.train, normalizer=norm)
        t_train.append(time.perf_counter() - t0)
    print(f"WindowDataset build (train split only): {statistics.median(t_train):.3f} s, "
          f"{len(train)} windows")  # fmt: skip

    if not args.skip_io:
        bench_io(recs)


def bench_io(recs) -> None:
    """Write and read all recordings as ReV-StED CSV and Parquet (one pass each)."""
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in (".csv", ".parquet"):
            paths = [Path(tmp) / f"{r.name}{suffix}" for r in recs]
            t0 = time.perf_counter()
            for rec, path in zip(recs, paths, strict=True):
                write_revsted(rec, path)
            t_write = time.perf_counter() - t0
            t0 = time.perf_counter()
            n = sum(len(read_recording(path)) for path in paths)
            t_read = time.perf_counter() - t0
            size = sum(p.stat().st_size for p in paths)
            print(f"ReV-StED {suffix[1:]:<7}: write {t_write:.2f} s, read+validate {t_read:.2f} s "
                  f"({n} rows, {len(paths)} files, {size / 2**20:.1f} MiB)")  # fmt: skip


if __name__ == "__main__":
    main()
