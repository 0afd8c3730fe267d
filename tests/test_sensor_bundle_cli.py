"""``uahl fit`` + ``uahl evaluate`` on the small benchmark with a tiny budget: the sensor
folder, report.md / tables.json with issue 11's keys and names, the evaluator equal to the
batch reference, and a real file scored zero-shot."""

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.stats import norm
from scipy.stats import t as student_t

from helpers.sensor import tiny_data
from uahl.cli import main
from uahl.data.splits import read_split, scenarios_of, split_scenarios, write_split
from uahl.data.windows import WindowDataset
from uahl.sensor import batch_estimate, load
from uahl.signals import DEG

SAMPLE_DIR = Path(__file__).parents[2] / "shared" / "data" / "revsted-sample"
TABLE1_NAMES = {"DNN", "ML (Informer*)", "VMM-1", "VMM-2", "UAHL-EF", "UAHL-DF", "UAHL-GF"}


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    recordings = tiny_data(root / "data")
    write_split(root / "split.json",
                split_scenarios(recordings, fractions=(0.5, 0.3, 0.2), seed=0))  # fmt: skip
    result = CliRunner().invoke(main, [
        "fit", str(root / "data"), "--out", str(root / "sensor"), "--split",
        str(root / "split.json"), "--epochs", "1", "--train-stride", "50", "--baselines",
        "dnn", "--fusion-stride", "2", "--no-progress"])  # fmt: skip
    assert result.exit_code == 0, result.output
    evaluated = CliRunner().invoke(main, ["evaluate", str(root / "sensor"), str(root / "data"),
                                          "--report", str(root / "report")])  # fmt: skip
    assert evaluated.exit_code == 0, evaluated.output
    return root, recordings, evaluated.output


def test_fit_then_evaluate_writes_the_report_with_the_agreed_keys(fitted):
    root, _, output = fitted
    assert "Table 1" in output and "UAHL-DF" in output
    # what is scored, before the scoring: the stride and the number of windows
    assert output.index("every window (--stride 1)") < output.index("windows at t = L (stride 1)")
    tables = json.loads((root / "report" / "tables.json").read_text())
    output_row = tables["sensor_output"]["table1_name"]
    assert output_row == f"UAHL (sensor output: {tables['sensor_output']['display']})"
    assert set(tables["table1"]) == TABLE1_NAMES | {"UAHL-GDF", "UAHL-PF", output_row}
    assert "sensor output: " in output  # uahl fit names the choice and its check scores
    for row in tables["table1"].values():
        assert set(row) == {"mae_deg", "mse_deg2", "maxe_deg"}
        assert 0 < row["mae_deg"] <= np.sqrt(row["mse_deg2"]) + 1e-12 <= row["maxe_deg"] + 1e-9
    assert {"ML (Informer*)", "VMM-2", "UAHL-EF", "UAHL-DF", "UAHL-GF"} <= set(
        tables["uncertainty"])
    for row in tables["uncertainty"].values():
        assert set(row) == {"nll", "coverage90", "width90_deg", "crps_deg"}
        assert 0 <= row["coverage90"] <= 1 and row["width90_deg"] > 0
    assert tables["training_budget"]["epochs_max"] == 1
    assert tables["training"]["DNN"]["train_stride"] == tables["training"]["ML (Informer*)"][
        "train_stride"] == 50  # one budget for every Table 1 model
    report = (root / "report" / "report.md").read_text()
    for part in ("## Table 1", "## Table 2", "## Uncertainty", "## Methods", '"seed": 0'):
        assert part in report, part
    for png in ("hypothesis1_residuals", "mae_per_beta_bin", "figure_eight", "reliability"):
        assert (root / "report" / f"{png}.png").stat().st_size > 10_000, png
        assert f"({png}.png)" in report


def _gaussian_crps(mu, sigma, y, n=2001):
    """CRPS of N(μ, σ²) at y by quadrature of (F − 1{x ≥ y})², split at y (no closed form)."""
    z = (y - mu) / sigma
    lo, hi = np.minimum(z, -12.0), np.maximum(z, 12.0)
    below = np.linspace(lo, z, n, axis=1)
    above = np.linspace(z, hi, n, axis=1)
    left = np.trapezoid(norm.cdf(below) ** 2, below, axis=1)
    right = np.trapezoid(norm.sf(above) ** 2, above, axis=1)
    return sigma * (left + right)


def _t_crps(mu, scale, y, nu):
    """CRPS of a Student-t (ν, μ, scale) at y: ∫ (F − 1{x ≥ y})² by scipy's adaptive
    quadrature on both sides of y (independent of the evaluator's closed form)."""
    from scipy.integrate import quad

    z = (y - mu) / scale
    left = [quad(lambda x: student_t.cdf(x, df=nu) ** 2, -np.inf, zi)[0] for zi in z]
    right = [quad(lambda x: student_t.sf(x, df=nu) ** 2, zi, np.inf)[0] for zi in z]
    return scale * (np.array(left) + np.array(right))


def _uncertainty_row(beta, var, y, nu=None):
    """NLL, 90 % coverage and width, CRPS of a Gaussian prediction (or, with ``nu``, a
    Student-t of that predictive variance), β in degrees."""
    mu, sigma, y = beta / DEG, np.sqrt(var) / DEG, y / DEG
    if nu is None:
        z = (y - mu) / sigma
        return {
            "nll": float(np.mean(np.log(sigma) + 0.5 * np.log(2 * np.pi) + 0.5 * z**2)),
            "coverage90": float(np.mean(np.abs(z) <= 1.6448536269514722)),
            "width90_deg": float(np.mean(2 * 1.6448536269514722 * sigma)),
            "crps_deg": float(np.mean(_gaussian_crps(mu, sigma, y))),
        }
    scale = sigma * np.sqrt((nu - 2.0) / nu)
    q = student_t.ppf(0.95, df=nu)
    return {
        "nll": float(np.mean(-student_t.logpdf(y, df=nu, loc=mu, scale=scale))),
        "coverage90": float(np.mean(np.abs(y - mu) <= q * scale)),
        "width90_deg": float(np.mean(2 * q * scale)),
        "crps_deg": float(np.mean(_t_crps(mu, scale, y, nu))),
    }


def _printed_uncertainty(output: str) -> dict[str, list[float]]:
    """The command's printed Uncertainty table: name → NLL, cov90, width90, CRPS."""
    lines = output.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Uncertainty"))
    rows = {}
    for line in lines[start + 1 :]:
        if not line.startswith("  "):
            break
        name, *values = line[2:].rsplit(None, 5)  # NLL, cov90, width90, CRPS, Spearman
        rows[name.strip()] = [float(v) for v in values[:4]]
    return rows


def test_evaluator_equals_the_batch_reference_on_the_test_windows(fitted):
    """Table 1 and the uncertainty scores (NLL, coverage, width, CRPS) of the report and
    of the printed table, recomputed from the batch reference on the test windows."""
    root, recordings, output = fitted
    tables = json.loads((root / "report" / "tables.json").read_text())
    bundle = load(root / "sensor")
    test = scenarios_of(recordings, read_split(root / "sensor" / "split.json").test)
    w = bundle.window
    parts = {k: [] for k in ("beta", "variance", "beta_vm2", "delta_vm2_paper", "truth")}
    for rec in test:
        est = batch_estimate(bundle, rec)
        rows = WindowDataset([rec], encoder_length=w.encoder_length,
                             context_length=w.context_length,
                             forecast_length=w.forecast_length,
                             normalizer=bundle.normalizer).row_t  # fmt: skip
        for key in parts:
            parts[key].append(rec.target[rows] if key == "truth" else est[key][rows])
    got = {k: np.concatenate(v) for k, v in parts.items()}
    err = np.abs(got["beta"] - got["truth"]) / DEG
    assert tables["n_windows"] == err.size
    chosen = tables["sensor_output"]["display"]  # batch_estimate's beta: the sensor's output
    for name in (chosen, tables["sensor_output"]["table1_name"]):
        assert tables["table1"][name]["mae_deg"] == pytest.approx(err.mean(), rel=1e-6)
        assert tables["table1"][name]["maxe_deg"] == pytest.approx(err.max(), rel=1e-6)
    printed = _printed_uncertainty(output)
    # The output's predictive is its fusion's: Student-t where its recalibration fitted
    # tails (FittedFusion.nu), else Gaussian; VMM-2's is Gaussian.
    nu = bundle.fusions[bundle.default_fusion].nu
    nu = nu if np.isfinite(nu) else None
    for name, beta, var, dof in ((chosen, "beta", "variance", nu),
                                 ("VMM-2", "beta_vm2", "delta_vm2_paper", None)):  # fmt: skip
        want = _uncertainty_row(got[beta], got[var], got["truth"], dof)
        assert tables["uncertainty"][name] == pytest.approx(want, rel=1e-5, abs=1e-9), name
        np.testing.assert_allclose(printed[name], list(want.values()), rtol=0, atol=6e-4,
                                   err_msg=name)  # fmt: skip


@pytest.mark.skipif(not SAMPLE_DIR.is_dir(), reason=f"real sample not found at {SAMPLE_DIR}")
def test_real_sample_is_scored_zero_shot(fitted):
    root, _, _ = fitted
    result = CliRunner().invoke(main, ["evaluate", str(root / "sensor"), str(SAMPLE_DIR),
                                       "--report", str(root / "real")])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "zero-shot" in result.output
    tables = json.loads((root / "real" / "tables.json").read_text())
    assert tables["zero_shot"] is True
    # 999 rows, windows of L + F = 105 rows: 895 at most (fewer where β drops out).
    assert 800 < tables["n_windows"] <= 895
    assert TABLE1_NAMES - {"DNN"} <= set(tables["table1"])


@pytest.mark.skipif(not SAMPLE_DIR.is_dir(), reason=f"real sample not found at {SAMPLE_DIR}")
def test_evaluate_flags_a_brake_switch_where_pressures_were_trained(fitted, tmp_path):
    import pandas as pd

    root, _, _ = fitted
    df = pd.read_csv(SAMPLE_DIR / "OBD_Sample.csv")
    df["brake_pressure_obd"] = (df["brake_pressure_obd"] > 1.0).astype(int)  # 0/1
    (tmp_path / "data").mkdir()
    df.to_csv(tmp_path / "data" / "switch.csv", index=False)
    result = CliRunner().invoke(main, ["evaluate", str(root / "sensor"), str(tmp_path / "data"),
                                       "--report", str(tmp_path / "report")])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert ("warning: switch.csv: brake_pressure: only two values, 0 and 1"
            in result.output and "(brake_pressure_two_valued)" in result.output)  # fmt: skip


def test_evaluate_refuses_a_split_the_data_lacks(fitted):
    root, _, _ = fitted
    result = CliRunner().invoke(main, ["evaluate", str(root / "sensor"), str(root / "data"),
                                       "--scenarios", "nonsense", "--report",
                                       str(root / "bad")])  # fmt: skip
    assert result.exit_code == 2
    assert "no 'nonsense' split" in result.output
