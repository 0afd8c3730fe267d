"""The sensor bundle: one folder of JSON + safetensors, a lossless round trip, and a batch
reference estimate that uses no future sample."""

import json
from dataclasses import replace

import numpy as np
import pytest

from helpers.sensor import tiny_bundle
from uahl.data.io import load_dataset
from uahl.errors import DataError
from uahl.fusion import EF_COLUMNS, H_COLUMNS
from uahl.sensor import batch_estimate, batch_estimates, load, save


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    bundle = tiny_bundle(root, seed=0)
    return root, bundle, load_dataset(root / "data")


def test_folder_holds_only_json_and_safetensors_and_a_complete_manifest(tiny):
    root, bundle, _ = tiny
    files = [p for p in (root / "sensor").rglob("*") if p.is_file()]
    assert files and {p.suffix for p in files} == {".json", ".safetensors"}
    manifest = json.loads((root / "sensor" / "manifest.json").read_text())
    for key in ("versions", "config", "seed", "data_fingerprint", "default_fusion",
                "uncertainty_key", "training_budget", "fusions"):  # fmt: skip
        assert key in manifest, key
    # The output was chosen on fusion-check: the least worst-case CRPS among the bounded.
    out = manifest["choices"]["sensor_output"]
    assert manifest["default_fusion"] == bundle.default_fusion == out["chosen"]
    scores = out["check_scores"]
    eligible = [n for n in scores if scores[n]["eligible"]]
    assert out["chosen"] == min(eligible, key=lambda n: (scores[n]["worst_crps_deg"],
                                                         scores[n]["crps_deg"]))
    assert {"EF", "DF", "GDF", "GF", "only-ml", "only-vm2"} <= set(scores)
    assert out["is_component"] == out["chosen"].startswith("only-")
    rows = manifest["fusion_data"]["fusion_fit_coverage"]
    assert sum(rows["conditions"].values()) == rows["rows"] == manifest["fusion_data"][
        "fusion_fit_windows"]
    assert {"EF", "DF", "GF"} <= set(bundle.fusions)
    assert len(manifest["data_fingerprint"]) == 64
    assert bundle.fusions["DF"].columns == H_COLUMNS
    assert bundle.fusions["EF"].columns == (*EF_COLUMNS, "abs_lat_acc")
    assert manifest["fusions"]["EF"] == {"file": "fusions/EF",
                                         "columns": [*EF_COLUMNS, "abs_lat_acc"]}
    assert bundle.fusions["GF"].display == "UAHL-GF" and bundle.fusions["DF-nll"].kind == "variant"


def test_save_load_round_trip_gives_identical_estimates(tiny, tmp_path):
    root, bundle, recordings = tiny
    rec = recordings[0]
    first = batch_estimate(bundle, rec)
    save(bundle, tmp_path / "copy")
    again = batch_estimate(load(tmp_path / "copy"), rec)
    assert first.keys() == again.keys()
    for key in first:
        np.testing.assert_array_equal(first[key], again[key], err_msg=key)


def test_batch_estimate_covers_every_sample_from_L_minus_1(tiny):
    _, bundle, recordings = tiny
    rec = recordings[1]
    est = batch_estimate(bundle, rec)
    L = bundle.window.encoder_length
    for key in ("beta", "variance", "beta_ml", "delta_ml", "beta_EF", "beta_GF"):
        assert np.all(np.isnan(est[key][: L - 1])), key
        assert np.all(np.isfinite(est[key][L - 1 :])), key
    assert np.all(est["variance"][L - 1 :] > 0)
    np.testing.assert_array_equal(est["beta"], est[f"beta_{bundle.default_fusion}"])
    np.testing.assert_array_equal(batch_estimate(bundle, rec, fusion="GF")["beta"], est["beta_GF"])
    # δ_ml is the clipped variance (docs/conventions.md: min(ν/(ν−2)σ², 1 deg²)).
    ok = np.isfinite(est["delta_ml"])
    np.testing.assert_allclose(est["delta_ml"][ok],
                               np.minimum(est["variance_ml"][ok], np.radians(1.0) ** 2),
    )  # fmt: skip
    with pytest.raises(DataError, match="no fusion"):
        batch_estimate(bundle, rec, fusion="nope")


def test_estimates_use_no_future_sample(tiny):
    """What the streaming sensor needs: changing rows after k leaves every estimate ≤ k."""
    _, bundle, recordings = tiny
    rec = recordings[0]
    k = 250
    changed = rec.slice(0, len(rec))
    changed.inputs = rec.inputs.copy()
    changed.inputs[k + 1 :] += 0.5
    a, b = batch_estimate(bundle, rec), batch_estimate(bundle, changed)
    for key in ("beta", "variance", "beta_ml", "beta_vm2", "delta_vm2"):
        np.testing.assert_allclose(a[key][: k + 1], b[key][: k + 1], rtol=0, atol=1e-12,
                                   err_msg=key)  # fmt: skip
    for key in ("beta", "beta_ml", "beta_vm2"):  # the change itself does reach the estimates
        assert not np.allclose(a[key][k + 1 :], b[key][k + 1 :]), key


def test_many_recordings_at_once_equal_one_by_one_and_stride_picks_a_grid(tiny):
    _, bundle, recordings = tiny
    both = batch_estimates(bundle, recordings[:2])
    for rec, est in zip(recordings[:2], both, strict=True):
        single = batch_estimate(bundle, rec)
        np.testing.assert_allclose(est["beta"], single["beta"], rtol=1e-6, atol=1e-9)
    strided = batch_estimates(bundle, recordings[:1], stride=7)[0]
    L = bundle.window.encoder_length
    done = np.flatnonzero(np.isfinite(strided["beta_ml"]))
    assert np.array_equal(done, np.arange(L - 1, len(recordings[0]), 7))
    # The online ML trust sums every 7th sample, each for 7 samples' time: an estimate of
    # the every-sample s_t, not equal to it; without it the grid's values are the same.
    assert bundle.ml_trust is not None
    s1, s7 = both[0]["ml_trust"][done], strided["ml_trust"][done]
    assert s1.max() > 1.0 and not np.array_equal(s7, s1)
    np.testing.assert_allclose(s7, s1, rtol=0.05)
    untrusting = replace(bundle, ml_trust=None)
    every = batch_estimates(untrusting, recordings[:1])[0]
    strided = batch_estimates(untrusting, recordings[:1], stride=7)[0]
    np.testing.assert_allclose(strided["beta"][done], every["beta"][done], rtol=1e-6,
                               atol=1e-9)  # fmt: skip


def test_load_refuses_a_folder_that_is_no_sensor(tmp_path):
    with pytest.raises(DataError, match="not a sensor folder"):
        load(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(DataError, match="not a uahl sensor"):
        load(tmp_path)
