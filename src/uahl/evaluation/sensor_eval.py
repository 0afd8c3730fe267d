"""``uahl evaluate``: a sensor folder (and its baselines) scored on a split or a file.

Every estimator is scored by :func:`uahl.evaluation.core.evaluate` on the same windows at
t = L of the chosen scenarios, each scenario filtered as a recording of its own (VMM-2
starts at the scenario's first sample, as in the fusion data D_f). The sensor's estimates
are :func:`uahl.sensor.bundle.batch_estimates` sampled at the windows; a baseline is
predicted on the same windows with its own normaliser.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from uahl.data.recording import Recording
from uahl.data.splits import scenarios_of
from uahl.data.window_rows import WindowSet, window_set
from uahl.data.windows import WindowDataset
from uahl.errors import DataError
from uahl.evaluation import figures
from uahl.evaluation.core import Evaluation, evaluate
from uahl.evaluation.scores import Prediction, uncertainty_scores
from uahl.fusion.registry import KINDS, by_kind
from uahl.ml.registry import BASELINE_DISPLAY_NAMES, ml_display_name
from uahl.progress import progress_bar
from uahl.sensor.bundle import SensorBundle, batch_estimates
from uahl.timing import Stopwatch

#: Table 1 order; the ML row's name depends on the sensor's model, the fusions' rows on
#: the sensor's fitted fusions (their display names, :mod:`uahl.fusion.registry`).
BASELINE_ORDER = BASELINE_DISPLAY_NAMES


@dataclass
class SensorEvaluation:
    evaluation: Evaluation
    windows: WindowSet
    table1_names: list[str]
    table3: dict[str, dict[str, float]]
    variants: list[str]
    fusions: dict[str, str] = field(default_factory=dict)
    """The Table 1 fusions evaluated: fusion key (``DF``) → display name (``UAHL-DF``)."""
    figures: dict[str, Path] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    hypothesis1: dict | None = None
    scenarios: str = "test"
    output: str | None = None
    """Table 1's name of the sensor's output (:func:`output_name`)."""
    coverage_rows: dict = field(default_factory=dict)
    """The evaluated windows per Table 2 condition and |β| bin (beside D_f's)."""
    ml_trust: dict | None = None
    """The online ML trust's s_t (:mod:`uahl.sensor.ml_trust`) over the scored windows and
    at each recording's end; None for a sensor without it."""
    reference_lag: dict | None = None
    """The lag of the reference β after the sensor's output and after VMM-2 over the
    scored scenarios (:func:`reference_lags`)."""


def select_scenarios(
    recordings: Sequence[Recording], scenarios: str, split_ids: dict[str, list[str]] | None
) -> list[Recording]:
    """``all``: every scenario; a split name: that split's scenarios (needs the split)."""
    if scenarios == "all":
        ids = [sc.scenario_id for rec in recordings for sc in rec.scenarios]
    else:
        if split_ids is None or scenarios not in split_ids:
            raise DataError(f"no {scenarios!r} split for this data (use --scenarios all)")
        present = {sc.scenario_id for rec in recordings for sc in rec.scenarios}
        ids = [s for s in split_ids[scenarios] if s in present]
        if not ids:
            raise DataError(
                f"none of the sensor's {scenarios!r} scenarios is in the data "
                "(another data set? score it with --scenarios all)"
            )
    return scenarios_of(recordings, ids)


def baseline_prediction(base, recordings: Sequence[Recording], ws: WindowSet,
                        on_batch=None) -> Prediction:  # fmt: skip
    """A baseline model's β at the windows of ``ws`` (same rows, its own normaliser)."""
    from uahl.ml.pipeline import predict_windows

    w = base.model.window
    if (w.encoder_length, w.context_length, w.forecast_length) != ws.window:
        raise DataError(f"baseline {base.name}: window {w} differs from the sensor's {ws.window}")
    ds = WindowDataset(
        list(recordings),
        encoder_length=w.encoder_length,
        context_length=w.context_length,
        forecast_length=w.forecast_length,
        normalizer=base.normalizer,
        stride=ws.stride,
    )
    if not (
        np.array_equal(ds.row_t, ws.row) and np.array_equal(ds.recording_index, ws.recording_index)
    ):
        raise AssertionError("baseline windows differ from the evaluated windows")
    with torch.inference_mode():
        pred = predict_windows(base.model, ds, on_batch=on_batch)
    if "variance" in pred:
        return Prediction(pred["beta"], pred["variance"], pred.get("nu"), pred.get("delta"))
    return Prediction(pred["beta"])


def output_name(bundle: SensorBundle) -> str:
    """Table 1's name of the sensor's output: ``UAHL (sensor output: UAHL-GDF)``."""
    return f"UAHL (sensor output: {bundle.fusions[bundle.default_fusion].display})"


def fusion_nu(fusion) -> float | None:
    """The fusion's predictive ν (Student-t tails of its recalibration), None: Gaussian."""
    return None if math.isinf(fusion.nu) else fusion.nu


def sensor_predictions(bundle: SensorBundle, per_rec: list[dict], ws: WindowSet):
    """(name → Prediction, extra Spearman signals) of the sensor's components and fusions."""
    at = lambda key: ws.at([e[key] for e in per_rec])  # noqa: E731
    own = "_model" if "variance_ml_model" in per_rec[0] else ""  # not the online trust's
    preds = {
        ml_display_name(bundle.ml_name): Prediction(
            at("beta_ml"), at(f"variance_ml{own}"), at("nu_ml"), delta=at(f"delta_ml{own}")
        ),
        "VMM-1": Prediction(at("beta_vm1"), delta=at("delta_vm1")),
        "VMM-2": Prediction(at("beta_vm2"), at("delta_vm2_paper")),
    }
    for kind in KINDS:  # Table 1's fusions, the variants, Table 3's (a component: as output)
        for key, fusion in by_kind(bundle.fusions, kind).items():
            if kind == "component" and key != bundle.default_fusion:
                continue
            preds[fusion.display] = Prediction(at(f"beta_{key}"), at(f"variance_{key}"),
                                               fusion_nu(fusion))  # fmt: skip
    out = bundle.fusions.get(bundle.default_fusion)
    if out is not None:  # the sensor's output under its own name (Table 1)
        preds[output_name(bundle)] = preds[out.display]
    extra = {}
    if "delta_vm2_adaptive" in per_rec[0]:
        extra["VMM-2 (adaptive δ)"] = at("delta_vm2_adaptive")
    return preds, extra


def trust_summary(bundle: SensorBundle, per_rec: list[dict], ws: WindowSet) -> dict | None:
    """s_t of the online ML trust: quantiles over the scored windows, and at the end of
    each recording (its last scored window)."""
    if bundle.ml_trust is None or "ml_trust" not in per_rec[0]:
        return None
    s = ws.at([e["ml_trust"] for e in per_rec])
    ends = [float(e["ml_trust"][np.isfinite(e["beta_ml"])][-1]) for e in per_rec
            if np.isfinite(e["beta_ml"]).any()]  # fmt: skip
    q = lambda v, p: round(float(np.percentile(v, p)), 3)  # noqa: E731
    return {"prior_s": bundle.ml_trust.prior_s,
            "windows": {"median": q(s, 50), "p90": q(s, 90), "max": q(s, 100)},
            "recording_end": {"median": q(ends, 50), "max": q(ends, 100), "n": len(ends)}}


def reference_lags(bundle: SensorBundle, recs: Sequence[Recording], per_rec: list[dict]
                   ) -> dict:  # fmt: skip
    """The lag (s) of the reference β after the sensor's output and after VMM-2
    (:func:`uahl.data.timing_checks.reference_lag`), with its tolerance and verdict; a
    lag outside it means the reference's clock is offset (``--reference-shift``)."""
    from uahl import signals
    from uahl.data.timing_checks import reference_lag
    from uahl.data.validate import median_period

    wheels = [signals.IDX[k] for k in signals.WHEEL_SPEED_KEYS]
    periods = [median_period(r.time) for r in recs if len(r) > 1]
    period = float(np.median(periods)) if periods else math.nan
    out_key = f"beta_{bundle.default_fusion}"
    names = {"output": out_key if per_rec and out_key in per_rec[0] else "beta_vm2",
             "VMM-2": "beta_vm2"}  # fmt: skip
    out = {}
    for name, key in names.items():
        pieces = [(r.target, e[key], r.inputs[:, wheels].mean(axis=1))
                  for r, e in zip(recs, per_rec, strict=True)]  # fmt: skip
        what = "the sensor's output" if name == "output" else name
        check, corr = reference_lag(pieces, period, what) if np.isfinite(period) else (
            reference_lag([], 1.0, what))  # fmt: skip
        out[name] = {"lag_s": check.measured if check.tested else None,
                     "correlation": round(corr, 3), "tolerance_s": [check.low, check.high],
                     "passed": check.passed, "line": check.line(),
                     "problem": None if check.passed else check.problem({}).message}  # fmt: skip
    return out


def reference_lag_line(lags: dict) -> str:
    """One line: the reference's lag after the sensor's output (a warning outside the
    tolerance)."""
    o = lags["output"]
    if o["problem"]:
        return f"warning: reference β: {o['problem']}"
    lo, hi = o["tolerance_s"]
    if o["lag_s"] is None:
        return (f"reference β lag after the sensor's output: not tested (too little β "
                f"movement or no clear correlation), tolerance [{lo:g}, {hi:g}] s")
    return (f"reference β lag after the sensor's output: {o['lag_s']:+.3f} s "
            f"(tolerance [{lo:g}, {hi:g}] s: ok)")


def _coverage_rows(ws: WindowSet) -> dict:
    from uahl.sensor.fit import coverage_rows

    return coverage_rows(ws.speed, ws.lat_acc, ws.truth)


def _share(bar, windows: int):
    """An ``on_batch`` that advances ``bar`` by this step's share of ``windows`` (the ML
    batches count padded and off-target windows too, so they are rescaled)."""
    return lambda k, n: bar.update(windows * k / n if n else 0)


def _figure_eight(recs: Sequence[Recording], ws: WindowSet) -> int:
    """Index of the figure-eight scenario with the largest |β| (else the largest |β|)."""
    best, best_any = None, 0
    peak = [float(np.nanmax(np.abs(r.target))) for r in recs]
    for i, rec in enumerate(recs):
        if rec.scenarios and rec.scenarios[0].maneuver == "figure_eight":
            if best is None or peak[i] > peak[best]:
                best = i
        if peak[i] > peak[best_any]:
            best_any = i
    return best if best is not None else best_any


def evaluate_sensor(
    bundle: SensorBundle,
    recordings: Sequence[Recording],
    report_dir: str | Path,
    *,
    scenarios: str = "test",
    split_ids: dict[str, list[str]] | None = None,
    stride: int = 1,
    echo: Callable[[str], None] = print,
    progress: bool = True,
) -> SensorEvaluation:
    """Score the sensor, its fusions and baselines; write the figures into ``report_dir``.
    ``progress``: a bar over the windows scored (the sensor's, then each baseline's)."""
    from uahl.physics.hypothesis import hypothesis1, hypothesis1_figure

    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    clock = Stopwatch()
    recs = select_scenarios(recordings, scenarios, split_ids)
    w = bundle.window
    ws = window_set(recs, (w.encoder_length, w.context_length, w.forecast_length), stride=stride)
    echo(f"  {len(recs)} scenario(s), {len(ws)} windows at t = L (stride {stride})")
    baselines = [d for d in BASELINE_ORDER if d in bundle.baselines]
    with progress_bar(total=len(ws) * (1 + len(baselines)), desc="  scoring", unit="windows",
                      disable=not progress) as bar:  # fmt: skip
        per_rec = batch_estimates(bundle, recs, stride=stride, on_batch=_share(bar, len(ws)))
        preds, extra = sensor_predictions(bundle, per_rec, ws)
        clock.lap("sensor_estimates")
        for display in baselines:
            preds[display] = baseline_prediction(bundle.baselines[display], recs, ws,
                                                 on_batch=_share(bar, len(ws)))  # fmt: skip
        clock.lap("baseline_estimates")
    order = [n for n in BASELINE_ORDER if n in preds] + [
        n for n in preds if n not in BASELINE_ORDER]  # fmt: skip
    result = evaluate({n: preds[n] for n in order}, ws, spearman_only=extra)
    if extra:
        vmm2 = preds["VMM-2"]
        adaptive = Prediction(vmm2.beta, extra["VMM-2 (adaptive δ)"])
        result.uncertainty["VMM-2 (adaptive δ)"] = uncertainty_scores(adaptive, ws.truth)
    ml_name = ml_display_name(bundle.ml_name)
    main = {key: f.display for key, f in by_kind(bundle.fusions, "main").items()}
    output = output_name(bundle) if bundle.default_fusion in bundle.fusions else None
    table1_names = [n for n in (*BASELINE_ORDER, ml_name, "VMM-1", "VMM-2", *main.values(),
                                output) if n in preds]  # fmt: skip
    table3 = {f.display: {k: result.table1[f.display][k] for k in ("mae_deg", "maxe_deg")}
              for f in by_kind(bundle.fusions, "ablation").values()}  # fmt: skip
    variants = [f.display for f in by_kind(bundle.fusions, "variant").values()]
    out = SensorEvaluation(result, ws, table1_names, table3, variants, fusions=main,
                           scenarios=scenarios, output=output)  # fmt: skip
    out.coverage_rows = _coverage_rows(ws)
    out.ml_trust = trust_summary(bundle, per_rec, ws)
    out.reference_lag = reference_lags(bundle, recs, per_rec)
    echo(f"  {reference_lag_line(out.reference_lag)}")
    clock.lap("scores")

    # Figures.
    yaw_res = ws.at([e["delta_vm1"] for e in per_rec])
    beta_res = np.abs(preds["VMM-1"].beta - ws.truth)
    if len(ws) >= 3 and np.ptp(yaw_res) > 0:
        h1 = hypothesis1(yaw_res, beta_res)
        out.hypothesis1 = h1.to_dict()
        out.figures["hypothesis1"] = hypothesis1_figure(
            yaw_res, beta_res, h1, report_dir / "hypothesis1_residuals.png"
        )
    shown = [ml_name, "VMM-1", "VMM-2", *main.values()]
    out.figures["beta_bins"] = figures.beta_bin_figure(
        {n: preds[n].beta for n in shown}, ws.truth, report_dir / "mae_per_beta_bin.png"
    )
    k = _figure_eight(recs, ws)
    one = batch_estimates(bundle, [recs[k]])[0]
    ok = np.isfinite(one["beta_ml"])
    series = {ml_name: (one["beta_ml"][ok], one.get("variance_ml_model", one["variance_ml"])[ok]),
              "VMM-1": (one["beta_vm1"][ok], None),
              "VMM-2": (one["beta_vm2"][ok], one["delta_vm2_paper"][ok])}  # fmt: skip
    for key, name in main.items():
        series[name] = (one[f"beta_{key}"][ok], one[f"variance_{key}"][ok])
    maneuver = recs[k].scenarios[0].maneuver or "scenario"
    out.figures["time_series"] = figures.time_series_figure(
        recs[k].time[ok], recs[k].target[ok], series, report_dir / "figure_eight.png",
        title=f"{maneuver} {recs[k].name} ({scenarios} split)",
    )  # fmt: skip
    rel = {n: result.reliability[n] for n in [ml_name, *main.values()]
           if n in result.reliability}  # fmt: skip
    out.figures["reliability"] = figures.reliability_figure(rel, report_dir / "reliability.png")
    clock.lap("figures")
    out.timings_s = clock.timings
    return out
