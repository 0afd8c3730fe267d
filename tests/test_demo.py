"""The main job, end to end on the small benchmark (what `uahl demo` runs)."""

import json

import numpy as np
import pytest

from uahl.demo import MISSING_STAGES, DemoConfig, run_demo


def test_demo_runs_every_stage_and_reports_consistent_tables(tmp_path):
    lines: list[str] = []
    result = run_demo(
        DemoConfig(out_dir=tmp_path, benchmark="small", epochs=1, workers=1, progress=False),
        echo=lines.append,
    )
    text = "\n".join(lines)
    for artefact in (
        "data/manifest.json",
        "split.json",
        "vehicle_params.json",
        "vmm2.json",
        "ml/model.safetensors",
        "summary.json",
    ):
        assert (tmp_path / artefact).is_file(), artefact
    assert set(result.table1) == {"ML (Informer*)", "VMM-1", "VMM-2"}
    assert result.n_test_windows > 500
    for row in result.table1.values():
        mae, mse, maxe = row.values()
        # MAE <= RMSE <= MaxE holds for any error vector.
        assert 0 < mae <= np.sqrt(mse) + 1e-12 <= maxe + 1e-9
        assert maxe < 20.0
    # The physics claims the benchmark must show: VMM-1 fails at high |a_y| and speed.
    t2 = result.table2["VMM-1"]
    assert t2["v>20km/h, |ay|>3"] > 3 * t2["v>20km/h, |ay|<=3"]
    assert result.table1["VMM-2"]["MAE [deg]"] < result.table1["VMM-1"]["MAE [deg]"]
    assert 0.0 <= result.uncertainty["Informer* 90% interval coverage"] <= 1.0
    # The identified steering ratio is near the simulator's 20.5.
    assert result.identified["steering_ratio"][0] == pytest.approx(20.5, rel=0.1)
    assert all(m.split(":")[0] in text for m in MISSING_STAGES)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["table1"]["VMM-1"]["MAE [deg]"] == pytest.approx(
        result.table1["VMM-1"]["MAE [deg]"]
    )


def test_demo_config_rejects_bad_values(tmp_path):
    with pytest.raises(ValueError, match="benchmark"):
        DemoConfig(out_dir=tmp_path, benchmark="huge")
    with pytest.raises(ValueError, match="hours"):
        DemoConfig(out_dir=tmp_path, hours=-1.0)
