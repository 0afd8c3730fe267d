"""Score a sensor folder on a dataset folder or file with the one evaluator and print
Table 1, Table 2, Table 3 and the uncertainty scores (what ``uahl evaluate`` writes).

    python bench/evaluate_sensor.py SENSOR_DIR DATA [--scenarios test] [--report DIR]
        [--stride 1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uahl.evaluation.report import format_tables
from uahl.evaluation.run import run_evaluation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sensor", type=Path)
    ap.add_argument("data", type=Path)
    ap.add_argument("--scenarios", default="test")
    ap.add_argument("--report", type=Path, default=Path("bench-report"))
    ap.add_argument("--stride", type=int, default=1)
    args = ap.parse_args()
    ev = run_evaluation(args.sensor, args.data, args.report, scenarios=args.scenarios,
                        stride=args.stride)  # fmt: skip
    print(format_tables(ev))
    print(f"timings [s]: {ev.timings_s}")


if __name__ == "__main__":
    main()
