"""The ML variance scale of a sensor moved to another car (uahl.sensor.ml_trust): the
ratio of the ML/VMM-2 mean square gap on the target to the source's, per condition,
never below 1; applied before every fusion, in the batch path and the stream alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uahl.data.synthetic import synthetic_recording
from uahl.sensor import batch_estimate
from uahl.sensor.bundle import load, save
from uahl.sensor.ml_trust import (
    MIN_ROWS,
    disagreement_by_condition,
    pooled,
    variance_scale,
)
from uahl.sensor.stream import VirtualSensor, estimates_to_arrays
from uahl.signals import DEG

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _columns(n, gap_sd, seed, speed=(1.0, 30.0), lat=(0.0, 6.0)):
    rng = np.random.default_rng(seed)
    beta = rng.normal(0, 2 * DEG, n)
    return {"beta_ml": beta + rng.normal(0, gap_sd, n), "beta_vm2": beta,
            "speed": rng.uniform(*speed, n), "lat_acc": rng.uniform(*lat, n)}


def test_the_statistic_is_the_mean_square_gap_per_condition():
    cols = _columns(40000, 0.5 * DEG, 0)
    cols["beta_ml"][:7] = np.nan  # rows without an ML estimate are left out
    stats = disagreement_by_condition(cols)
    assert sum(stats["rows"]) == 40000 - 7
    for ms in stats["mean_square_rad2"]:
        assert ms == pytest.approx((0.5 * DEG) ** 2, rel=0.05)
    both = pooled([stats, stats])
    assert both["rows"] == [2 * r for r in stats["rows"]]
    np.testing.assert_allclose(both["mean_square_rad2"], stats["mean_square_rad2"])


def test_the_scale_is_the_targets_excess_gap_and_never_raises_trust():
    source = disagreement_by_condition(_columns(40000, 0.3 * DEG, 1))
    same = disagreement_by_condition(_columns(40000, 0.3 * DEG, 2))
    worse = disagreement_by_condition(_columns(40000, 0.9 * DEG, 3))
    better = disagreement_by_condition(_columns(40000, 0.1 * DEG, 4))
    assert variance_scale(source, same)["scale"] == pytest.approx(1.0, abs=0.06)
    assert variance_scale(source, worse)["scale"] == pytest.approx(9.0, rel=0.06)
    out = variance_scale(source, better)
    assert out["ratio"] == pytest.approx(1 / 9, rel=0.06) and out["scale"] == 1.0


def test_the_scale_weights_by_the_targets_conditions_and_skips_thin_ones():
    """A target driven only slowly and calmly is compared with the source's slow, calm
    rows, not with its mix; a condition the source barely saw does not count."""
    slow_calm = dict(speed=(1.0, 5.0), lat=(0.0, 2.0))
    source = pooled([disagreement_by_condition(_columns(20000, 0.2 * DEG, 5, **slow_calm)),
                     disagreement_by_condition(_columns(20000, 1.0 * DEG, 6, speed=(6, 30)))])
    target = disagreement_by_condition(_columns(5000, 0.4 * DEG, 7, **slow_calm))
    out = variance_scale(source, target)
    assert out["conditions"] == [1] and out["scale"] == pytest.approx(4.0, rel=0.08)
    thin = {"mean_square_rad2": source["mean_square_rad2"],
            "rows": [MIN_ROWS - 1, *source["rows"][1:]]}
    assert variance_scale(thin, target) == {"scale": 1.0, "ratio": None, "conditions": []}


@pytest.fixture(scope="module")
def scaled_dir(tmp_path_factory):
    from helpers.sensor import tiny_bundle

    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("trust")
    bundle = tiny_bundle(tmp)
    bundle.ml_variance_scale = 7.0
    save(bundle, tmp / "scaled")
    return tmp


@pytest.mark.parametrize("fusion", ["PF", "EF"])
def test_a_scaled_sensor_scales_delta_ml_in_batch_and_stream_alike(scaled_dir, fusion):
    plain, scaled = load(scaled_dir / "sensor"), load(scaled_dir / "scaled")
    assert plain.ml_variance_scale == 1.0 and scaled.ml_variance_scale == 7.0
    rec = synthetic_recording(400, seed=5, noise=0.002)
    ref, got = batch_estimate(plain, rec, fusion=fusion), batch_estimate(scaled, rec,
                                                                         fusion=fusion)
    ok = np.isfinite(ref["variance_ml"])
    np.testing.assert_allclose(got["variance_ml"][ok], 7.0 * ref["variance_ml"][ok], rtol=1e-12)
    np.testing.assert_allclose(got["delta_ml"][ok],
                               np.minimum(7.0 * ref["variance_ml"][ok], np.float32(DEG**2)),
                               rtol=1e-12)  # fmt: skip
    np.testing.assert_array_equal(got["beta_ml"], ref["beta_ml"])
    if fusion == "PF":  # a less trusted ML model: PF's estimate moves
        assert not np.allclose(got["beta"][ok], ref["beta"][ok])
    sensor = VirtualSensor(scaled, fusion=fusion)
    stream = estimates_to_arrays(sensor.run(rec.inputs, rec.time))
    rows = np.isfinite(got["beta"]) & np.isfinite(stream["delta_ml"])
    np.testing.assert_allclose(stream["delta_ml"][rows], got["delta_ml"][rows], rtol=1e-5)
    np.testing.assert_allclose(stream["beta"][rows], got["beta"][rows], atol=1e-5)
