"""Scale of ``uahl run SENSOR_DIR FOLDER`` (issue 36): measured here, not a timed test.

Replays simulated drives of ``--seconds`` each (ReV-StED CSVs with a reference β)
through :func:`uahl.evaluation.fleet.run_fleet`, each engine on ``--few`` and on
``--drives`` drives, so that a straight line through the two wall times splits each run
into a one-off start (intercept) and a steady cost per drive (slope). Prints, and writes
to ``--json``:

* **speed-up of 2 workers over 1**: ``workers=1`` (in this process) against ``workers=2``
  (the local pool of 2 spawned processes), on the whole run of ``--drives`` drives and in
  the steady state (the slopes), by the wall clock; and what two free cores give, from
  the CPU seconds per drive (2 × CPU per drive on 1 worker / CPU per drive on 2), where
  other jobs share the machine;
* **start-up**: the one-off cost of each engine (1: building the sensor; 2: spawning the
  pool, imports, loading and tracing the sensor in each worker, the first calls' warm-up);
* **overhead per drive**: the steady CPU cost per drive in this process less the bare replay
  of the same recording (``replay`` over rows already in memory on a warm sensor: no file
  read, no checks, no CSV), i.e. what reading, the distribution checks, writing the CSV,
  scoring and the record/summary cost per drive;
* **throughput** in drive-hours per core-hour, at 1 and at 2 workers (steady state): by
  the CPU time the runs used (this process and the pool's workers: the work itself,
  whatever else the machine runs) and by the wall clock × the workers (what was seen);
* **on paper**: what a 5-hour fleet day per car costs (core-hours per car) and how long
  C cars take on N machines of K cores at the 2-worker rate per core.

The sensor: ``--sensor DIR``, or by default a compact-preset sensor fitted in a temporary
folder on the tiny simulated set (1 epoch: speed does not depend on the weights). On a
shared machine the figures carry the other load (printed: the load average before and
after). About 3-5 minutes on two cores.

    python bench/bench_fleet.py                          # writes bench_fleet.json
    python bench/bench_fleet.py --sensor uahl-demo/sensor --drives 8 --seconds 120
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

FLEET_DAY_H = 5.0  # driving hours per car and day


def cpu_name() -> str:
    try:
        for text in Path("/proc/cpuinfo").read_text().splitlines():
            if text.startswith("model name"):
                return text.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def fit_sensor_dir(root: Path, tiny: bool) -> Path:
    """A sensor folder fitted on the tiny simulated set (compact preset unless ``tiny``)."""
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers.sensor import TINY_INFORMER, tiny_data
    from uahl.data.splits import split_scenarios
    from uahl.sensor.fit import FitConfig, fit_sensor

    torch.set_num_threads(1)
    recordings = tiny_data(root / "data")
    config = FitConfig(preset="compact", seed=0, epochs=1, train_stride=50,
                       model_overrides=dict(TINY_INFORMER) if tiny else {},
                       gf_components=(1, 2), ablations=False, progress=False)  # fmt: skip
    split = split_scenarios(recordings, fractions=(0.5, 0.3, 0.2), seed=0)
    fit_sensor(recordings, root / "sensor", config, split=split, echo=lambda _m: None)
    return root / "sensor"


def make_drives(folder: Path, n: int, seconds: float) -> list[Path]:
    from uahl.data.io import write_revsted
    from uahl.data.synthetic import synthetic_recording

    folder.mkdir(parents=True, exist_ok=True)
    rows = int(round(seconds * 50))
    paths = []
    for i in range(n):
        rec = synthetic_recording(rows, name=f"drive{i:02d}", seed=100 + i, noise=0.002)
        paths.append(write_revsted(rec, folder / f"drive{i:02d}.csv"))
    return paths


def bare_replay_s(sensor, paths: list[Path]) -> list[float]:
    """Seconds of ``replay`` alone per drive (rows in memory, nothing written), after one
    untimed drive (the traced model's first calls are slower)."""
    from uahl.data.io import read_as_logged
    from uahl.sensor.replay import replay

    out = []
    for path in [paths[0], *paths]:
        rec = read_as_logged(path)
        sensor.reset()
        start = time.process_time()
        for _ in replay(sensor, rec.time, rec.inputs):
            pass
        out.append(time.process_time() - start)
    return out[1:]


def cpu_s() -> float:
    """CPU seconds of this process and its finished children (the pool's workers)."""
    own, children = (resource.getrusage(w) for w in (resource.RUSAGE_SELF,
                                                      resource.RUSAGE_CHILDREN))  # fmt: skip
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def timed_fleet(folder: Path, out: Path, spec, workers: int, pattern: str | None = None):
    from uahl.evaluation.fleet import run_fleet

    start, cpu = time.perf_counter(), cpu_s()
    run = run_fleet(folder, out, spec, workers=workers, pattern=pattern, progress=False)
    wall, cpu = time.perf_counter() - start, cpu_s() - cpu
    assert not run.failed, [r.error for r in run.failed]
    return wall, cpu


def line(few: int, t_few: float, many: int, t_many: float) -> tuple[float, float]:
    """(start s, seconds per drive) of the straight line through two runs."""
    per_drive = (t_many - t_few) / (many - few)
    return t_few - few * per_drive, per_drive


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sensor", type=Path, default=None, help="a sensor folder (default: fit one)")
    ap.add_argument("--tiny", action="store_true", help="fit the tests' tiny model instead")
    ap.add_argument("--drives", type=int, default=6, help="drives of the long runs")
    ap.add_argument("--few", type=int, default=2, help="drives of the short runs")
    ap.add_argument("--seconds", type=float, default=60.0, help="length of each drive")
    ap.add_argument("--machine-cores", type=int, default=16, help="cores per machine, on paper")
    ap.add_argument("--json", type=Path, default=Path("bench_fleet.json"))
    args = ap.parse_args()
    if not 2 <= args.few < args.drives or args.few > 10 or args.few % 2 or args.drives % 2:
        ap.error("need even --few (2 to 10) < even --drives (2 workers take them in pairs)")

    from uahl.evaluation.fleet_settings import SensorSpec

    tmp = tempfile.TemporaryDirectory(prefix="bench_fleet_")
    root = Path(tmp.name)
    load_before = load_average()
    if args.sensor is None:
        print("fitting a sensor for the bench (1 epoch) ...", flush=True)
        start = time.perf_counter()
        sensor_dir = fit_sensor_dir(root, args.tiny)
        print(f"  {time.perf_counter() - start:.0f} s", flush=True)
    else:
        sensor_dir = args.sensor
    spec = SensorSpec(str(sensor_dir))
    paths = make_drives(root / "drives", args.drives, args.seconds)
    few_glob = "drive0[0-" + str(args.few - 1) + "].csv" if args.few <= 10 else None

    start = time.perf_counter()
    sensor = spec.build()
    build_s = time.perf_counter() - start
    bare = sum(bare_replay_s(sensor, paths[:3])) / 3
    del sensor

    print(f"replaying {args.few} and {args.drives} drives of {args.seconds:.0f} s on 1 and 2 "
          f"workers ...", flush=True)  # fmt: skip
    wall, cpu = {}, {}
    for workers in (1, 2):
        for n, pattern in ((args.few, few_glob), (args.drives, None)):
            wall[workers, n], cpu[workers, n] = timed_fleet(
                root / "drives", root / f"out{workers}_{n}", spec, workers, pattern)
            print(f"  {workers} worker(s), {n} drives: {wall[workers, n]:.1f} s wall, "
                  f"{cpu[workers, n]:.1f} s CPU", flush=True)  # fmt: skip
    for p in paths:  # the engines agree byte for byte
        assert (root / f"out1_{args.drives}" / f"{p.stem}.csv").read_bytes() == (
            root / f"out2_{args.drives}" / f"{p.stem}.csv").read_bytes()  # fmt: skip
    load_after = load_average()

    start1, per1 = line(args.few, wall[1, args.few], args.drives, wall[1, args.drives])
    start2, per2 = line(args.few, wall[2, args.few], args.drives, wall[2, args.drives])
    cpu_start1, cpu1 = line(args.few, cpu[1, args.few], args.drives, cpu[1, args.drives])
    cpu_start2, cpu2 = line(args.few, cpu[2, args.few], args.drives, cpu[2, args.drives])
    hours = args.seconds / 3600.0
    tp1, tp2 = hours / (per1 / 3600.0), hours / (2 * per2 / 3600.0)
    tp_cpu1, tp_cpu2 = hours / (cpu1 / 3600.0), hours / (cpu2 / 3600.0)
    whole1 = args.drives * hours / (wall[1, args.drives] / 3600.0)
    whole2 = args.drives * hours / (2 * wall[2, args.drives] / 3600.0)
    figures = {
        "machine": {"cpu": cpu_name(), "nproc": os.cpu_count(),
                    "load_average_before": load_before, "load_average_after": load_after},
        "sensor": str(sensor_dir) if args.sensor else ("tiny" if args.tiny else "compact"),
        "drives": [args.few, args.drives], "seconds_per_drive": args.seconds,
        "wall_s": {f"workers_{w}_drives_{n}": t for (w, n), t in wall.items()},
        "cpu_s": {f"workers_{w}_drives_{n}": t for (w, n), t in cpu.items()},
        "sensor_build_s": build_s,
        "bare_replay_cpu_s_per_drive": bare,
        "cpu_start_s": {"workers_1": cpu_start1, "workers_2": cpu_start2},
        "cpu_s_per_drive": {"workers_1": cpu1, "workers_2": cpu2},
        "start_s": {"workers_1": start1, "workers_2": start2},
        "s_per_drive": {"workers_1": per1, "workers_2": per2},
        "speedup_2_over_1_whole_run": wall[1, args.drives] / wall[2, args.drives],
        "speedup_2_over_1_steady": per1 / per2,
        "speedup_2_over_1_on_free_cores_from_cpu": 2 * cpu1 / cpu2,
        "overhead_cpu_s_per_drive": cpu1 - bare,
        "drive_hours_per_cpu_hour": {"workers_1": tp_cpu1, "workers_2": tp_cpu2},
        "drive_hours_per_core_hour": {"workers_1": tp1, "workers_2": tp2,
                                      "workers_1_whole_run": whole1,
                                      "workers_2_whole_run": whole2},
    }  # fmt: skip
    core_h_per_car = FLEET_DAY_H / tp_cpu2  # the work itself: a free core per worker
    k = args.machine_cores
    paper = {}
    for cars in (1, 10, 100):
        for machines in (1, 4, 16):
            paper[f"{cars} cars on {machines} x {k} cores"] = (
                cars * core_h_per_car / (machines * k))  # fmt: skip
    figures["fleet_day"] = {"hours_per_car": FLEET_DAY_H, "core_hours_per_car": core_h_per_car,
                            "wall_hours": paper}  # fmt: skip

    print(f"machine: {figures['machine']}")
    print(f"sensor {figures['sensor']}: build {build_s:.2f} s; bare replay {bare:.2f} CPU-s per "
          f"{args.seconds:.0f} s drive ({args.seconds / bare:.0f}x real time, one core)")
    print(f"start-up: {start1:.1f} s wall ({cpu_start1:.1f} CPU-s) in this process, "
          f"{start2:.1f} s wall ({cpu_start2:.1f} CPU-s) for the pool of 2")  # fmt: skip
    print(f"per drive: {per1:.2f} s on 1 worker, {per2:.2f} s on 2 → speed-up "
          f"{per1 / per2:.2f} steady, {figures['speedup_2_over_1_whole_run']:.2f} over the "
          f"whole run of {args.drives} drives")  # fmt: skip
    print(f"CPU per drive: {cpu1:.2f} s on 1 worker, {cpu2:.2f} s on 2 (on two free cores: a "
          f"speed-up of {2 * cpu1 / cpu2:.2f}); overhead per drive "
          f"{1000 * (cpu1 - bare):.0f} CPU-ms ({100 * (cpu1 - bare) / cpu1:.1f} % of a "
          f"drive's {cpu1:.2f} CPU-s)")  # fmt: skip
    print(f"throughput: {tp_cpu1:.0f} / {tp_cpu2:.0f} drive-hours per CPU-hour at 1 / 2 "
          f"workers; by the wall clock x cores here: {tp1:.0f} / {tp2:.0f} (whole runs: "
          f"{whole1:.0f} / {whole2:.0f})")  # fmt: skip
    print(f"a {FLEET_DAY_H:.0f} h fleet day: {core_h_per_car * 60:.1f} core-minutes per car; "
          f"wall clock on N machines of {k} free cores (start-up aside):")
    for name, h in paper.items():
        print(f"  {name:<26} {h * 60:8.2f} min")
    args.json.write_text(json.dumps(figures, indent=2) + "\n")
    print(f"wrote {args.json}")
    tmp.cleanup()


if __name__ == "__main__":
    main()
