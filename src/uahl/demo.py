"""``uahl demo``: the whole pipeline that exists, on the embedded simulated benchmark.

Simulate → scenario split → identify the vehicle → fit VMM-2's noise → VMM-1 / VMM-2 on
the test scenarios → train Informer* (compact) → evaluate everything at t = L on the same
test windows (Table 1 / Table 2 style) → say which stages of the paper are still missing.
Everything is written under one output folder; one seed controls it all.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from uahl import metrics
from uahl.atomic import write_text_atomic
from uahl.signals import IDX

#: Stages of the paper that later issues bring; printed so a user knows what is missing.
MISSING_STAGES = (
    "uncertainty-aware fusion: expert rules (EF), deep fusion MLP (DF), Gaussian mixture "
    "regression (GF)",
    "evaluation package: full Table 1-3, β-bin MAE figure, figure-eight time series, "
    "reliability plots and CRPS for every fusion",
    "streaming real-time sensor (one CAN sample in, β with uncertainty out) and ONNX export",
)


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs. Defaults: the default ≈5 h benchmark and the compact ML preset."""

    out_dir: Path = Path("uahl-demo")
    benchmark: str = "default"
    """Simulator preset: ``default`` (≈5 h, the embedded benchmark) or ``small`` (minutes)."""
    hours: float | None = None
    """Override the preset's duration."""
    seed: int = 0
    workers: int = 2
    model: str = "informer_star"
    ml_preset: str = "compact"
    epochs: int | None = None
    """Override the ML preset's epoch count (None: the compact preset's 5, early stopping)."""
    progress: bool = True

    def __post_init__(self) -> None:
        if self.benchmark not in ("default", "small"):
            raise ValueError(f"benchmark must be 'default' or 'small', got {self.benchmark!r}")
        if self.hours is not None and not (self.hours > 0 and math.isfinite(self.hours)):
            raise ValueError(f"hours must be positive, got {self.hours}")
        if self.epochs is not None and self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


@dataclass
class DemoResult:
    table1: dict[str, dict[str, float]] = field(default_factory=dict)
    table2: dict[str, dict[str, float]] = field(default_factory=dict)
    uncertainty: dict[str, float] = field(default_factory=dict)
    identified: dict[str, list[float]] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    n_test_windows: int = 0
    missing: tuple[str, ...] = MISSING_STAGES


def run_demo(config: DemoConfig, echo: Callable[[str], None] = print) -> DemoResult:
    """Run every stage that exists; print progress and tables; return and save the result."""
    from uahl.data.splits import split_scenarios, write_split
    from uahl.data.windows import WindowDataset
    from uahl.ml.checkpoint import load_model
    from uahl.ml.pipeline import predict_windows, train_on_folder
    from uahl.physics.api import vmm_outputs
    from uahl.physics.hypothesis import hypothesis1
    from uahl.physics.identification import identify
    from uahl.physics.noise import fit_vmm2
    from uahl.physics.params import VehicleParams
    from uahl.simulate import BenchmarkConfig, generate_benchmark

    out = Path(config.out_dir)
    result = DemoResult()
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        result.timings_s[name] = round(now - clock, 2)
        clock = now

    # 1. Data: the embedded benchmark in the ReV-StED schema, then a scenario split.
    overrides = {} if config.hours is None else {"hours": config.hours}
    bench_config = BenchmarkConfig.preset(config.benchmark, **overrides)
    echo(f"[1/5] simulating the {config.benchmark!r} benchmark into {out / 'data'} ...")
    recordings = generate_benchmark(
        bench_config, out_dir=out / "data", seed=config.seed, workers=config.workers
    )
    n_samples = sum(len(r) for r in recordings)
    echo(f"      {len(recordings)} recordings, {n_samples} samples ({n_samples / 50 / 3600:.2f} h)")
    split = split_scenarios(recordings, seed=config.seed)
    write_split(out / "split.json", split)
    lap("simulate+split")

    def scenarios_of(ids) -> list:
        wanted = set(ids)
        return [
            rec.scenario(sc.scenario_id)
            for rec in recordings
            for sc in rec.scenarios
            if sc.scenario_id in wanted
        ]

    train, validation, test = (
        scenarios_of(split.train),
        scenarios_of(split.validation),
        scenarios_of(split.test),
    )
    echo(
        f"      split by scenario: {len(train)} train / {len(validation)} validation / "
        f"{len(test)} test"
    )

    # 2. Physics: identify the vehicle on train, fit VMM-2's noise (R train, Q validation).
    echo("[2/5] identifying vehicle parameters on the training scenarios ...")
    ident = identify(train, VehicleParams())
    params = ident.params
    params.save(out / "vehicle_params.json")
    for est in ident.estimates.values():
        result.identified[est.name] = [est.value, est.low, est.high]
    echo("      " + ident.report().replace("\n", "\n      "))
    fit = fit_vmm2(params, train, validation)
    fit.model.save(out / "vmm2.json")
    echo(
        "      VMM-2 measurement chosen by validation MAE: "
        + ", ".join(f"{k} {v:.3f} deg" for k, v in fit.validation_mae_deg.items())
    )
    lap("identify+fit_vmm2")

    # 3. ML: train Informer* on the same split.
    echo(f"[3/5] training {config.model} ({config.ml_preset} preset) ...")
    train_overrides = {"seed": config.seed, "progress": config.progress}
    if config.epochs is not None:
        train_overrides["epochs"] = config.epochs
    train_on_folder(
        out / "data",
        out / "ml",
        model=config.model,
        preset=config.ml_preset,
        split_file=out / "split.json",
        train_overrides=train_overrides,
    )
    lap("train_ml")

    # 4. Evaluate every estimator on the same test windows at t = L.
    echo("[4/5] evaluating on the test scenarios at t = L ...")
    model, normalizer, _ = load_model(out / "ml")
    w = model.window
    dataset = WindowDataset(
        test,
        encoder_length=w.encoder_length,
        context_length=w.context_length,
        forecast_length=w.forecast_length,
        normalizer=normalizer,
    )
    import torch

    with torch.inference_mode():
        ml = predict_windows(model, dataset)
    vmm = vmm_outputs(test, params, fit.model)
    rec_idx, rows = dataset.recording_index, dataset.row_t

    def at_windows(values: list[np.ndarray]) -> np.ndarray:
        return np.concatenate([values[i][rows[rec_idx == i]] for i in np.unique(rec_idx)])

    order = np.concatenate([np.flatnonzero(rec_idx == i) for i in np.unique(rec_idx)])
    truth = at_windows([r.target for r in test])
    speed = at_windows([r.inputs[:, IDX["speedometer"]] for r in test])
    lat_acc = at_windows([r.inputs[:, IDX["lateral_acceleration"]] for r in test])
    estimates = {
        "ML (Informer*)": ml["beta"][order],
        "VMM-1": at_windows([o["beta_vm1"] for o in vmm]),
        "VMM-2": at_windows([o["beta_vm2"] for o in vmm]),
    }
    result.n_test_windows = int(truth.size)
    for name, est in estimates.items():
        result.table1[name] = metrics.point_metrics(est, truth).as_row()
        result.table2[name] = {
            cond: mae for cond, (mae, _n) in metrics.table2_mae(est, truth, speed, lat_acc).items()
        }
    if "sigma" in ml:
        mu, sigma, nu = ml["beta"][order], ml["sigma"][order], ml["nu"][order]
        from scipy import stats

        half = sigma * stats.t.ppf(0.95, nu)
        result.uncertainty = {
            "Informer* NLL (beta in deg)": metrics.student_t_nll(
                np.degrees(mu), np.degrees(sigma), nu, np.degrees(truth)
            ),
            "Informer* 90% interval coverage": metrics.interval_coverage(
                mu - half, mu + half, truth
            ),
        }
    # Hypothesis 1: δ_vm1 is the yaw-rate residual |ψ̇_vm1 − ψ̇_obd| (Eq. 10).
    h1 = hypothesis1(at_windows([o["delta_vm1"] for o in vmm]), np.abs(estimates["VMM-1"] - truth))
    result.uncertainty["Hypothesis 1: Pearson r of VMM-1 yaw-rate vs beta residual"] = h1.r
    lap("evaluate")

    # 5. Report.
    echo("[5/5] results\n" + format_report(result))
    write_text_atomic(out / "summary.json", json.dumps(asdict(result), indent=2) + "\n")
    echo(f"wrote {out / 'summary.json'}")
    return result


def _cell(value: float, width: int) -> str:
    return f"{'- (no samples)':>{width}}" if math.isnan(value) else f"{value:>{width}.3f}"


def format_report(result: DemoResult) -> str:
    lines = [f"Table 1 (test scenarios, {result.n_test_windows} windows at t = L)"]
    lines.append(f"  {'model':<16}{'MAE [deg]':>11}{'MSE [deg2]':>12}{'MaxE [deg]':>12}")
    for name, row in result.table1.items():
        lines.append(f"  {name:<16}" + "".join(f"{v:>12.3f}" for v in row.values()))
    conds = list(next(iter(result.table2.values())))
    lines.append("Table 2 (MAE [deg] by condition)")
    lines.append(f"  {'model':<16}" + "".join(f"{c:>20}" for c in conds))
    for name, row in result.table2.items():
        lines.append(f"  {name:<16}" + "".join(_cell(row[c], 20) for c in conds))
    for name, value in result.uncertainty.items():
        lines.append(f"{name}: {value:.3f}")
    lines.append("timings [s]: " + ", ".join(f"{k} {v}" for k, v in result.timings_s.items()))
    lines.append("not yet in the package (later issues):")
    lines += [f"  - {m}" for m in result.missing]
    return "\n".join(lines)
