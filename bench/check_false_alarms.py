"""False alarms and detection rates of the consistency and timing checks (docs/data.md).

    python bench/check_false_alarms.py PATH [PATH ...] [--faults] [--json OUT.json]

PATH: a dataset folder (``uahl simulate``; with or without a manifest) or one CSV/Parquet
file (the real ReV-StED sample). Every file is read the way the readers read it
(:func:`uahl.data.io.read_recording`: a refusal or a warning is a false alarm on clean
data) and every check of ``uahl data check`` (:func:`uahl.data.check_report.check_recording`)
is measured on the whole file and on each 60 s block of the stream
(:mod:`uahl.sensor.stream_checks`). Prints per check its tolerance band, the clean range
over files and over blocks, and how many files and blocks it fires on.

``--faults``: also the detection rate on the same files of a wrong scale on each channel
(a factor drawn from 1.5-2.5 and one from 2.5-10, or their inverses) and of a clock offset
of one channel or of the four wheel speeds (0.1, 0.2, 0.3 and 0.5 s late), one draw per
file. Gaps are read as logged (``allow_gaps``): they are another check.
"""

from __future__ import annotations

import argparse
import json
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from uahl import signals
from uahl.data import io, validate
from uahl.data.check_report import check_recording
from uahl.data.consistency import check_physics, scale_checks
from uahl.data.manifest import MANIFEST_NAME
from uahl.data.shift import shift_channels
from uahl.data.tables import CSV_SUFFIXES, PARQUET_SUFFIXES
from uahl.data.timing_checks import rate_check, signal_lags
from uahl.errors import DataError
from uahl.sensor.stream_checks import BLOCK_S

SCALED = ("yaw_rate", "lateral_acceleration", "steering_wheel_angle", "speedometer",
          "wheel_speed_rr")  # fmt: skip
LATE = ("yaw_rate", "lateral_acceleration", "steering_wheel_angle", "wheel_speeds")
OFFSETS_S = (0.1, 0.2, 0.3, 0.5)
FACTOR_BINS = ((1.5, 2.5), (2.5, 10.0))


def files_of(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if (path / MANIFEST_NAME).is_file():
        from uahl.data.manifest import read_manifest

        return [path / e.file for e in read_manifest(path).recordings]
    suffixes = CSV_SUFFIXES + PARQUET_SUFFIXES
    return sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in suffixes)


def read_clean(path: Path) -> tuple[object, list[str]]:
    """The recording as read (refusal raised) and the warnings the reader gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = io.read_recording(path, allow_target_nan=True, allow_gaps=True)
    return rec, [str(w.message) for w in caught]


def checks_of(time: np.ndarray, inputs: np.ndarray) -> list:
    clean = validate.undamaged_rows(inputs)
    ratios = validate.physics_ratios(inputs[clean])
    return [*scale_checks(ratios), *signal_lags(time, inputs), rate_check(time)]


def blocks(rec) -> list[tuple[np.ndarray, np.ndarray]]:
    n = int(round(BLOCK_S * signals.SAMPLE_RATE_HZ))
    return [(rec.time[i:i + n], rec.inputs[i:i + n]) for i in range(0, len(rec) - n + 1, n)]


def fires(time: np.ndarray, inputs: np.ndarray) -> bool:
    """Whether a reader or the stream would refuse or flag this piece."""
    clean = validate.undamaged_rows(inputs)
    refused = any(p.fatal for p in check_physics(inputs[clean], names={}))
    return refused or any(not c.passed for c in checks_of(time, inputs))


def measure(paths: list[Path], faults: bool, seed: int = 37) -> dict:
    rng = np.random.default_rng(seed)
    values: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    fired: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    bands: dict[str, tuple[float, float, str]] = {}
    counts = {"files": 0, "blocks": 0, "hours": 0.0}
    refused, flagged = [], []
    detect: dict[str, list[int]] = defaultdict(list)
    for path in paths:
        try:
            rec, warned = read_clean(path)
        except DataError as error:
            refused.append(f"{path}: {error}")
            continue
        if warned:
            flagged.append(f"{path}: {warned}")
        counts["files"] += 1
        counts["hours"] += len(rec) / signals.SAMPLE_RATE_HZ / 3600
        report = check_recording(rec)
        for c in report.checks:
            bands[c.name] = (c.low, c.high, c.unit)
            if c.tested:
                values["file"][c.name].append(float(c.measured))
            fired["file"][c.name] += not c.passed
        for time, inputs in blocks(rec):
            counts["blocks"] += 1
            for c in checks_of(time, inputs):
                if c.tested:
                    values["block"][c.name].append(float(c.measured))
                fired["block"][c.name] += not c.passed
            clean = validate.undamaged_rows(inputs)
            fired["block"]["physics_refusal"] += any(
                p.fatal for p in check_physics(inputs[clean], names={}))  # fmt: skip
        if faults:
            for key in SCALED:
                for lo, hi in FACTOR_BINS:
                    f = float(rng.uniform(lo, hi)) ** float(rng.choice([-1, 1]))
                    inputs = rec.inputs.copy()
                    inputs[:, signals.IDX[key]] *= f
                    detect[f"scale {key} x{lo:g}-{hi:g}"].append(int(fires(rec.time, inputs)))
            for key in LATE:
                for offset in OFFSETS_S:
                    keys = signals.WHEEL_SPEED_KEYS if key == "wheel_speeds" else (key,)
                    lagged = shift_channels(rec, dict.fromkeys(keys, -offset))
                    detect[f"late {key} {offset:g} s"].append(
                        int(fires(lagged.time, lagged.inputs)))  # fmt: skip
    out = {"counts": counts, "refused": refused, "flagged": flagged, "checks": {}}
    for name, (lo, hi, unit) in bands.items():
        row = {"band": [lo, hi], "unit": unit}
        for where in ("file", "block"):
            v = values[where][name]
            row[where] = {"n_tested": len(v), "min": min(v) if v else None,
                          "max": max(v) if v else None, "fired": fired[where][name]}  # fmt: skip
        out["checks"][name] = row
    out["block_physics_refusals"] = fired["block"]["physics_refusal"]
    out["detection"] = {k: [sum(v), len(v)] for k, v in detect.items()}
    return out


def print_table(result: dict) -> None:
    c = result["counts"]
    print(f"{c['files']} files, {c['hours']:.2f} h, {c['blocks']} blocks of {BLOCK_S:g} s")
    print(f"refused on read: {len(result['refused'])}, warned on read: {len(result['flagged'])}")
    for line in result["refused"] + result["flagged"]:
        print("  ", line)

    def g(x):
        return "n/a" if x is None else f"{x:.3g}"

    print(f"{'check':<20} {'band':>16}  {'files: range':>20} {'fired':>7}  "
          f"{'blocks: range':>20} {'fired':>9}")
    for name, row in result["checks"].items():
        f, b = row["file"], row["block"]
        band = f"[{g(row['band'][0])}, {g(row['band'][1])}]{row['unit']}"
        print(f"{name:<20} {band:>16}  {g(f['min']) + '..' + g(f['max']):>20} "
              f"{f['fired']:>3}/{f['n_tested']:<3}  {g(b['min']) + '..' + g(b['max']):>20} "
              f"{b['fired']:>4}/{b['n_tested']:<4}")
    print(f"blocks refused by the unit/sign/scale tests: {result['block_physics_refusals']}")
    for key, (hit, n) in result["detection"].items():
        print(f"detected {key:<32} {hit}/{n}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path)
    parser.add_argument("--faults", action="store_true")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    paths = [f for p in args.paths for f in files_of(p)]
    result = measure(paths, args.faults)
    print_table(result)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
