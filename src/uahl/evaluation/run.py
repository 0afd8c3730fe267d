"""Data path → recordings; sensor folder + data → report folder (``uahl evaluate``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from uahl.data.recording import Recording
from uahl.errors import DataError
from uahl.evaluation.report import write_report
from uahl.evaluation.sensor_eval import SensorEvaluation, evaluate_sensor


def load_data(path: str | Path) -> list[Recording]:
    """A dataset folder (with or without manifest.json) or one recording file.

    In a folder without a manifest, files that are not onboard recordings (e.g. the
    ReV-StED sample's raw ADMA log) are left out by their header; if none is left, the
    error names the folder.
    """
    from uahl.data.io import load_dataset, onboard_files, read_recording
    from uahl.data.manifest import MANIFEST_NAME

    path = Path(path)
    if path.is_file():
        return [read_recording(path, allow_target_nan=True)]
    if not path.is_dir():
        raise DataError("no such file or folder", file=str(path))
    if (path / MANIFEST_NAME).is_file():
        return load_dataset(path)
    files = onboard_files(path)
    if not files:
        raise DataError("no onboard recording (ReV-StED or canonical file) found", file=str(path))
    return [read_recording(p, allow_target_nan=True) for p in files]


def run_evaluation(
    sensor_dir: str | Path,
    data: str | Path,
    report_dir: str | Path,
    *,
    scenarios: str = "test",
    stride: int = 1,
    echo: Callable[[str], None] = print,
    extra_context: dict | None = None,
    progress: bool = True,
    reference_shift_s: float = 0.0,
) -> SensorEvaluation:
    """Load the sensor and the data, score every estimator, write report.md/tables.json.

    ``scenarios``: a split name of the sensor's ``split.json`` or ``all``. Data the sensor
    was not fitted on (a real file) has none of its scenarios: it is scored whole
    (zero-shot) when ``scenarios`` is ``test`` and no test scenario is present.
    ``progress``: a bar over the windows scored. ``reference_shift_s``: a stated clock
    offset of the reference β corrected before scoring (read that many seconds later,
    :mod:`uahl.data.shift`); the report states the reference's measured lag either way.
    """
    from uahl.data.continuous import load_for_split
    from uahl.data.splits import read_split
    from uahl.sensor import load

    start = time.perf_counter()
    bundle = load(sensor_dir)
    split_path = Path(sensor_dir) / "split.json"
    split = read_split(split_path) if split_path.is_file() else None
    # A time-continuous split: rows as stored, its pieces as the scenarios.
    recordings = load_for_split(data, split, load_scenario_data=load_data)
    if reference_shift_s:
        from uahl.data.shift import shift_channels

        key = {"sideslip": reference_shift_s}
        recordings = [shift_channels(r, key) for r in recordings]
        echo(f"  the reference β read {reference_shift_s:+g} s later (--reference-shift)")
    split_ids = None
    if split is not None:
        split_ids = {k: getattr(split, k) for k in ("train", "validation", "test",
                                                     "fusion_fit", "fusion_check")}  # fmt: skip
    present = {sc.scenario_id for rec in recordings for sc in rec.scenarios}
    zero_shot = split_ids is None or not present & set().union(*split_ids.values())
    if zero_shot and scenarios == "test":
        echo("  none of the sensor's scenarios is in the data: scoring it whole (zero-shot)")
        scenarios = "all"
    ev = evaluate_sensor(bundle, recordings, report_dir, scenarios=scenarios,
                         split_ids=split_ids, stride=stride, echo=echo,
                         progress=progress)  # fmt: skip
    ev.timings_s["total"] = round(time.perf_counter() - start, 2)
    m = bundle.manifest
    context = {
        "data": str(data),
        "zero_shot": zero_shot,
        "stride": stride,
        "sensor": str(sensor_dir),
        "seed": m.get("seed"),
        "config": m.get("config"),
        "training": m.get("training"),
        "training_budget": m.get("training_budget"),
        "fusion_data": m.get("fusion_data"),
        "choices": m.get("choices"),
        "uncertainty_key": bundle.uncertainty_key,
        "default_fusion": bundle.default_fusion,
        "fit_timings_s": m.get("timings_s"),
        **({"reference_shift_s": reference_shift_s} if reference_shift_s else {}),
        **(extra_context or {}),
    }
    write_report(ev, report_dir, context)
    return ev
