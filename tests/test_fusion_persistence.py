"""Persistence without pickle: JSON + safetensors round trips give equal predictions."""

import json

import numpy as np
import pytest

from uahl.errors import DataError
from uahl.fusion import (
    EF_COLUMNS,
    FUSION_CLASSES,
    FUSIONS,
    GATED_COLUMNS,
    H_COLUMNS,
    MAIN_FUSIONS,
    PF_COLUMNS,
    ComponentFusion,
    CrossFitFusion,
    DeepFusion,
    ExpertFusion,
    FittedFusion,
    GaussianMixtureFusion,
    PrecisionFusion,
    load_fusion,
    save_fusion,
)
from uahl.fusion.synthetic import synthetic_fusion_data


@pytest.fixture(scope="module")
def data():
    (X, y, _), (Xc, yc, _) = synthetic_fusion_data(3000, 0), synthetic_fusion_data(1000, 1)
    return X, y, Xc, yc


CASES = {
    "EF": lambda: ExpertFusion(),
    "DF": lambda: DeepFusion(epochs=3),
    "DF-t": lambda: DeepFusion(epochs=3, loss="student_t_nll"),
    "DF-g": lambda: DeepFusion(epochs=3, loss="gaussian_nll"),
    "GF": lambda: GaussianMixtureFusion(candidates=(1, 2)),
    "GDF": lambda: DeepFusion(epochs=3, gate=True, loss="l1", correction=0.003,
                              log_uncertainty=True, clip_estimates=False, columns=H_COLUMNS),
    "GF-log": lambda: GaussianMixtureFusion(candidates=(1, 2), log_uncertainty=True,
                                            clip_estimates=False, columns=H_COLUMNS),
    "EF-check": lambda: ExpertFusion(trusted="vm2", quantile=70.0),
}


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("recalibrated", [False, True])
def test_round_trip(tmp_path, data, name, recalibrated):
    X, y, Xc, yc = data
    est = CASES[name]()
    cols = slice(None) if name.startswith("EF") else slice(0, 6)
    est.fit(X[:, cols], y)
    if recalibrated:
        est.recalibrate(Xc[:, cols], yc)
    json_path, st_path = save_fusion(est, tmp_path / "fusion")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fusion.json", "fusion.safetensors"]
    doc = json.loads(json_path.read_text())
    assert doc["class"] == type(est).__name__ and doc["format"] == "uahl-fusion"
    back = load_fusion(tmp_path / "fusion")
    assert type(back) is type(est) and back.get_params() == est.get_params()
    b0, v0 = est.predict(Xc[:, cols], return_var=True)
    b1, v1 = back.predict(Xc[:, cols], return_var=True)
    np.testing.assert_array_equal(b1, b0)
    np.testing.assert_array_equal(v1, v0)
    meta, arrays = est.get_state()
    json.dumps(meta, allow_nan=False)  # JSON-able
    assert all(isinstance(a, np.ndarray) for a in arrays.values())


def test_registry():
    assert MAIN_FUSIONS == ("EF", "DF", "GDF", "GF", "PF")
    assert {n: FUSIONS[n].estimator for n in MAIN_FUSIONS} == {
        "EF": ExpertFusion, "DF": DeepFusion, "GDF": DeepFusion,
        "GF": GaussianMixtureFusion, "PF": PrecisionFusion}  # fmt: skip
    assert FUSION_CLASSES == {c.__name__: c for c in (
        ExpertFusion, DeepFusion, GaussianMixtureFusion, PrecisionFusion, ComponentFusion,
        CrossFitFusion)}  # fmt: skip
    displays = [spec.display for spec in FUSIONS.values()]
    assert len(set(displays)) == len(displays)
    for name, spec in FUSIONS.items():
        assert spec.name == name and set(spec.columns) <= {
            *EF_COLUMNS, *GATED_COLUMNS, *PF_COLUMNS, "delta_vm2_paper",
            "delta_vm2_adaptive"}  # fmt: skip
        spec.estimator(**spec.params).get_params()  # the declared parameters exist
    assert FUSIONS["only-vm2"].columns == ("beta_vm2", "delta_vm2", "speed", "abs_lat_acc")
    assert FUSIONS["EF"].columns[:7] == EF_COLUMNS  # Eq. 11 reads v_s
    assert FUSIONS["EF"].columns[7:] == ("abs_lat_acc",)  # the conditions' variance scales
    # The paper's six-input DF and GF stay, the estimates unclipped; the shipped DF
    # (every input clipped) is a variant.
    assert FUSIONS["DF"].columns == FUSIONS["GF"].columns == H_COLUMNS
    assert FUSIONS["DF"].params["clip_estimates"] is False and FUSIONS["DF"].cross_fit
    assert FUSIONS["GF"].params["clip_estimates"] is False
    assert FUSIONS["DF-paper"].params == {} and FUSIONS["DF-paper"].kind == "variant"
    assert FUSIONS["GDF"].params["gate"] and FUSIONS["GDF"].columns == GATED_COLUMNS
    assert [n for n, s in FUSIONS.items() if s.kind == "component"] == [
        "only-ml", "only-vm1", "only-vm2"]


def test_fitted_record_takes_columns_display_and_kind_from_the_registry():
    from uahl.errors import ConfigError
    from uahl.fusion import H_COLUMNS, fitted

    est = ExpertFusion()
    assert fitted("EF", est) == FittedFusion(est, (*EF_COLUMNS, "abs_lat_acc"), "UAHL-EF", "main")
    assert fitted("DF-ml-vm1", est).columns == ("beta_ml", "delta_ml", "beta_vm1", "delta_vm1")
    assert fitted("DF-nll", est, H_COLUMNS[:4]).columns == H_COLUMNS[:4]  # as saved
    assert fitted("mine", est, H_COLUMNS) == FittedFusion(est, H_COLUMNS, "mine", "variant")
    with pytest.raises(ConfigError, match="give its columns"):
        fitted("mine", est)


def test_bad_files_are_data_errors(tmp_path, data):
    X, y, _, _ = data
    save_fusion(ExpertFusion().fit(X, y), tmp_path / "ef")
    doc = json.loads((tmp_path / "ef.json").read_text())
    doc["class"] = "Pickled"
    (tmp_path / "ef.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match="unknown fusion class"):
        load_fusion(tmp_path / "ef")
    with pytest.raises(DataError, match="cannot read"):
        load_fusion(tmp_path / "missing")
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(DataError, match="not a uahl fusion file"):
        load_fusion(tmp_path / "x")
