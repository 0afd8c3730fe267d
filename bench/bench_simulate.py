"""Time and peak memory to generate the default ≈ 5 h benchmark; its distribution.

    python bench/bench_simulate.py [--workers 2] [--repeats 1] [--out /tmp/uahl_bench]
                                   [--figure docs/figures/benchmark_distribution.png]

Prints wall time (simulation, then file writing) and CPU time with the load average
before and after, peak resident memory of this process and its workers, the per-step cost
of the integrator for several batch sizes, and the benchmark's statistics: Table 2's
condition shares next to ReV-StED's (c1–c4, |a_y| > 3 m/s², |β| > 7.5°), its envelope
(steering, β, a_y, yaw rate, speed) next to ReV-StED's, the same per maneuver, the
loss-of-control guard's notes, mix by maneuver / driver / wet. ``--seeds 0 1`` generates
several seeds (timing reported for the first). The default dataset is written to ``--out``
(not the repo).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _peak_mb() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return own, children


def step_cost(batch_sizes=(1, 64, 156, 312), steps=1000) -> dict[int, tuple[float, float]]:
    """µs per integration step of :func:`simulate_batch` (vehicle, driver, ESC, sensor
    filters, CAN ring buffer) for a batch of n scenarios; plans are built beforehand.
    Per n: (with the default tyre/payload/road variation, nominal car on a flat road),
    the two measured alternately in each repeat."""
    from uahl.simulate.benchmark import _scenario_rngs, plan_scenarios
    from uahl.simulate.config import BenchmarkConfig, VehicleVariation
    from uahl.simulate.drivers import DRIVERS
    from uahl.simulate.maneuvers import build_plan
    from uahl.simulate.runner import simulate_batch
    from uahl.simulate.sensors import can_message_timing

    cfg = BenchmarkConfig.preset("default")
    specs = plan_scenarios(cfg)
    out = {}
    for n in batch_sizes:
        batch = [replace(s, duration=steps * cfg.dt) for s in (specs * 2)[:n]]
        rngs = [_scenario_rngs(s) for s in batch]
        plans = [build_plan(s, DRIVERS[s.driver], cfg.vehicle, r[0])
                 for s, r in zip(batch, rngs, strict=True)]
        timings = [can_message_timing(int(round(s.duration * 50)), cfg.sensors, r[1], cfg.dt,
                                      0.02) for s, r in zip(batch, rngs, strict=True)]
        flat = [replace(s, variation=VehicleVariation()) for s in batch]
        best: dict[bool, list[float]] = {True: [], False: []}
        for _ in range(3):
            for varied, specs in ((True, batch), (False, flat)):
                t0 = time.perf_counter()
                simulate_batch(specs, plans, timings, [r[2] for r in rngs], cfg)
                best[varied].append(time.perf_counter() - t0)
        out[n] = tuple(statistics.median(best[k]) / steps * 1e6 for k in (True, False))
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
        "max_abs_beta_truth_deg": float(np.rad2deg(max(
            np.abs(r.extra["sim_beta"]).max() for r in recordings))),
        "min_vx_truth": float(min(r.extra["sim_vx"].min() for r in recordings)),
        "mix": {k: {n: v / total for n, v in sorted(c.items())} for k, c in dur_by.items()},
    }


def per_maneuver(recordings) -> str:
    """Per maneuver: share of the samples, Table 2 shares, speedometer mean / max and the
    largest |steering|, |β|, |a_y|, |ψ̇| and the |β| > 7.5° share."""
    from uahl.metrics import table2_masks
    from uahl.signals import DEG, IDX, KMH

    parts: dict[str, list] = {}
    for r in recordings:
        for sc in r.scenarios:
            sl = slice(sc.start, sc.stop)
            parts.setdefault(sc.maneuver, []).append(np.column_stack([r.inputs[sl],
                                                                      r.target[sl]]))
    total = sum(len(r) for r in recordings)
    cols = {k: IDX[k] for k in ("speedometer", "lateral_acceleration", "steering_wheel_angle",
                                "yaw_rate")}
    lines = [f"{'maneuver':<19}{'share':>6}{'c1':>6}{'c2':>6}{'c3':>6}{'c4':>6}{'v mean':>7}"
             f"{'v max':>6}{'steer':>6}{'β':>5}{'a_y':>5}{'ψ̇':>5}{'β>7.5':>7}"]
    for name, blocks in sorted(parts.items()):
        x = np.concatenate(blocks)
        v, ay = x[:, cols["speedometer"]], x[:, cols["lateral_acceleration"]]
        beta = np.abs(x[:, -1])
        shares = [100 * m.mean() for m in table2_masks(v, ay).values()]
        lines.append(
            f"{name:<19}{100 * len(x) / total:6.2f}" + "".join(f"{c:6.1f}" for c in shares)
            + f"{v.mean() / KMH:7.1f}{v.max() / KMH:6.1f}"
            f"{np.abs(x[:, cols['steering_wheel_angle']]).max() / DEG:6.0f}"
            f"{beta.max() / DEG:5.1f}{np.abs(ay).max():5.1f}"
            f"{np.abs(x[:, cols['yaw_rate']]).max() / DEG:5.0f}"
            f"{100 * np.mean(beta > 7.5 * DEG):7.2f}")
    return "\n".join(lines)


def guard_margins(bench) -> str:
    """How close the kept scenarios came to the loss-of-control guard's limits: the largest
    exact |β| and yaw rate as a fraction of their limits, the lowest v_x."""
    from uahl.simulate.guard import StableEnvelope

    env = StableEnvelope.of(bench.config.vehicle, bench.config.guard)
    beta = max(np.abs(s.truth["sim_beta"]).max() for s in bench.simulated) / env.max_beta
    yaw = max((np.abs(s.truth["sim_yaw_rate"])
               / env.max_yaw_rate(s.truth["sim_speed"], s.spec.friction)).max()
              for s in bench.simulated)
    vx = min(s.truth["sim_vx"].min() for s in bench.simulated)
    return (f"guard margins: |β| {beta:.3f} of {np.rad2deg(env.max_beta):.2f}°, yaw rate "
            f"{yaw:.3f} of its limit, lowest v_x {vx:.2f} m/s")


def variation_summary(specs) -> dict:
    """Spread of the drawn tyre state, payload, road slope and rear steer offset."""
    v = [s.variation for s in specs]

    def span(values, scale=1.0, fmt="{:.3f}"):
        a = np.asarray(values) * scale
        return f"{fmt.format(a.min())} … {fmt.format(a.max())} (mean {fmt.format(a.mean())})"

    return {
        "stiffness_factor_front": span([x.stiffness_factor_front for x in v]),
        "stiffness_factor_rear": span([x.stiffness_factor_rear for x in v]),
        "payload_mass_kg": span([x.payload_mass for x in v], fmt="{:.0f}"),
        "payload_x_m": span([x.payload_x for x in v], fmt="{:.2f}"),
        "road_slope_percent": span([x.road_slope for x in v], 100.0, "{:.2f}"),
        "rear_steer_offset_deg": span([x.rear_steer_offset for x in v], 180 / np.pi),
    }


def figure(recordings, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    from uahl.data.conditions import REVSTED, condition_shares

    beta = np.rad2deg(np.concatenate([r.target for r in recordings]))
    ay = np.concatenate([r.channel("lateral_acceleration") for r in recordings])
    v = np.concatenate([r.channel("speedometer") for r in recordings]) * 3.6
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), dpi=90)
    h = axes[2].hist2d(v, np.abs(ay), bins=[np.arange(0, 131, 2.0), np.arange(0, 10.01, 0.2)],
                       norm=LogNorm(), cmap="viridis",
                       weights=np.full(len(v), 100.0 / len(v)))
    fig.colorbar(h[3], ax=axes[2], label="share of samples [%]")
    axes[2].axvline(20, color="w", lw=1)
    axes[2].axhline(3, color="w", lw=1)
    sh = condition_shares(recordings)
    for key, (x, y) in {"c1": (1, 0.3), "c2": (1, 9.2), "c3": (60, 0.3),
                        "c4": (60, 9.2)}.items():
        axes[2].text(x, y, f"{key} {100 * getattr(sh, key):.1f} %", color="w", fontsize=8,
                     bbox={"facecolor": "k", "alpha": 0.5, "pad": 1})
    axes[2].set_title("Table 2 conditions; ReV-StED: " + ", ".join(
        f"{k} {100 * REVSTED[k]:.0f} %" for k in ("c1", "c2", "c3", "c4")), fontsize=8)
    axes[2].set_xlabel("v_s (speedometer) [km/h]")
    axes[2].set_ylabel("|a_y| [m/s²]")
    axes[0].hist(beta, bins=np.arange(-22, 22.01, 0.25), color="tab:blue",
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
    fig.suptitle(f"uahl default benchmark: {len(beta) / 50 / 3600:.2f} h, {len(beta):,} samples"
                 f" (|β| > 7.5°: {100 * sh.beta_tail:.2f} %)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def replay_figure(sample: Path, path: Path) -> dict[str, float]:
    """Replay of the real sample (raw and offset-corrected steering) vs the measurements."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uahl.data.io import read_recording
    from uahl.simulate.replay import estimate_steering_offset, replay

    rec = read_recording(sample)
    raw = replay(rec)
    offset = estimate_steering_offset(rec)
    fixed = replay(rec, steering_offset=offset)
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), dpi=90, sharex=True)
    t = raw.time
    axes[0].plot(t, np.rad2deg(raw.yaw_rate_real), "k", lw=1.2, label="real (CAN, 1.28 °/s steps)")
    axes[0].plot(t, np.rad2deg(raw.yaw_rate_sim), "tab:blue", lw=1, label="simulated")
    axes[0].plot(t, np.rad2deg(fixed.yaw_rate_sim), "tab:green", lw=1, ls="--",
                 label=f"simulated, steering offset {np.rad2deg(offset):.1f}° removed")
    axes[0].set_ylabel("yaw rate [°/s]")
    axes[0].legend(fontsize=7)
    axes[1].plot(t, np.rad2deg(raw.beta_real), "k", lw=1.2, label="real (Correvit)")
    axes[1].plot(t, np.rad2deg(raw.beta_sim), "tab:blue", lw=1, label="simulated")
    axes[1].plot(t, np.rad2deg(raw.beta_kinematic), "tab:red", lw=1, ls=":",
                 label="kinematic (VMM-1)")
    axes[1].set_ylabel("β [°]")
    axes[1].set_xlabel("time [s]")
    axes[1].legend(fontsize=7)
    m = raw.metrics()
    axes[0].set_title(f"Replay of the ReV-StED sample: yaw RMSE {m['yaw_rate_rmse_deg_s']:.2f} °/s,"
                      f" β RMSE {m['beta_rmse_deg']:.2f}°", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return {**{f"raw_{k}": v for k, v in m.items()},
            **{f"offset_{k}": v for k, v in fixed.metrics().items()},
            "steering_offset_deg": float(np.rad2deg(offset))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--hours", type=float, default=5.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--vehicle", default="smart_fortwo")
    ap.add_argument("--out", type=Path, default=Path("/tmp/uahl_bench"))
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--no-step-cost", action="store_true")
    ap.add_argument("--nominal", action="store_true",
                    help="VariationParams.nominal(): the nominal car on a flat road")
    ap.add_argument("--replay-figure", type=Path, default=None,
                    help="also replay the real sample and plot it here")
    ap.add_argument("--sample", type=Path, default=Path(__file__).resolve().parents[2]
                    / "shared" / "data" / "revsted-sample" / "OBD_Sample.csv")
    args = ap.parse_args()

    from uahl.data.conditions import condition_shares, shares_table
    from uahl.data.inspect import envelope, envelope_table
    from uahl.simulate.benchmark import generate_benchmark_full, write_benchmark
    from uahl.simulate.config import VariationParams
    from uahl.simulate.vehicles import benchmark_config

    extra = {"variation": VariationParams.nominal()} if args.nominal else {}
    cfg = benchmark_config("default", args.vehicle, hours=args.hours, seed=args.seeds[0],
                           **extra)
    times = []
    bench = None
    cpu = []
    load_before = os.getloadavg()[0]
    for _ in range(args.repeats):
        c0 = _cpu_seconds()
        t0 = time.perf_counter()
        bench = generate_benchmark_full(cfg, workers=args.workers)
        times.append(time.perf_counter() - t0)
        cpu.append(_cpu_seconds() - c0)
    t0 = time.perf_counter()
    write_benchmark(bench, args.out)
    t_write = time.perf_counter() - t0
    own, children = _peak_mb()
    print(f"generate default {args.hours} h, workers={args.workers}: "
          f"median {statistics.median(times):.1f} s over {args.repeats} run(s) {times}")
    print(f"CPU time (all processes): median {statistics.median(cpu):.1f} s; load average "
          f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after, on {os.cpu_count()} "
          "cores")
    print(f"write CSV + manifest to {args.out}: {t_write:.1f} s")
    print(f"peak RSS: main process {own:.0f} MB, largest worker {children:.0f} MB")
    print(shares_table(condition_shares(bench.recordings), f"seed {args.seeds[0]}"))
    print(envelope_table(envelope(bench.recordings), f"seed {args.seeds[0]}"))
    print(per_maneuver(bench.recordings))
    print(f"guard: {len(bench.guard)} scenario(s) re-drawn or dropped: {bench.guard}")
    print(guard_margins(bench))
    for key, value in stats(bench.recordings).items():
        print(f"{key}: {value}")
    for key, value in variation_summary(bench.specs).items():
        print(f"variation {key}: {value}")
    if args.figure:
        figure(bench.recordings, args.figure)
        print(f"figure: {args.figure} ({args.figure.stat().st_size / 1024:.0f} KB)")
    if args.replay_figure:
        for key, value in replay_figure(args.sample, args.replay_figure).items():
            print(f"replay {key}: {value:.3f}")
        print(f"figure: {args.replay_figure}")
    for seed in args.seeds[1:]:
        c0, t0 = _cpu_seconds(), time.perf_counter()
        other = generate_benchmark_full(replace(cfg, seed=seed), workers=args.workers)
        print(f"seed {seed}: {time.perf_counter() - t0:.1f} s wall, "
              f"{_cpu_seconds() - c0:.1f} s CPU")
        print(shares_table(condition_shares(other.recordings), f"seed {seed}"))
        print(envelope_table(envelope(other.recordings), f"seed {seed}"))
        print(f"guard: {len(other.guard)} scenario(s) re-drawn or dropped: {other.guard}")
        print(guard_margins(other))
    if not args.no_step_cost:
        for n, (us, us_flat) in step_cost().items():
            print(f"step cost (median of 3), batch of {n:4d} scenarios: {us:7.1f} µs/step "
                  f"({us / n:6.2f} µs per scenario-step); nominal car, flat road: "
                  f"{us_flat:7.1f} µs/step (ratio {us / us_flat:.3f})")


if __name__ == "__main__":
    main()
