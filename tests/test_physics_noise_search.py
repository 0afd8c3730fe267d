"""The Q search of VMM-2's fit: the written-out Nelder-Mead is scipy's step for step, the
many-Q time loop gives the kernel's β bit for bit, and fit_q equals the search that runs
one filter per point (the procedure before the batched form)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize

from uahl.data.synthetic import synthetic_recording
from uahl.physics import noise
from uahl.physics.params import VehicleParams
from uahl.physics.vmm1 import wheel_speeds_consistent
from uahl.physics.vmm2 import Vmm2, Vmm2Config, Vmm2Noise
from uahl.physics.vmm2.kernel import SMALL_BATCH


@pytest.mark.parametrize("seed", range(40))
def test_nelder_mead_asks_scipys_points_and_returns_its_result(seed):
    rng = np.random.default_rng(seed)
    c, a = rng.normal(size=2) * 3, rng.uniform(0.2, 5)

    def f(x):
        return float((x[0] - c[0]) ** 2 + a * (x[1] - c[1]) ** 2
                     + 0.3 * np.sin(3 * x[0]) * np.cos(2 * x[1]))  # fmt: skip

    lo, hi = -rng.uniform(0.5, 4), rng.uniform(0.5, 4)
    x0 = rng.uniform(lo, hi, 2) if seed % 3 else np.array([hi, 0.0])  # at a bound too
    maxfev, xatol = int(rng.integers(3, 60)), float(rng.choice([0.02, 1e-4]))
    fatol = float(rng.choice([0.0, 1e-3]))
    asked_scipy, asked, prefetched = [], [], []
    ref = minimize(lambda x: (asked_scipy.append(tuple(x)), f(x))[1], x0, method="Nelder-Mead",
                   bounds=[(lo, hi), (lo, hi)],
                   options={"maxfev": maxfev, "xatol": xatol, "fatol": fatol})  # fmt: skip
    x, fun, calls = noise.nelder_mead(
        lambda x: (asked.append(tuple(x)), f(x))[1], x0, [(lo, hi), (lo, hi)], maxfev=maxfev,
        xatol=xatol, fatol=fatol, prefetch=lambda pts: prefetched.extend(map(tuple, pts)),
    )  # fmt: skip
    assert asked == asked_scipy
    np.testing.assert_array_equal(x, ref.x)
    assert fun == ref.fun and calls == ref.nfev
    assert set(asked) <= set(prefetched)  # every point asked was computed ahead


@pytest.fixture(scope="module")
def small_case():
    recs = [synthetic_recording(150 + 37 * i, seed=i, noise=0.002) for i in range(SMALL_BATCH + 1)]
    model = Vmm2(VehicleParams(), Vmm2Noise.prior(), Vmm2Config())
    r, _ = noise.estimate_r(model, recs)
    return recs, model.with_(noise=Vmm2Noise(q=model.noise.q, r=r, p0=r))


def test_many_q_at_once_give_the_kernels_beta_bit_for_bit(small_case):
    recs, model = small_case
    prep = model.prepare(*Vmm2.pad([r.inputs for r in recs]))
    qs = np.array([[1e-6, 1e-4], [1e-10, 1e-3], [3e-5, 2e-7]])
    many = noise._beta_for_many_q(model, prep, qs)
    for j, (qb, qy) in enumerate(qs):
        one = model.with_(noise=model.noise.with_q((qb, 0.0, qy))).filter_prepared(prep).beta
        got = many[:, :, j].T[np.argsort(prep.order)]
        np.testing.assert_array_equal(got, one)


def _fit_q_one_point_at_a_time(model, val, grid=(-10, -9, -8, -7, -6, -5, -4), max_evals=40):
    """The search as it ran before: one filter run per point, scipy's Nelder-Mead."""
    cache = {}
    prep = model.prepare(*Vmm2.pad([r.inputs for r in val]))
    targets = [r.target for r in val]
    masks = [wheel_speeds_consistent(r.inputs) for r in val]
    lo, hi = min(grid) - 3.0, max(grid) + 3.0

    def cost(log_q):
        key = (round(float(log_q[0]), 6), round(float(log_q[1]), 6))
        if key not in cache:
            m = model.with_(noise=model.noise.with_q((10.0 ** key[0], 0.0, 10.0 ** key[1])))
            cache[key] = noise._objective(m, prep, targets, masks, "mse")
        return cache[key]

    points = [np.array([a, b], dtype=np.float64) for a in grid for b in grid]
    values = [cost(p) for p in points]
    best = points[int(np.argmin(values))]
    res = minimize(cost, best, method="Nelder-Mead", bounds=[(lo, hi), (lo, hi)],
                   options={"maxfev": max_evals, "xatol": 0.02, "fatol": 0.0})  # fmt: skip
    if res.fun <= min(values):
        best = res.x
    return (float(10.0 ** best[0]), 0.0, float(10.0 ** best[1])), cost(best), len(cache)


def test_fit_q_equals_the_one_point_at_a_time_search(small_case):
    recs, model = small_case
    q, info = noise.fit_q(model, recs)
    want_q, want_value, want_n = _fit_q_one_point_at_a_time(model, recs)
    assert q == want_q  # to the last digit
    assert info["objective_value"] == want_value and info["n_evaluations"] == want_n
    assert info["n_evaluations"] > 49  # the grid and the refinement both ran


def test_the_variants_in_lockstep_equal_the_variants_one_after_the_other(small_case):
    recs, model = small_case
    train, val = recs[:5], recs[4:]
    fit = noise.fit_vmm2(model.params, train, val)
    base = Vmm2Config(dt=noise.fitting_period([*train, *val]))
    for measurement, got in fit.variants.items():
        alone = noise.fit_variant(model.params, replace(base, measurement=measurement), train, val)
        assert got.noise.q == alone.noise.q and got.noise.r == alone.noise.r, measurement
        assert got.noise.procedure == alone.noise.procedure, measurement
    assert len(fit.variants) == 3


def test_a_failing_variant_fails_the_fit_without_a_hang(small_case, monkeypatch):
    recs, model = small_case
    real = noise.estimate_r

    def broken(m, train):
        if m.config.measurement == "steady_state":
            raise noise.DataError("broken on purpose")
        return real(m, train)

    monkeypatch.setattr(noise, "estimate_r", broken)
    with pytest.raises(noise.DataError, match="broken on purpose"):
        noise.fit_vmm2(model.params, recs[:5], recs[4:])
