"""The output rule's ingredients on fitted fusions: which fusions are bounded (their
estimate stays between their components', however far the inputs leave the fit data),
the stress test (one component's error doubled, its δ unchanged) and the check
predictions it scores."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.fusion_data import synthetic_d_f as fusion_data
from uahl.metrics import predictive_crps_rows
from uahl.sensor.fit import (
    FUSION_SPECS,
    FitConfig,
    _fit_all,
    _fitted_here,
    check_prediction,
    stress_scores,
    stressed,
)
from uahl.signals import DEG

CONFIG = FitConfig(seed=0, workers=1, gf_components=(1, 2), ablations=False)


@pytest.fixture(scope="module")
def fitted_specs():
    fit, check = fusion_data(900, 0), fusion_data(700, 1)
    specs = [s for s in FUSION_SPECS if _fitted_here(s, CONFIG, "delta_vm2_adaptive")]
    return fit, check, specs, _fit_all(specs, fit, check, CONFIG)


def test_bounded_fusions_stay_between_their_components_far_outside_the_fit(fitted_specs):
    _, _, specs, results = fitted_specs
    far = fusion_data(2000, 7, scale=5.0)  # |β| up to ~40°, fitted on ~8°
    estimates = np.column_stack([far.columns[f"beta_{c}"] for c in ("ml", "vm1", "vm2")])
    low, high = estimates.min(axis=1), estimates.max(axis=1)
    assert {s.name for s in specs if s.bounded} == {"EF", "EF-paper", "GDF", "PF", "only-ml",
                                                    "only-vm1", "only-vm2"}
    escaped = {}
    for spec, (est, _, _) in zip(specs, results, strict=True):
        beta = est.predict(far.X(spec.columns))
        outside = np.mean((beta < low - 1e-9) | (beta > high + 1e-9))
        if spec.bounded:
            assert outside == 0.0, spec.name
        escaped[spec.name] = outside
    # The declaration is not vacuous: an unbounded fusion does leave the hull here.
    assert max(escaped[n] for n in ("DF", "GF")) > 0.01


def test_check_prediction_is_what_the_fit_scored_on_check(fitted_specs):
    _, check, specs, results = fitted_specs
    for spec, (est, (beta, var), _) in zip(specs, results, strict=True):
        b, v = check_prediction(est, check.X(spec.columns))
        np.testing.assert_allclose(b, beta, rtol=0, atol=1e-12, err_msg=spec.name)
        np.testing.assert_allclose(v, var, rtol=1e-12, err_msg=spec.name)


def test_stress_doubles_one_components_error_and_nothing_else():
    data = fusion_data(500, 3)
    rows = stressed(data, "ml")
    np.testing.assert_allclose(rows.columns["beta_ml"] - data.y,
                               2.0 * (data.columns["beta_ml"] - data.y), atol=1e-15)
    for key in data.columns:
        if key != "beta_ml":
            assert rows.columns[key] is data.columns[key]
    assert rows.y is data.y


def test_stress_scores_move_only_with_the_components_a_fusion_reads(fitted_specs):
    _, check, specs, results = fitted_specs
    by_name = {s.name: (s, r) for s, r in zip(specs, results, strict=True)}
    for c in ("ml", "vm1", "vm2"):
        spec, (est, (beta, var), stress) = by_name[f"only-{c}"]
        as_is = float(np.mean(predictive_crps_rows(beta, var, check.y,
                                                   est.predictive_nu()))) / DEG
        for other in ("ml", "vm1", "vm2"):
            if other != c:  # a component alone ignores the others' stress
                assert stress[other] == pytest.approx(as_is, rel=1e-12)
        assert stress[c] > 1.5 * as_is  # its own error doubled
        assert stress == stress_scores(est, spec, check)
    # PF hedges: the ML model's doubled error costs it less than it costs ML alone.
    pf, ml = by_name["PF"][1][2], by_name["only-ml"][1][2]
    assert pf["ml"] < ml["ml"]
