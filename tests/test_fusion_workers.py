"""The fusion fits in several processes give the very fusions that one process fits."""

import numpy as np

from helpers.fusion_data import synthetic_d_f as fusion_data
from uahl.sensor.fit import FUSION_SPECS, FitConfig, _fit_all, _fitted_here


def test_fusion_fits_in_two_processes_equal_one_process_bit_for_bit():
    fit, check = fusion_data(900, 0), fusion_data(700, 1)
    results = {}
    for workers in (1, 2):
        config = FitConfig(seed=0, workers=workers, gf_components=(1, 2), ablations=False)
        specs = [s for s in FUSION_SPECS if _fitted_here(s, config, "delta_vm2_adaptive")]
        results[workers] = (specs, _fit_all(specs, fit, check, config))
    (specs, one), (_, two) = results[1], results[2]
    assert {"EF", "DF", "GDF", "GF", "PF"} <= {s.name for s in specs}
    for spec, (est1, (b1, v1), s1), (est2, (b2, v2), s2) in zip(specs, one, two, strict=True):
        np.testing.assert_array_equal(b1, b2, err_msg=spec.name)  # the check rows' estimates
        np.testing.assert_array_equal(v1, v2, err_msg=spec.name)
        assert s1 == s2, spec.name  # the output rule's stress scores
        assert bool(s1) == spec.bounded, spec.name
        X = check.X(spec.columns)
        np.testing.assert_array_equal(est1.predict(X), est2.predict(X), err_msg=spec.name)
        assert np.isfinite(b1).all() and (v1 > 0).all(), spec.name
