"""``uahl fit``: data → split → vehicle → VMM-2 → ML → D_f → EF, DF, GF → a sensor folder.

Steps (docs/conventions.md, "Splits", "Fusion"):

1. Scenario split 70:10:20 (seeded), the validation scenarios split again into
   fusion-fit / fusion-check (:func:`uahl.data.splits.split_fusion`).
2. Vehicle parameters identified on train; VMM-2's R on train, Q on validation.
3. The ML model (Informer* by default; any registered model with a Student-t head) trained
   on train, early-stopped on validation. Baselines for Table 1 get the very same budget:
   the same windows (stride), epochs, patience and early stopping.
4. The fusion dataset D_f: h = [β_ml, δ_ml, β_vm1, δ_vm1, β_vm2, δ_vm2] (plus v_s, a_y
   for EF and the context of the gated DF) and y at t = L for every window of the
   fusion-fit and fusion-check scenarios, which the ML model never trained on.
5. Every fusion of :data:`uahl.fusion.FUSIONS` (EF, DF, GDF, GF, variants, each component
   alone): EF and GF fitted on fusion-fit with their rule / component count chosen on
   fusion-check, DF and GDF cross-fitted over both halves; every variance recalibrated
   on fusion-check (out-of-fold rows for a cross-fit).
6. The sensor's output chosen on fusion-check (:func:`choose_output`), never on test.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from uahl.atomic import jsonable
from uahl.data.recording import Recording
from uahl.data.splits import SplitManifest, scenarios_of, split_scenarios, write_split
from uahl.data.window_rows import window_set
from uahl.errors import ConfigError, DataError
from uahl.fusion import (
    FUSION_SPECS,
    FUSIONS,
    OUTPUT_KINDS,
    FittedFusion,
    FusionSpec,
    cross_fit,
    fitted,
    fusion_matrix,
)
from uahl.metrics import predictive_crps_rows, table2_masks, unit_quantile
from uahl.sensor.bundle import (
    SensorBundle,
    component_arrays,
    ml_estimates,
    save,
    vmm_estimates,
)
from uahl.sensor.fit_config import FitConfig, FitReport, fingerprint
from uahl.sensor.ml_trust import OnlineReference, disagreement_by_condition, pooled
from uahl.sensor.training import RECIPE_KEYS, train_baselines, train_ml_component
from uahl.signals import DEG
from uahl.timing import Stopwatch

# ------------------------------------------------------------------ fusion data


def components(bundle: SensorBundle, recordings: Sequence[Recording], *, stride: int = 1):
    """Per recording: the named component arrays per sample (no fusion)."""
    ml = ml_estimates(bundle.ml_model, bundle.normalizer, recordings, stride=stride)
    vmm = vmm_estimates(bundle, recordings)
    return [
        component_arrays(m, v, rec, bundle.uncertainty_key, bundle.ml_variance_scale)
        for rec, m, v in zip(recordings, ml, vmm, strict=True)
    ]


@dataclass
class FusionData:
    """D_f at t = L: the component columns and y for a set of windows."""

    columns: dict[str, np.ndarray]
    y: np.ndarray
    groups: np.ndarray | None = None
    """The scenario (recording index) of each row: what the output rule resamples."""

    def X(self, names: Sequence[str]) -> np.ndarray:
        return fusion_matrix(self.columns, names)

    def __len__(self) -> int:
        return int(self.y.size)


def fusion_data(
    bundle: SensorBundle, recordings: Sequence[Recording], *, stride: int = 1
) -> FusionData:
    """D_f of the given scenario recordings at every stride-th window's t = L."""
    w = bundle.window
    ws = window_set(
        recordings, (w.encoder_length, w.context_length, w.forecast_length), stride=stride
    )
    comp = components(bundle, recordings, stride=stride)
    keys = comp[0].keys()
    columns = {k: ws.at([c[k] for c in comp]) for k in keys}
    columns["lat_acc"] = ws.lat_acc
    return FusionData(columns, ws.truth, ws.recording_index)


BETA_BINS_DEG = (0.0, 1.0, 2.0, 4.0, 7.5, 12.0, float("inf"))
"""|β| bins (deg) of the rows-per-bin table of D_f and test."""


def coverage_rows(speed: np.ndarray, lat_acc: np.ndarray, truth: np.ndarray) -> dict:
    """Rows per Table 2 condition and per |β| bin (:data:`BETA_BINS_DEG`)."""
    edges = np.asarray(BETA_BINS_DEG)
    counts, _ = np.histogram(np.abs(truth) / DEG, bins=edges)
    labels = [f"{a:g}-{b:g}" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return {"rows": int(truth.size),
            "conditions": {c: int(m.sum()) for c, m in table2_masks(speed, lat_acc).items()},
            "abs_beta_deg": dict(zip(labels, (int(n) for n in counts), strict=True))}  # fmt: skip


# ------------------------------------------------------------------ fusions


def _fitted_here(spec: FusionSpec, config: FitConfig, other_delta: str | None) -> bool:
    """Whether this fit fits ``spec``: a Table 3 ablation only with ``config.ablations``, a
    DF on the other VMM-2 δ only when that δ is the other one."""
    if spec.kind == "ablation" and not config.ablations:
        return False
    return spec.only_with_delta is None or spec.only_with_delta == other_delta


def _estimator(spec: FusionSpec, config: FitConfig):
    params = dict(spec.params)
    for param, option in spec.fit_params.items():
        value = getattr(config, option)
        params[param] = tuple(value) if isinstance(value, list) else value
    defaults = spec.estimator().get_params()
    if "random_state" in defaults:
        params["random_state"] = config.seed
    if "columns" in defaults:  # the transforms of uahl.fusion.scaling read the names
        params["columns"] = tuple(spec.columns)
    return spec.estimator(**params)


def _choices(name: str, est) -> dict[str, Any]:
    """What a fusion chose on fusion-check (GF: its component count; EF: its rule)."""
    if not getattr(est, "selection_scores_", None):
        return {}
    if hasattr(est, "trusted_"):
        return {f"{name.lower()}_rule": {
            "trusted": est.trusted_, "quantile": est.quantile_, "v_th_kmh": est.v_th_ * 3.6,
            "check_mae_deg": dict(est.selection_scores_)}}  # fmt: skip
    return {f"{name.lower()}_components": {
        "chosen": int(est.n_components_),
        "selection": getattr(est, "selection", "log_likelihood"),
        "check_scores": {str(k): float(v) for k, v in est.selection_scores_.items()},
    }}  # fmt: skip


def check_scores(beta: np.ndarray, variance: np.ndarray, y: np.ndarray,
                 nu: float = math.inf) -> dict[str, float]:  # fmt: skip
    """MAE, MaxE, CRPS (deg) and 90 % coverage of recalibrated predictions on check rows
    (the predictive Gaussian, or Student-t with ``nu``)."""
    err = np.abs(beta - y)
    half = unit_quantile(0.95, nu) * np.sqrt(variance)
    return {"mae_deg": float(np.mean(err) / DEG), "maxe_deg": float(np.max(err) / DEG),
            "crps_deg": float(np.mean(predictive_crps_rows(beta, variance, y, nu))) / DEG,
            "coverage90": float(np.mean(err <= half))}  # fmt: skip


OUTPUT_RULE = ("the lowest worst-case CRPS on fusion_check (a cross-fitted fusion: its "
               "out-of-fold rows there, from the member fitted on fusion_fit) over the "
               "bounded main and variant fusions (EF, PF, the gated DF: an estimate "
               "between its components') and each component alone, the worst case taken "
               "over the check data as they are and with each component's error doubled "
               "in turn, its uncertainty unchanged; never scored on test")  # fmt: skip
STRESS_FACTOR = 2.0
"""How much a component's error grows in the output rule's stress test: the ML model's
error on the real ReV-StED sample is about twice its error on the simulated benchmark,
while δ_ml stays as small (docs/fusion.md, "The sensor's output")."""
STRESS_COMPONENTS = ("ml", "vm1", "vm2")


def stressed(data: FusionData, component: str, factor: float = STRESS_FACTOR) -> FusionData:
    """``data`` with ``component``'s error × ``factor`` and everything else as it is:
    β_c ← y + factor·(β_c − y) (the component failing silently: its δ unchanged)."""
    columns = dict(data.columns)
    key = f"beta_{component}"
    columns[key] = data.y + factor * (np.asarray(data.columns[key], float) - data.y)
    return FusionData(columns, data.y, data.groups)


def check_prediction(est, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(β, recalibrated variance) of a fitted fusion on check rows as the output rule scores
    them: a cross-fitted fusion by its member fitted on fusion_fit alone (out of fold),
    any other by its own prediction."""
    members = getattr(est, "members_", None)
    if members:
        beta, var = members[0]._predict_mean_var(X)
        return beta, est.variance_map_(var, est.groups(X))
    return est.predict(X, return_var=True)


def stress_scores(est, spec: FusionSpec, check: FusionData) -> dict[str, float]:
    """Check CRPS (deg) with each component's error × :data:`STRESS_FACTOR` in turn."""
    out = {}
    for component in STRESS_COMPONENTS:
        rows = stressed(check, component)
        beta, var = check_prediction(est, rows.X(spec.columns))
        out[component] = float(np.mean(predictive_crps_rows(beta, var, check.y,
                                                            est.predictive_nu()))) / DEG
    return out


BOOTSTRAP = 1000
"""Resamples of fusion_check's scenarios behind the standard errors beside the output."""


def crps_standard_errors(crps_rows: dict[str, np.ndarray], groups: np.ndarray, best: str,
                         seed: int) -> dict[str, float]:
    """Per candidate: the bootstrap standard error of its mean check CRPS minus ``best``'s,
    resampling whole scenarios (a scenario's windows are strongly correlated, so rows
    would understate it). Hand-written: the paired, grouped resampling of a ratio of
    sums is a few lines of numpy, and scipy.stats.bootstrap resamples rows."""
    ids, inverse = np.unique(groups, return_inverse=True)
    count = np.bincount(inverse).astype(float)
    draws = np.random.default_rng(seed).integers(0, ids.size, (BOOTSTRAP, ids.size))
    out = {}
    for name, rows in crps_rows.items():
        diff = np.bincount(inverse, rows - crps_rows[best])  # per scenario: sum of differences
        out[name] = float(np.std(diff[draws].sum(1) / count[draws].sum(1)))
    return out


def eligible(name: str) -> bool:
    """Whether a fusion may be the sensor's output: a bounded one (``FusionSpec.bounded``)."""
    spec = FUSIONS.get(name)
    return spec is not None and spec.bounded


def choose_output(fusions: dict[str, FittedFusion], scores: dict[str, dict],
                  crps_rows: dict[str, np.ndarray] | None = None,
                  groups: np.ndarray | None = None, seed: int = 0) -> dict[str, Any]:
    """The sensor's output by :data:`OUTPUT_RULE`; says whether a component won. Without
    stress scores (``worst_crps_deg``) the rule is the lowest check CRPS. With per-row
    CRPS and scenario groups, the standard error of each fusion's CRPS difference to the
    lowest (bootstrap over fusion_check's scenarios) is reported beside the choice.

    Why bounded fusions only: a learned map (the MLP of DF, GF's mixture) puts its
    estimate anywhere where its inputs are new, and on the real ReV-StED sample they are
    (docs/fusion.md): an estimate between its components' cannot be further off than the
    worst of them. Why the worst case: the check data come from the same simulator as
    the training data, so a fusion that scores best there by trusting one component most
    fails with it where that component fails silently, as the ML model does out of
    distribution (its error doubles on the real sample while δ_ml stays). Scoring each
    candidate also with each component's error doubled and its δ unchanged, and keeping
    the candidate whose worst score is lowest, is the minimax choice over those four
    cases; the as-is score is one of them, so the choice never ignores the check data."""
    offered = [n for n, f in fusions.items() if f.kind in OUTPUT_KINDS and n in scores]
    candidates = [n for n in offered if eligible(n)]
    if not candidates:
        raise ConfigError("no bounded fusion or component to choose the sensor's output from")

    def worst(n: str) -> tuple[float, float, float]:
        s = scores[n]
        return (s.get("worst_crps_deg", s["crps_deg"]), s["crps_deg"], s["mae_deg"])

    chosen = min(candidates, key=worst)
    lowest = min(candidates, key=lambda n: (scores[n]["crps_deg"], scores[n]["mae_deg"]))
    parts = [n for n in candidates if fusions[n].kind == "component"]
    best_part = min(parts, key=worst) if parts else None
    se = {}
    if crps_rows is not None and groups is not None and lowest in crps_rows:
        se = crps_standard_errors({n: crps_rows[n] for n in candidates if n in crps_rows},
                                  groups, lowest, seed)  # fmt: skip
    return {"chosen": chosen, "display": fusions[chosen].display, "rule": OUTPUT_RULE,
            "is_component": fusions[chosen].kind == "component",
            "best_component": best_part, "lowest_crps": lowest,
            "crps_difference_se_deg": {n: v / DEG for n, v in se.items()},
            "stress_factor": STRESS_FACTOR,
            "check_scores": {n: {**scores[n], "eligible": eligible(n)}
                             for n in offered}}  # fmt: skip


def _fit_one(spec: FusionSpec, fit: FusionData, check: FusionData, config: FitConfig):
    """(fitted estimator, its recalibrated (β, variance) on the check rows, its stress
    scores there: :func:`stress_scores`, for the fusions the output can be)."""
    Xf, Xc = fit.X(spec.columns), check.X(spec.columns)
    units = None if fit.groups is None or check.groups is None else (fit.groups, check.groups)
    if spec.cross_fit:
        est, on_check = cross_fit(lambda: _estimator(spec, config), Xf, fit.y, Xc, check.y,
                                  units=units)  # fmt: skip
    else:
        est = _estimator(spec, config)
        if spec.selects_on_check:
            est.fit(Xf, fit.y, X_check=Xc, y_check=check.y)
        else:
            est.fit(Xf, fit.y)
        est.recalibrate(Xc, check.y, units=None if units is None else units[1])
        on_check = est.predict(Xc, return_var=True)
    stress = stress_scores(est, spec, check) if spec.bounded else {}
    return est, on_check, stress


def _fit_all(specs: list[FusionSpec], fit: FusionData, check: FusionData, config: FitConfig):
    """:func:`_fit_one` of every spec, in order; with ``config.workers`` > 1 in that many
    processes (the fits are independent and seeded, the slowest dispatched first)."""
    if config.workers == 1 or len(specs) < 2:
        return [_fit_one(spec, fit, check, config) for spec in specs]
    from joblib import Parallel, delayed

    # Cross-fitted and component-count searches take longest: start them first so that
    # the short fits fill the gaps.
    order = sorted(range(len(specs)), key=lambda i: not (specs[i].cross_fit
                                                         or specs[i].selects_on_check))
    jobs = Parallel(n_jobs=min(config.workers, len(specs)), backend="loky")(
        delayed(_fit_one)(specs[i], fit, check, config) for i in order)
    out: list = [None] * len(specs)
    for i, result in zip(order, jobs, strict=True):
        out[i] = result
    return out


def fit_fusions(
    fit: FusionData, check: FusionData, config: FitConfig, *, other_delta: str | None
) -> tuple[dict[str, FittedFusion], dict[str, Any]]:
    """Every fusion of :data:`uahl.fusion.FUSIONS` that this fit fits (EF, DF, GDF, GF,
    the variants, Table 3's ablations, each component alone), each recalibrated on
    fusion-check or cross-fitted over both halves; then the sensor's output chosen on
    fusion-check (``choices["sensor_output"]``). (name → fitted fusion, choices)."""
    fusions, choices, scores, crps_rows = {}, {}, {}, {}
    specs = [spec for spec in FUSION_SPECS if _fitted_here(spec, config, other_delta)]
    for spec, (est, (beta, var), stress) in zip(specs, _fit_all(specs, fit, check, config),
                                                strict=True):
        fusions[spec.name] = fitted(spec.name, est)
        nu = est.predictive_nu()
        scores[spec.name] = check_scores(beta, var, check.y, nu)
        if stress:
            scores[spec.name]["stressed_crps_deg"] = stress
            scores[spec.name]["worst_crps_deg"] = max(scores[spec.name]["crps_deg"],
                                                      *stress.values())
        crps_rows[spec.name] = predictive_crps_rows(beta, var, check.y, nu)
        member = getattr(est, "members_", [est])[0]
        choices.update(_choices(spec.name, member))
    if config.default_fusion == "auto":
        choices["sensor_output"] = choose_output(fusions, scores, crps_rows, check.groups,
                                                 config.seed)
    else:
        choices["sensor_output"] = {
            "chosen": config.default_fusion, "display": fusions[config.default_fusion].display,
            "rule": "given (FitConfig.default_fusion)", "is_component":
            fusions[config.default_fusion].kind == "component",
            "check_scores": {n: scores[n] for n in fusions
                             if fusions[n].kind in OUTPUT_KINDS}}  # fmt: skip
    return fusions, choices


# ------------------------------------------------------------------ the whole fit


def _checked_split(recordings, split, config: FitConfig, echo) -> SplitManifest:
    """The given split, or a seeded one; it must have fusion-fit and fusion-check parts."""
    split = split or split_scenarios(
        recordings, fractions=tuple(config.split_fractions), seed=config.seed,
        every_maneuver=config.split_every_maneuver,
    )
    if not split.fusion_fit or not split.fusion_check:
        raise DataError(
            "the split has no fusion-fit or no fusion-check scenarios (more validation "
            "scenarios are needed to fit the fusions)"
        )
    echo(f"  split: {len(split.train)} train / {len(split.validation)} validation "
         f"({len(split.fusion_fit)} fusion-fit, {len(split.fusion_check)} fusion-check) / "
         f"{len(split.test)} test scenarios")  # fmt: skip
    return split


def _identify_and_fit_vmm2(recordings, split, report: FitReport, echo, vehicle=None):
    """Vehicle parameters from the train scenarios (starting from ``vehicle``, a
    :class:`uahl.simulate.vehicle_choice.VehicleChoice`; default: the announced default
    car), VMM-2's noise from train/validation."""
    from uahl.physics.identification import identify
    from uahl.physics.noise import fit_vmm2
    from uahl.simulate.vehicle_choice import choose_vehicle

    vehicle = vehicle if vehicle is not None else choose_vehicle(None)
    echo("  " + vehicle.note)
    report.choices["vehicle"] = vehicle.to_dict()
    train_recs = scenarios_of(recordings, split.train)
    ident = identify(train_recs, vehicle.params, vehicle=vehicle.name,
                     prior_fields=vehicle.supplied_by_prior)
    for line in ident.used_lines():
        echo("  " + line)
    report.choices["parameters_used"] = ident.provenance
    vfit = fit_vmm2(ident.params, train_recs, scenarios_of(recordings, split.validation))
    report.choices["vmm2_measurement"] = vfit.model.noise.procedure.get("measurement_choice")
    report.choices["identified"] = {
        e.name: [e.value, e.low, e.high] for e in ident.estimates.values()
    }
    echo("  identified " + ", ".join(f"{e.name} {e.value:.4g}" for e in ident.estimates.values()))
    return ident.params, vfit.model



def _uncertainty_key(bundle: SensorBundle, probe_recs, requested: str) -> tuple[str, bool]:
    """Which VMM-2 δ the fusions see ("auto": the adaptive one where VMM-2 gives it)."""
    has_adaptive = "delta_vm2_adaptive" in vmm_estimates(bundle, probe_recs[:1])[0]
    if requested == "auto":
        return ("delta_vm2_adaptive" if has_adaptive else "delta_vm2"), has_adaptive
    if requested == "delta_vm2_adaptive" and not has_adaptive:
        raise ConfigError("uncertainty_key 'delta_vm2_adaptive': VMM-2 gives no adaptive δ")
    return requested, has_adaptive


def _fit_bundle_fusions(bundle, recordings, split, config: FitConfig, report, echo,
                        stopwatch: Stopwatch) -> None:  # fmt: skip
    """D_f on fusion-fit / fusion-check, then EF, DF, GF and their variants."""
    echo("  building the fusion dataset D_f (fusion-fit / fusion-check) ...")
    fit_recs = scenarios_of(recordings, split.fusion_fit)
    check_recs = scenarios_of(recordings, split.fusion_check)
    key, has_adaptive = _uncertainty_key(bundle, fit_recs, config.uncertainty_key)
    bundle.uncertainty_key = key
    d_fit = fusion_data(bundle, fit_recs, stride=config.fusion_stride)
    d_check = fusion_data(bundle, check_recs, stride=config.fusion_stride)
    report.fusion_data = {"fusion_fit_windows": len(d_fit), "fusion_check_windows": len(d_check),
                          "stride": config.fusion_stride}  # fmt: skip
    for name, d in (("fusion_fit", d_fit), ("fusion_check", d_check)):
        report.fusion_data[f"{name}_coverage"] = coverage_rows(
            d.columns["speed"], d.columns["lat_acc"], d.y)
    # The reference a sensor moved to another car compares its ML/VMM-2 gap with.
    report.fusion_data["ml_vmm2_disagreement"] = pooled(
        [disagreement_by_condition(d.columns) for d in (d_fit, d_check)])
    # ... and the online ML trust on every drive (D_f itself is built without it).
    bundle.ml_trust = (None if config.ml_trust_prior_s is None else OnlineReference.from_stats(
        report.fusion_data["ml_vmm2_disagreement"], config.ml_trust_prior_s))  # fmt: skip
    stopwatch.lap("fusion_data")

    echo(f"  fitting the fusions on {len(d_fit)} windows, checking on {len(d_check)} "
         "(DF, GDF cross-fitted over both) ...")  # fmt: skip
    other = None
    if has_adaptive:
        other = "delta_vm2_paper" if key == "delta_vm2_adaptive" else "delta_vm2_adaptive"
    bundle.fusions, choices = fit_fusions(d_fit, d_check, config, other_delta=other)
    report.choices.update(choices)
    out = choices["sensor_output"]
    bundle.default_fusion = out["chosen"]
    echo("  " + output_summary(out))
    stopwatch.lap("fit_fusions")


def output_summary(out: dict[str, Any]) -> str:
    """One line naming the sensor's output and its fusion_check scores."""
    s = out["check_scores"][out["chosen"]]
    what = ("a single component: no fusion beat it on fusion_check" if out.get("is_component")
            else "chosen on fusion_check")  # fmt: skip
    return (f"sensor output: {out['display']} ({out['chosen']}; {what}); check MAE "
            f"{s['mae_deg']:.3f}°, MaxE {s['maxe_deg']:.2f}°, CRPS {s['crps_deg']:.3f}°"
            + (f" (worst with one component's error × {out['stress_factor']:g}: "
               f"{s['worst_crps_deg']:.3f}°)" if "worst_crps_deg" in s else "")
            + f", 90 % coverage {s['coverage90']:.3f}")


def _manifest(bundle: SensorBundle, recordings, config: FitConfig, report: FitReport) -> dict:
    return {
        "config": config.to_dict(),
        "seed": config.seed,
        "data_fingerprint": fingerprint(recordings),
        "n_recordings": len(recordings),
        "uncertainty_key": bundle.uncertainty_key,
        "vehicle": report.choices.get("vehicle"),
        "training": report.training,
        "training_budget": report.budget,
        "fusion_data": report.fusion_data,
        "choices": jsonable(report.choices),
        "timings_s": report.timings_s,
    }


def fit_sensor(
    recordings: Sequence[Recording],
    out_dir: str | Path,
    config: FitConfig | None = None,
    *,
    split: SplitManifest | None = None,
    work_dir: str | Path | None = None,
    resume: bool = False,
    echo: Callable[[str], None] = print,
    vehicle=None,
) -> tuple[SensorBundle, FitReport]:
    """Fit the whole sensor on ``recordings`` and save it to ``out_dir`` (module docstring).

    ``vehicle``: the car (:class:`uahl.simulate.vehicle_choice.VehicleChoice`); without
    it the default car is assumed, announced and recorded in the manifest.

    ``work_dir`` (default: ``OUT_DIR-training`` beside it) keeps the training folders,
    so that a rerun with ``resume=True`` continues an interrupted training.
    """
    config = config or FitConfig()
    out_dir = Path(out_dir)
    work_dir = Path(work_dir) if work_dir is not None else out_dir.with_name(
        out_dir.name + "-training")  # fmt: skip
    report = FitReport()
    stopwatch = Stopwatch(report.timings_s)
    recordings = list(recordings)
    split = _checked_split(recordings, split, config, echo)

    params, vmm2 = _identify_and_fit_vmm2(recordings, split, report, echo, vehicle)
    stopwatch.lap("identify+fit_vmm2")
    ml_name, model, normalizer, info = train_ml_component(
        recordings, split, work_dir, config, report, resume, echo, stopwatch
    )
    baselines = train_baselines(
        recordings, split, work_dir, config, report, resume, echo, stopwatch
    )
    bundle = SensorBundle(
        ml_name=ml_name,
        ml_model=model,
        ml_config=model.config,
        normalizer=normalizer,
        window=model.window,
        params=params,
        vmm2=vmm2,
        fusions={},
        default_fusion=config.default_fusion,  # "auto": set by the choice on fusion_check
        baselines=baselines,
    )
    _fit_bundle_fusions(bundle, recordings, split, config, report, echo, stopwatch)

    report.budget = {k: v for k, v in info.items() if k in (
        "train_windows", "validation_windows", "train_stride", "epochs_max", "patience",
        "batch_size", *RECIPE_KEYS)}  # fmt: skip
    bundle.manifest = _manifest(bundle, recordings, config, report)
    save(bundle, out_dir)
    write_split(out_dir / "split.json", split)
    stopwatch.lap("save")
    bundle.manifest["timings_s"] = report.timings_s
    return bundle, report


def with_budget(config: FitConfig, **changes: Any) -> FitConfig:
    return replace(config, **changes)
