"""Time and peak memory to generate the default ≈ 5 h benchmark; its distribution.

    python bench/bench_simulate.py [--workers 2] [--repeats 1] [--out /tmp/uahl_bench]
                                   [--figure docs/figures/benchmark_distribution.png]

Prints wall time (simulation, then file writing), peak resident memory of this process
and its workers, the per-step cost of the integrator for several batch sizes, and the
benchmark's statistics: total duration, fraction |a_y| > 3 m/s², fraction |β| > 7.5°,
mix by maneuver / driver / wet. The default dataset is written to ``--out`` (not the repo).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np


def _peak_mb() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return own, children


def step_cost(batch_sizes=(1, 64, 164, 328), steps=1000) -> dict[int, float]:
    """µs per integration step (vehicle + driver + sensors) for a batch of n scenarios."""
    from uahl.simulate.benchmark import _simulate_and_measure, plan_scenarios
    from uahl.simulate.config import BenchmarkConfig
    from uahl.simulate.sensors import VehicleCalibration

    cfg = BenchmarkConfig.preset("default")
    specs = plan_scenarios(cfg)
    cal = VehicleCalibration.draw(cfg.sensors, np.random.default_rng(0))
    out = {}
    for n in batch_sizes:
        batch = [replace(s, duration=steps * cfg.dt) for s in (specs * 2)[:n]]
        _simulate_and_measure(batch[:1], cfg, cal)  # warm-up
        t0 = time.perf_counter()
        _simulate_and_measure(batch, cfg, cal)
        out[n] = (time.perf_counter() - t0) / steps * 1e6
    return out


def stats(recordings) -> dict:
    beta = np.concatenate([r.target for r in recordings])
    ay = np.concatenate([r.channel("lateral_acceleration") for r in recordings])
    ay_true = np.concatenate([r.extra["sim_lat_acc_cog"] for r in recordings])
    dur_by = {"maneuver": Counter(), "driver": Counter(), "wet": Counter()}
    for r in recordings:
        for sc in r.scenarios:
            seconds = sc.n_samples / 50.0
            dur_by["maneuver"][sc.maneuver] += seconds
            dur_by["driver"][sc.driver] += seconds
            dur_by["wet"]["wet" if sc.wet else "dry"] += seconds
    total = sum(len(r) for r in recordings) / 50.0
    return {
        "samples": int(len(beta)),
        "hours": total / 3600,
        "scenarios": sum(len(r.scenarios) for r in recordings),
        "recordings": len(recordings),
        "frac_abs_ay_gt_3_sensor": float(np.mean(np.abs(ay) > 3.0)),
        "frac_abs_ay_gt_3_cog": float(np.mean(np.abs(ay_true) > 3.0)),
        "frac_abs_beta_gt_7.5deg": float(np.mean(np.abs(np.rad2deg(beta)) > 7.5)),
        "frac_abs_beta_gt_5deg": float(np.mean(np.abs(np.rad2deg(beta)) > 5.0)),
        "frac_abs_beta_gt_2deg": float(np.mean(np.abs(np.rad2deg(beta)) > 2.0)),
        "max_abs_beta_deg": float(np.abs(np.rad2deg(beta)).max()),
        "max_abs_ay": float(np.abs(ay).max()),
        "mix": {k: {n: v / total for n, v in sorted(c.items())} for k, c in dur_by.items()},
    }


def figure(recordings, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    beta = np.rad2deg(np.concatenate([r.target for r in recordings]))
    ay = np.concatenate([r.channel("lateral_acceleration") for r in recordings])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), dpi=90)
    axes[0].hist(beta, bins=np.arange(-14, 14.01, 0.25), color="tab:blue",
                 weights=np.full(len(beta), 100.0 / len(beta)))
    axes[0].set_yscale("log")
    axes[0].axvline(-7.5, color="k", lw=0.8, ls="--")
    axes[0].axvline(7.5, color="k", lw=0.8, ls="--")
    axes[0].set_xlabel("β (Correvit-like reference) [deg]")
    axes[0].set_ylabel("share of samples [%]")
    axes[1].hist(ay, bins=np.arange(-11, 11.01, 0.25), color="tab:orange",
                 weights=np.full(len(ay), 100.0 / len(ay)))
    axes[1].set_yscale("log")
    axes[1].axvline(-3, color="k", lw=0.8, ls="--")
    axes[1].axvline(3, color="k", lw=0.8, ls="--")
    axes[1].set_xlabel("a_y (onboard sensor, ISO sign) [m/s²]")
    fig.suptitle(f"uahl default benchmark: {len(beta) / 50 / 3600:.2f} h, {len(beta):,} samples",
                 fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--hours", type=float, default=5.0)
    ap.add_argument("--out", type=Path, default=Path("/tmp/uahl_bench"))
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--no-step-cost", action="store_true")
    args = ap.parse_args()

    from uahl.simulate.benchmark import generate_benchmark_full, write_benchmark
    from uahl.simulate.config import BenchmarkConfig

    cfg = BenchmarkConfig.preset("default", hours=args.hours)
    times = []
    bench = None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        bench = generate_benchmark_full(cfg, workers=args.workers)
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    write_benchmark(bench, args.out)
    t_write = time.perf_counter() - t0
    own, children = _peak_mb()
    print(f"generate default {args.hours} h, workers={args.workers}: "
          f"median {statistics.median(times):.1f} s over {args.repeats} run(s) {times}")
    print(f"write CSV + manifest to {args.out}: {t_write:.1f} s")
    print(f"peak RSS: main process {own:.0f} MB, largest worker {children:.0f} MB")
    for key, value in stats(bench.recordings).items():
        print(f"{key}: {value}")
    if args.figure:
        figure(bench.recordings, args.figure)
        print(f"figure: {args.figure} ({args.figure.stat().st_size / 1024:.0f} KB)")
    if not args.no_step_cost:
        for n, us in step_cost().items():
            print(f"step cost, batch of {n:4d} scenarios: {us:7.1f} µs/step "
                  f"({us / n:6.2f} µs per scenario-step)")


if __name__ == "__main__":
    main()
