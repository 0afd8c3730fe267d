"""``report.md`` and ``tables.json`` of an evaluation (issue 11 §3's keys and names)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from uahl.atomic import jsonable, write_text_atomic
from uahl.evaluation.core import POINT_KEYS
from uahl.evaluation.sensor_eval import SensorEvaluation
from uahl.ml.registry import BASELINE_DISPLAY_NAMES

METHODS = (
    "All estimators are scored on the same windows at t = L (encoder L = {L}, context B = "
    "{B}, forecast F = {F}; 50 Hz) of the {scenarios} scenarios, which no model was fitted "
    "on. Each scenario is filtered as a recording of its own, and every window uses only "
    "samples up to t = L. The ML model and the baselines were trained on the training "
    "scenarios with one budget ({budget}), early-stopped on the validation scenarios. "
    "VMM-2's R comes from the training and Q from the validation scenarios. The fusions "
    "(EF: Eq. 11; DF: MLP 6-20-10-1, L2; GF: Gaussian mixture on (h, y), MAP of p(y | h)) "
    "were fitted on h = [β_ml, δ_ml, β_vm1, δ_vm1, β_vm2, δ_vm2] at t = L of the "
    "fusion-fit scenarios (validation, unseen by the ML model); GF's component count was "
    "chosen and every fused variance recalibrated on the fusion-check scenarios. "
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
    """Issue 11 §5's targets as measured (values and whether each holds)."""
    t1, unc = ev.evaluation.table1, ev.evaluation.uncertainty
    ml = next((n for n in t1 if n.startswith("ML (")), None)
    out: dict[str, Any] = {}
    df_name = ev.fusions.get("DF")
    if ml is None or df_name not in t1:
        return out
    df = t1[df_name]["mae_deg"]
    out["df_mae_vs_ml"] = {"value": df / t1[ml]["mae_deg"] - 1, "target": -0.35}
    baselines = [n for n in BASELINE_DISPLAY_NAMES if n in t1]
    if baselines:
        best = min(baselines, key=lambda n: t1[n]["mae_deg"])
        out["df_mae_vs_best_baseline"] = {
            "baseline": best,
            "value": df / t1[best]["mae_deg"] - 1,
            "target": -0.45,
        }
    for name in ev.fusions.values():
        if name not in t1:
            continue
        worst_ref = min(t1[r]["maxe_deg"] for r in (ml, "VMM-1", "VMM-2") if r in t1)
        out[f"{name}_maxe_below_ml_and_vmms"] = {
            "value": t1[name]["maxe_deg"],
            "bound": worst_ref,
            "holds": t1[name]["maxe_deg"] < worst_ref,
        }
        if name in unc:
            cov = unc[name]["coverage90"]
            out[f"{name}_coverage90"] = {"value": cov, "holds": 0.88 <= cov <= 0.92}
            if ml in unc:
                out[f"{name}_nll_below_ml"] = {
                    "value": unc[name]["nll"],
                    "ml": unc[ml]["nll"],
                    "holds": unc[name]["nll"] < unc[ml]["nll"],
                }
    for key in ("df_mae_vs_ml", "df_mae_vs_best_baseline"):
        if key in out:
            out[key]["holds"] = out[key]["value"] <= out[key]["target"]
    return out  # fmt: skip


def tables(ev: SensorEvaluation, context: dict[str, Any]) -> dict[str, Any]:
    """The content of ``tables.json``."""
    e = ev.evaluation
    full = e.to_tables()
    table1 = {n: {k: e.table1[n][k] for k in POINT_KEYS} for n in ev.table1_names}
    unc = {n: v for n, v in e.uncertainty.items() if n in ev.table1_names or "VMM-2" in n}
    return {
        "table1": table1,
        "uncertainty": unc,
        "table2": {n: e.table2[n] for n in ev.table1_names},
        "table3": ev.table3,
        "variants": {n: {**e.table1[n], **e.uncertainty.get(n, {})} for n in ev.variants},
        "spearman_delta_abs_error": full["spearman_delta_abs_error"],
        "reliability": full["reliability"],
        "condition_shares": full["condition_shares"],
        "n_windows": e.n_windows,
        "hypothesis1": ev.hypothesis1,
        "quality_targets": quality_targets(ev),
        "figures": {k: p.name for k, p in ev.figures.items()},
        "timings_s": ev.timings_s,
        **context,
    }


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
        "", "## Methods", "",
        METHODS.format(L=L, B=B, F=F, scenarios=ev.scenarios, budget=budget_text),
    ]  # fmt: skip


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


def _uncertainty_table(ev: SensorEvaluation) -> list[str]:
    e = ev.evaluation
    header = ["estimator", "NLL", "coverage 90 %", "width 90 % (deg)", "CRPS (deg)",
              "Spearman(δ, |e|)"]  # fmt: skip
    rows = [[n, _num(u["nll"]), _num(u["coverage90"]), _num(u["width90_deg"]),
             _num(u["crps_deg"]), _num(e.spearman.get(n))]
            for n, u in e.uncertainty.items()]  # fmt: skip
    out = ["", "## Uncertainty (β in deg)", "", _table(header, rows)]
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
    out = ["", "## Quality targets (issue 11 §5) as measured", ""]
    for k, v in targets.items():
        shown = f"{100 * v['value']:+.1f} %" if "vs" in k else _num(v["value"])
        out.append(f"- {k}: {shown} — {'holds' if v['holds'] else 'missed'}")
    return out


def _figures_and_run(ev: SensorEvaluation, data: dict[str, Any]) -> list[str]:
    run = {k: data[k] for k in ("seed", "config", "training", "fusion_data", "choices",
                                "timings_s") if k in data}  # fmt: skip
    return ["", "## Figures", "", *(f"![{key}]({path.name})" for key, path in ev.figures.items()),
            "", "## Run", "", "```json", json.dumps(jsonable(run), indent=1), "```",
            "", f"Evaluation timings (s): {ev.timings_s}"]  # fmt: skip


def markdown(ev: SensorEvaluation, data: dict[str, Any]) -> str:
    """``report.md``: methods, Tables 1-3, uncertainty, variants, targets, figures, run."""
    parts = (_intro(ev, data), _point_tables(ev), _uncertainty_table(ev), _variants_table(ev),
             _targets(ev), _figures_and_run(ev, data))  # fmt: skip
    return "\n".join(line for part in parts for line in part) + "\n"


def write_report(ev: SensorEvaluation, report_dir: str | Path, context: dict[str, Any]) -> Path:
    """Write ``report.md`` and ``tables.json`` into ``report_dir``; the report path."""
    report_dir = Path(report_dir)
    write_text_atomic(report_dir / "tables.json",
                      json.dumps(jsonable(tables(ev, context)), indent=2) + "\n")  # fmt: skip
    path = report_dir / "report.md"
    write_text_atomic(path, markdown(ev, context))
    return path


def format_tables(ev: SensorEvaluation) -> str:
    """Table 1, 2, 3 and the uncertainty table as plain text (the CLI's summary)."""
    e = ev.evaluation
    lines = [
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
