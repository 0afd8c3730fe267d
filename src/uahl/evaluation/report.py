"""``report.md`` and ``tables.json`` of an evaluation."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from uahl.atomic import jsonable, write_text_atomic
from uahl.evaluation.core import POINT_KEYS
from uahl.evaluation.sensor_eval import SensorEvaluation, reference_lag_line
from uahl.ml.registry import BASELINE_DISPLAY_NAMES

METHODS = (
    "All estimators are scored on the same windows at t = L (encoder L = {L}, context B = "
    "{B}, forecast F = {F}; 50 Hz) of the {scenarios} scenarios, which no model was fitted "
    "on. Each scenario is filtered as a recording of its own, and every window uses only "
    "samples up to t = L. The ML model and the baselines were trained on the training "
    "scenarios with one budget ({budget}), early-stopped on the validation scenarios. "
    "VMM-2's R comes from the training and Q from the validation scenarios. The fusions "
    "(EF: Eq. 11, its trusted component and thresholds chosen on fusion-check; DF: MLP "
    "6-20-10-1, L2; GDF: a convex combination of the three estimates with softmax weights "
    "from the log-uncertainties and context (v_s, |a_y|, |β_ml − β_vm2|), L1; GF: Gaussian "
    "mixture on (h, y), MAP of p(y | h), its size chosen by CRPS on fusion-check) read h = "
    "[β_ml, δ_ml, β_vm1, δ_vm1, β_vm2, δ_vm2] at t = L of the validation scenarios (unseen "
    "by the ML model), the estimates unclipped; EF and GF were fitted on fusion-fit, DF and "
    "GDF cross-fitted over fusion-fit and fusion-check; every fused variance was "
    "recalibrated on fusion-check (out-of-fold rows for a cross-fit). The sensor's output "
    "is the fusion (or single component) with the lowest CRPS on fusion-check. "
    "Uncertainty scores use each estimator's predictive distribution with β in degrees "
    "(Student-t for the ML model, Gaussian otherwise): NLL, 90 % central-interval coverage "
    "and mean width, CRPS; Spearman(δ, |e|) ranks the raw uncertainty signal against "
    "the absolute error."
)


def _num(x: Any, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def quality_targets(ev: SensorEvaluation) -> dict[str, Any]:
    """The sensor's targets as measured (values and whether each holds): the output's MAE
    against 0.85 × the best of the ML model, the VMMs and the baselines; its MaxE below
    the ML model's and the VMMs'; its 90 % coverage in [0.88, 0.92] and ≥ 0.85 in each
    Table 2 condition; its NLL below each component's; each main fusion's MAE below the
    ML model's and VMM-2's."""
    e = ev.evaluation
    t1, unc, by_cond = e.table1, e.uncertainty, e.uncertainty_by_condition
    ml = next((n for n in t1 if n.startswith("ML (")), None)
    out: dict[str, Any] = {}
    if ml is None or ev.output not in t1:
        return out
    parts = [n for n in (ml, "VMM-1", "VMM-2") if n in t1]
    refs = parts + [n for n in BASELINE_DISPLAY_NAMES if n in t1]
    best = min(refs, key=lambda n: t1[n]["mae_deg"])
    mae = t1[ev.output]["mae_deg"]
    out["output_mae_vs_best"] = {"value": mae, "best": best, "bound": 0.85 * t1[best]["mae_deg"],
                                 "holds": mae <= 0.85 * t1[best]["mae_deg"]}  # fmt: skip
    if e.exact_beta is not None:
        # The reference's own MAE: no estimator's Table 1 MAE can fall below it.
        out["output_mae_vs_best"]["reference_floor"] = e.exact_beta["reference_error"]["mae_deg"]
    bound = min(t1[n]["maxe_deg"] for n in parts)
    out["output_maxe_below_components"] = {"value": t1[ev.output]["maxe_deg"], "bound": bound,
                                           "holds": t1[ev.output]["maxe_deg"] < bound}
    if ev.output in unc:
        cov = unc[ev.output]["coverage90"]
        out["output_coverage90"] = {"value": cov, "holds": 0.88 <= cov <= 0.92}
        worst = min(v["coverage90"] for v in by_cond.get(ev.output, {}).values())
        out["output_coverage90_each_condition"] = {"value": worst, "holds": worst >= 0.85}
        nll_parts = {n: unc[n]["nll"] for n in parts if n in unc}
        out["output_nll_below_components"] = {
            "value": unc[ev.output]["nll"], "components": nll_parts,
            "holds": all(unc[ev.output]["nll"] < v for v in nll_parts.values())}  # fmt: skip
    for name in ev.fusions.values():
        if name in t1 and "VMM-2" in t1:
            bound = min(t1[ml]["mae_deg"], t1["VMM-2"]["mae_deg"])
            out[f"{name}_mae_below_ml_and_vmm2"] = {
                "value": t1[name]["mae_deg"], "bound": bound, "holds": t1[name]["mae_deg"] < bound}
    return out


def tables(ev: SensorEvaluation, context: dict[str, Any]) -> dict[str, Any]:
    """The content of ``tables.json``."""
    e = ev.evaluation
    full = e.to_tables()
    table1 = {n: {k: e.table1[n][k] for k in POINT_KEYS} for n in ev.table1_names}
    unc = {n: v for n, v in e.uncertainty.items() if n in ev.table1_names or "VMM-2" in n}
    return {
        "table1": table1,
        "uncertainty": unc,
        "uncertainty_by_condition": {n: v for n, v in e.uncertainty_by_condition.items()
                                     if n in unc},  # fmt: skip
        "sensor_output": _sensor_output(ev, context),
        "rows_by_condition": _rows(ev, context),
        "table2": {n: e.table2[n] for n in ev.table1_names},
        "table3": ev.table3,
        "variants": {n: {**e.table1[n], **e.uncertainty.get(n, {})} for n in ev.variants},
        "spearman_delta_abs_error": full["spearman_delta_abs_error"],
        "reliability": full["reliability"],
        "condition_shares": full["condition_shares"],
        "n_windows": e.n_windows,
        "hypothesis1": ev.hypothesis1,
        "quality_targets": quality_targets(ev),
        "exact_beta": _exact_beta(ev),
        "figures": {k: p.name for k, p in ev.figures.items()},
        "ml_trust": ev.ml_trust,
        "reference_lag": ev.reference_lag,
        "timings_s": ev.timings_s,
        **context,
    }


def _exact_beta(ev: SensorEvaluation) -> dict[str, Any] | None:
    """The scores against the simulator's exact β (Table 1's estimators), or None."""
    x = ev.evaluation.exact_beta
    if x is None:
        return None
    keep = [n for n in ev.table1_names if n in x["table1"]]
    return {"reference_error": x["reference_error"],
            "table1": {n: x["table1"][n] for n in keep},
            "table2": {n: x["table2"][n] for n in keep}}  # fmt: skip


def _sensor_output(ev: SensorEvaluation, context: dict[str, Any]) -> dict[str, Any]:
    """The sensor's output: its Table 1 name and what the fit chose it by."""
    chosen = (context.get("choices") or {}).get("sensor_output") or {}
    return {"table1_name": ev.output, **chosen}


def _rows(ev: SensorEvaluation, context: dict[str, Any]) -> dict[str, Any]:
    """Rows per Table 2 condition and |β| bin: D_f's halves (from the fit) and the scored."""
    fd = context.get("fusion_data") or {}
    out = {k[: -len("_coverage")]: v for k, v in fd.items() if k.endswith("_coverage")}
    out[ev.scenarios] = ev.coverage_rows
    return out


def _intro(ev: SensorEvaluation, data: dict[str, Any]) -> list[str]:
    e = ev.evaluation
    L, B, F = ev.windows.window
    budget = data.get("training_budget") or {}
    budget_text = ", ".join(f"{k} {v}" for k, v in budget.items()) or "see the manifest"
    shares = ", ".join(f"{c} {100 * s:.1f} %" for c, s in e.condition_shares.items())
    return [
        f"# UAHL evaluation: {data.get('data', '')}", "",
        f"{e.n_windows} windows at t = L of the **{ev.scenarios}** scenarios; "
        f"condition shares (Table 2's conditions): {shares}.",
        *_lag_lines(ev, data),
        "", "## Methods", "",
        METHODS.format(L=L, B=B, F=F, scenarios=ev.scenarios, budget=budget_text),
    ]  # fmt: skip


def _lag_lines(ev: SensorEvaluation, data: dict[str, Any]) -> list[str]:
    """The reference β's lag after the sensor's output (one line; and the stated shift)."""
    if not ev.reference_lag:
        return []
    shift = data.get("reference_shift_s")
    shifted = f" The reference β was read {shift:+g} s later (--reference-shift)." if shift else ""
    return ["", reference_lag_line(ev.reference_lag) + "." + shifted]


def _output_section(ev: SensorEvaluation, data: dict[str, Any]) -> list[str]:
    """Which estimator the sensor outputs, why, and the fusion_check scores it beat."""
    chosen = (data.get("choices") or {}).get("sensor_output")
    if not chosen or not ev.output:
        return []
    rows = [[n, _num(v["mae_deg"]), _num(v["maxe_deg"]), _num(v["crps_deg"]),
             _num(v.get("worst_crps_deg", math.nan)), _num(v["coverage90"]),
             "yes" if v.get("eligible", True) else "no (unbounded)"]
            for n, v in chosen["check_scores"].items()]  # fmt: skip
    what = ("a single component (no fusion beat it on fusion-check)"
            if chosen.get("is_component") else "a fusion")  # fmt: skip
    factor = chosen.get("stress_factor")
    return ["", "## The sensor's output", "",
            f"**{ev.output}** ({chosen['chosen']}, {what}); rule: {chosen['rule']}. "
            "Scores on fusion-check"
            + (f" (stressed: the worst CRPS with one component's error × {factor:g})"
               if factor else "") + ":", "",
            _table(["candidate", "MAE", "MaxE", "CRPS", "stressed CRPS", "coverage 90 %",
                    "eligible"], rows), *_trust_lines(ev)]  # fmt: skip


def _trust_lines(ev: SensorEvaluation) -> list[str]:
    t = ev.ml_trust
    if not t:
        return []
    w, end = t["windows"], t["recording_end"]
    return ["", f"Online ML trust (prior {t['prior_s']:g} s): the ML variance before every "
            f"fusion was scaled by s_t, median {w['median']:.2f}, 90th percentile "
            f"{w['p90']:.2f}, max {w['max']:.2f} over the scored windows; at the end of the "
            f"{end['n']} recording(s) median {end['median']:.2f}, max {end['max']:.2f}."]


def _rows_table(ev: SensorEvaluation, data: dict[str, Any]) -> list[str]:
    """D_f's rows per Table 2 condition and |β| bin next to the scored windows'."""
    rows = _rows(ev, data)
    if len(rows) < 2:
        return []
    sets = list(rows)
    first = rows[sets[0]]
    keys = [("conditions", c) for c in first["conditions"]]
    keys += [("abs_beta_deg", b) for b in first["abs_beta_deg"]]
    body = [[("|β| " + k + "°") if g == "abs_beta_deg" else k,
             *(str(rows[s][g].get(k, 0)) for s in sets)] for g, k in keys]  # fmt: skip
    body.append(["all", *(str(rows[s]["rows"]) for s in sets)])
    return ["", "## D_f and the scored windows: rows per condition and |β| bin", "",
            _table(["rows", *sets], body)]  # fmt: skip


def _point_tables(ev: SensorEvaluation) -> list[str]:
    """Table 1 (point errors), Table 2 (MAE by condition), Table 3 (when fitted)."""
    e = ev.evaluation
    names, conds = ev.table1_names, list(e.condition_shares)
    out = ["", "## Table 1: point errors (deg)", "", _table(
        ["model", "MAE", "MSE (deg²)", "MaxE"],
        [[n, *(_num(e.table1[n][k]) for k in POINT_KEYS)] for n in names])]  # fmt: skip
    out += ["", "## Table 2: MAE (deg) by condition", "", _table(
        ["model", *conds],
        [[n, *(_num(e.table2[n][c]) for c in conds)] for n in names])]  # fmt: skip
    if ev.table3:
        out += ["", "## Table 3: DF with two components", "", _table(
            ["inputs", "MAE", "MaxE"],
            [[n, _num(v["mae_deg"]), _num(v["maxe_deg"])]
             for n, v in ev.table3.items()])]  # fmt: skip
    return out


def _exact_table(ev: SensorEvaluation) -> list[str]:
    """Table 1's MAE / MaxE against the reference and against the exact β, and the
    reference's own error, overall and by condition (simulated data only)."""
    x, e = ev.evaluation.exact_beta, ev.evaluation
    if x is None:
        return []
    conds, ref = list(e.condition_shares), x["reference_error"]
    rows = [["the reference itself", "–", "–", _num(ref["mae_deg"]), _num(ref["maxe_deg"]),
             *(_num(ref["by_condition"][c]) for c in conds)]]  # fmt: skip
    rows += [[n, _num(e.table1[n]["mae_deg"]), _num(e.table1[n]["maxe_deg"]),
              _num(x["table1"][n]["mae_deg"]), _num(x["table1"][n]["maxe_deg"]),
              *(_num(x["table2"][n][c]) for c in conds)]
             for n in ev.table1_names if n in x["table1"]]  # fmt: skip
    return ["", "## Against the exact β: Table 1 and Table 2 (simulated data)", "",
            f"The reference β is a Correvit's, with its noise; against the simulator's exact β "
            f"it is {ref['mae_deg']:.3f}° off on average ({ref['maxe_deg']:.2f}° at most). "
            "No estimate of the onboard signals has a Table 1 MAE below that floor "
            "(docs/evaluation.md). Columns: against the reference (Table 1), then against "
            "the exact β, overall and MAE by condition.", "",
            _table(["estimator", "MAE (ref.)", "MaxE (ref.)", "MAE (exact)", "MaxE (exact)",
                    *conds], rows)]  # fmt: skip


def _uncertainty_table(ev: SensorEvaluation) -> list[str]:
    e = ev.evaluation
    header = ["estimator", "NLL", "coverage 90 %", "width 90 % (deg)", "CRPS (deg)",
              "Spearman(δ, |e|)"]  # fmt: skip
    rows = [[n, _num(u["nll"]), _num(u["coverage90"]), _num(u["width90_deg"]),
             _num(u["crps_deg"]), _num(e.spearman.get(n))]
            for n, u in e.uncertainty.items()]  # fmt: skip
    out = ["", "## Uncertainty (β in deg)", "", _table(header, rows)]
    conds = list(e.condition_shares)
    by_cond = [[n, *(_num(e.uncertainty_by_condition.get(n, {}).get(c, {}).get("coverage90"))
                     for c in conds)] for n in e.uncertainty]  # fmt: skip
    out += ["", "90 % coverage by Table 2 condition:", "", _table(["estimator", *conds], by_cond)]
    others = {n: r for n, r in e.spearman.items() if n not in e.uncertainty}
    if others:
        out += ["", "Spearman(δ, |e|) of signals without a predictive distribution: "
                + ", ".join(f"{n} {_num(r)}" for n, r in others.items()) + "."]  # fmt: skip
    return out


def _variants_table(ev: SensorEvaluation) -> list[str]:
    if not ev.variants:
        return []
    e = ev.evaluation
    rows = [[n, _num(e.table1[n]["mae_deg"]), _num(e.table1[n]["maxe_deg"]),
             _num(e.uncertainty.get(n, {}).get("nll")),
             _num(e.uncertainty.get(n, {}).get("coverage90"))] for n in ev.variants]  # fmt: skip
    return ["", "## Fusion variants", "",
            _table(["variant", "MAE", "MaxE", "NLL", "coverage 90 %"], rows)]  # fmt: skip


def _targets(ev: SensorEvaluation) -> list[str]:
    targets = quality_targets(ev)
    if not targets:
        return []
    out = ["", "## Quality targets as measured", ""]
    for k, v in targets.items():
        bound = f" (bound {_num(v['bound'])})" if "bound" in v else ""
        if "reference_floor" in v:
            bound += f" (the reference's own MAE, the floor: {_num(v['reference_floor'])})"
        out.append(f"- {k}: {_num(v['value'])}{bound} — {'holds' if v['holds'] else 'missed'}")
    return out


def _figures_and_run(ev: SensorEvaluation, data: dict[str, Any]) -> list[str]:
    run = {k: data[k] for k in ("seed", "config", "training", "fusion_data", "choices",
                                "timings_s", "environment") if k in data}  # fmt: skip
    return ["", "## Figures", "", *(f"![{key}]({path.name})" for key, path in ev.figures.items()),
            "", "## Run", "", "```json", json.dumps(jsonable(run), indent=1), "```",
            "", f"Evaluation timings (s): {ev.timings_s}"]  # fmt: skip


def markdown(ev: SensorEvaluation, data: dict[str, Any]) -> str:
    """``report.md``: methods, Tables 1-3, the reference's own error (simulated data),
    uncertainty, variants, targets, figures, run."""
    # Where the data hold the exact β it leads: the reference's noise is the floor of
    # every score against the reference, so the ranking reads truest against the truth.
    parts = (_intro(ev, data), _exact_table(ev), _output_section(ev, data), _point_tables(ev),
             _uncertainty_table(ev), _variants_table(ev), _rows_table(ev, data), _targets(ev),
             _figures_and_run(ev, data))  # fmt: skip
    return "\n".join(line for part in parts for line in part) + "\n"


def write_report(ev: SensorEvaluation, report_dir: str | Path, context: dict[str, Any]) -> Path:
    """Write ``report.md`` and ``tables.json`` into ``report_dir``; the report path."""
    report_dir = Path(report_dir)
    write_text_atomic(report_dir / "tables.json",
                      json.dumps(jsonable(tables(ev, context)), indent=2) + "\n")  # fmt: skip
    path = report_dir / "report.md"
    write_text_atomic(path, markdown(ev, context))
    return path


def _exact_lines(ev: SensorEvaluation) -> list[str]:
    """Against the exact β first, where the data hold it: MAE, MaxE and MAE by condition,
    with the reference's own error (the floor) as the first row."""
    x, e = ev.evaluation.exact_beta, ev.evaluation
    if x is None:
        return []
    conds, ref = list(e.condition_shares), x["reference_error"]
    lines = [f"Against the exact β (simulated; {e.n_windows} windows at t = L): MAE, MaxE, "
             "MAE by condition",
             f"  {'model':<24}{'MAE':>9}{'MaxE':>9}" + "".join(f"{c:>20}" for c in conds),
             f"  {'the reference itself':<24}{ref['mae_deg']:>9.3f}{ref['maxe_deg']:>9.3f}"
             + "".join(f"{_num(ref['by_condition'][c]):>20}" for c in conds)]
    for n in ev.table1_names:
        if n in x["table1"]:
            lines.append(f"  {n:<24}{x['table1'][n]['mae_deg']:>9.3f}"
                         f"{x['table1'][n]['maxe_deg']:>9.3f}"
                         + "".join(f"{_num(x['table2'][n][c]):>20}" for c in conds))
    return lines


def format_tables(ev: SensorEvaluation) -> str:
    """Against the exact β (where known), then Tables 1, 2, 3 and the uncertainty table as
    plain text (the CLI's summary)."""
    e = ev.evaluation
    lines = _exact_lines(ev) + [
        f"Table 1 ({ev.scenarios} scenarios, {e.n_windows} windows at t = L)",
        f"  {'model':<24}{'MAE':>9}{'MSE':>9}{'MaxE':>9}",
    ]
    for n in ev.table1_names:
        lines.append(f"  {n:<24}" + "".join(f"{e.table1[n][k]:>9.3f}" for k in POINT_KEYS))
    conds = list(e.condition_shares)
    lines.append(
        "Table 2 (MAE by condition; shares "
        + ", ".join(f"{100 * e.condition_shares[c]:.0f} %" for c in conds)
        + ")"
    )
    lines.append(f"  {'model':<24}" + "".join(f"{c:>20}" for c in conds))
    for n in ev.table1_names:
        lines.append(f"  {n:<24}" + "".join(f"{_num(e.table2[n][c]):>20}" for c in conds))
    if ev.table3:
        lines.append("Table 3 (DF with two components)")
        for n, v in ev.table3.items():
            lines.append(f"  {n:<24}{v['mae_deg']:>9.3f}{v['maxe_deg']:>9.3f}")
    lines.append(f"Uncertainty  {'NLL':>8}{'cov90':>8}{'width90':>9}{'CRPS':>8}{'Spearman':>9}")
    for n, u in e.uncertainty.items():
        lines.append(f"  {n:<24}{u['nll']:>8.3f}{u['coverage90']:>8.3f}{u['width90_deg']:>9.3f}"
                     f"{u['crps_deg']:>8.3f}{_num(e.spearman.get(n)):>9}")  # fmt: skip
    return "\n".join(lines)
