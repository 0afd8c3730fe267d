"""``uahl demo`` / ``uahl reproduce``: the paper's pipeline end to end on the simulated
benchmark.

Simulate the benchmark → fit the sensor (split, vehicle, VMM-2, Informer*, D_f, EF / DF /
GF) and the Table 1 baselines with one training budget → evaluate every estimator on the
test scenarios at t = L → ``OUT/report/`` (report.md, figures, tables.json). The sensor is
left in ``OUT/sensor/``. One seed controls everything; every stage is timed.

The demo's budget (2 CPU cores, about 10 minutes): the compact ML preset with
``epochs`` epochs on every ``train_stride``-th training window, the same for every model;
the test windows are scored at every ``eval_stride``-th t = L. ``reproduce`` runs the
paper's sizes (every window, 20 epochs, d = 512) and resumes: the benchmark is simulated
once and each model's training continues from its last saved epoch.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from uahl.atomic import jsonable, write_text_atomic
from uahl.config import Config, Constraints, Interval, Options
from uahl.ml.registry import BASELINES
from uahl.timing import Stopwatch


@dataclass(frozen=True)
class DemoConfig(Config):
    """What the demo runs (defaults: the ≈5 h default benchmark in about 10 minutes)."""

    out_dir: Path = Path("uahl-demo")
    benchmark: str = "default"
    """Simulator preset: ``default`` (≈5 h, the embedded benchmark) or ``small`` (minutes)."""
    hours: float | None = None
    seed: int = 0
    workers: int = 2
    model: str = "informer_star"
    ml_preset: str = "compact"
    epochs: int | None = 3
    """Epochs of every ML model (None: the preset's)."""
    train_stride: int | None = 25
    """Every how many training windows (None: the preset's)."""
    baselines: tuple[str, ...] = BASELINES
    ml_candidates: tuple[str, ...] = ("ann_sse",)
    """Networks tried as the ML component beside ``model`` (FitConfig.ml_candidates), each
    with a Student-t head trained faithfully on the same budget: ANN-SSE costs about a tenth
    of Informer*'s training and scored 0.081° against the exact β on the demo's benchmark
    (Informer* 0.105°; docs/ml.md, "Training strategies"); the sensor keeps the one of the
    lower validation MAE. FitConfig's default stays the paper's Informer* alone."""
    fusion_stride: int = 1
    """Every how many windows of fusion-fit / fusion-check enter D_f (1: all; measured on
    the default benchmark, the gated DF 0.189° MAE at stride 4, 0.166° at stride 1)."""
    eval_stride: int = 5
    resume: bool = False
    progress: bool = True

    _constraints: ClassVar[Constraints] = {
        "benchmark": [Options(("default", "small"))],
        "hours": [None, Interval(float, 0, None, closed="neither")],
        "seed": [Interval(int, 0, None)],
        "workers": [Interval(int, 1, None)],
        "ml_preset": [Options(("compact", "paper"))],
        "epochs": [None, Interval(int, 1, None)],
        "train_stride": [None, Interval(int, 1, None)],
        "fusion_stride": [Interval(int, 1, None)],
        "eval_stride": [Interval(int, 1, None)],
    }

    @classmethod
    def paper(cls, **overrides: Any) -> DemoConfig:
        """``uahl reproduce --preset paper``: the paper's sizes, resumable."""
        base = dict(ml_preset="paper", epochs=None, train_stride=None, fusion_stride=1,
                    eval_stride=1, resume=True)  # fmt: skip
        return cls(**{**base, **overrides})


@dataclass
class DemoResult:
    tables: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    report: Path | None = None
    sensor: Path | None = None


def environment() -> dict[str, Any]:
    """Threads, cores and library versions of this run (numbers move with them)."""
    import os
    import platform

    import torch

    from uahl.sensor.bundle import _versions

    return {"torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
            "python": platform.python_version(), "versions": _versions()}  # fmt: skip


def _simulate(config: DemoConfig, data_dir: Path, echo: Callable[[str], None]):
    from uahl.data.io import load_dataset
    from uahl.data.recording import EXACT_BETA
    from uahl.simulate import BenchmarkConfig, generate_benchmark

    if config.resume and (data_dir / "manifest.json").is_file():
        echo(f"      reusing the simulated benchmark in {data_dir}")
        return load_dataset(data_dir)
    overrides = {} if config.hours is None else {"hours": config.hours}
    bench = BenchmarkConfig.preset(config.benchmark, **overrides)
    # The exact β goes into the files, so that the report scores against it too and shows
    # the reference's own error, also when a rerun reads the files back.
    return generate_benchmark(bench, out_dir=data_dir, seed=config.seed, workers=config.workers,
                              include_truth=(EXACT_BETA,))


DEMO_GF_COMPONENTS = (1, 2, 3, 4)
"""GF's candidate component counts in the demo (``uahl fit`` tries 1, 2, 3, 4, 6, 8). On
the default benchmark's seed-0 fusion data the check CRPS rises with K from K = 1 on
(0.17°, 0.23°, 0.23°, 0.24°, 0.24°, 0.25° for K = 1, 2, 3, 4, 6, 8), and the fits with
K = 6 and 8 take 33 of the search's 48 s."""


def run_demo(config: DemoConfig, echo: Callable[[str], None] = print) -> DemoResult:
    """Run every stage; print progress and the tables; return the tables and timings."""
    from uahl.evaluation.report import format_tables
    from uahl.evaluation.run import run_evaluation
    from uahl.sensor.fit import FitConfig, fit_sensor

    out = Path(config.out_dir)
    result = DemoResult()
    clock = Stopwatch(result.timings_s, digits=1)
    echo(f"[1/3] simulating the {config.benchmark!r} benchmark into {out / 'data'} ...")
    recordings = _simulate(config, out / "data", echo)
    n = sum(len(r) for r in recordings)
    echo(f"      {len(recordings)} recordings, {n} samples ({n / 50 / 3600:.2f} h)")
    clock.lap("simulate")

    fit_config = FitConfig(
        preset=config.ml_preset,
        ml_model=config.model,
        ml_candidates=tuple(config.ml_candidates),
        seed=config.seed,
        epochs=config.epochs,
        train_stride=config.train_stride,
        baselines=tuple(config.baselines),
        fusion_stride=config.fusion_stride,
        gf_components=DEMO_GF_COMPONENTS,
        # The small benchmark's few short scenarios: a larger validation share, so that
        # fusion-fit and fusion-check both get scenarios.
        split_fractions=(0.7, 0.1, 0.2) if config.benchmark == "default" else (0.5, 0.3, 0.2),
        progress=config.progress,
        workers=config.workers,
    )
    echo(f"[2/3] fitting the sensor and {len(config.baselines)} baselines into {out / 'sensor'}")
    _, fit_report = fit_sensor(recordings, out / "sensor", fit_config, work_dir=out / "training",
                               resume=config.resume, echo=echo)  # fmt: skip
    for stage, seconds in fit_report.timings_s.items():
        result.timings_s[f"fit/{stage}"] = seconds
    clock.lap("fit")

    echo(f"[3/3] evaluating every estimator on the test scenarios into {out / 'report'} ...")
    ev = run_evaluation(out / "sensor", out / "data", out / "report", scenarios="test",
                        stride=config.eval_stride, echo=echo, progress=config.progress,
                        extra_context={"demo": jsonable(asdict(config)),
                                       "environment": environment()})  # fmt: skip
    for stage, seconds in ev.timings_s.items():
        result.timings_s[f"evaluate/{stage}"] = seconds
    clock.lap("evaluate")
    result.timings_s["total"] = clock.total()
    result.tables = json.loads((out / "report" / "tables.json").read_text())
    result.report, result.sensor = out / "report" / "report.md", out / "sensor"
    # The stage timings of the whole run go beside the report.
    write_text_atomic(out / "report" / "timings.json", json.dumps(result.timings_s, indent=2))
    echo(format_tables(ev))
    echo("stage timings [s]: " + ", ".join(f"{k} {v}" for k, v in result.timings_s.items()
                                            if "/" not in k))  # fmt: skip
    echo(f"wrote {result.report} and tables.json; the sensor: {out / 'sensor'}")
    return result
