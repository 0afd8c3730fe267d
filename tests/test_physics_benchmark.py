"""Physics on the simulator's benchmark (uahl.simulate): identification + both VMMs."""

from __future__ import annotations

import numpy as np
import pytest

from uahl.physics.api import split_for_fit, vmm_outputs, vmm_quality
from uahl.physics.identification import IdentificationConfig, identify
from uahl.physics.noise import fit_vmm2
from uahl.simulate import BenchmarkConfig, generate_benchmark


@pytest.mark.slow
def test_identification_and_vmms_on_simulated_benchmark():
    cfg = BenchmarkConfig.preset("default", hours=0.3, seed=1)
    recordings = generate_benchmark(cfg)
    truth = cfg.vehicle.params
    train, val, _ = split_for_fit(recordings, seed=1)
    ident = identify(train, config=IdentificationConfig(n_boot=20))
    assert ident.params.steering_ratio == pytest.approx(truth.steering_ratio, rel=0.03)
    assert ident.params.lr == pytest.approx(truth.lr, rel=0.05)
    fit = fit_vmm2(ident.params, train, val)
    ok = [r for r in recordings if np.max(np.abs(r.target)) < np.deg2rad(45)]  # no spin
    q = vmm_quality(ok, vmm_outputs(ok, ident.params, fit.model))
    vmm1, vmm2 = q["VMM-1"], q["VMM-2"]
    # The paper's pattern (Table 1/2: VMM-1 0.41° overall, 1.95° in c4; VMM-2 0.25°,
    # 0.48°): VMM-1 fails at high lateral acceleration, VMM-2 does not, and with
    # ReV-StED's condition mix VMM-2 is better overall by a factor of ≈ 0.6, not more.
    assert vmm1["c4"]["mae"] > 3 * vmm1["c3"]["mae"]
    assert vmm2["c4"]["mae"] < 0.5 * vmm1["c4"]["mae"]
    assert vmm2["all"]["mae"] < 0.8 * vmm1["all"]["mae"]


def test_identification_and_vmms_on_small_benchmark():
    """The same chain on the small preset, in the default suite."""
    cfg = BenchmarkConfig.preset("small", seed=0)
    recordings = generate_benchmark(cfg)
    truth = cfg.vehicle.params
    train, val, _ = split_for_fit(recordings, seed=0)
    ident = identify(train, config=IdentificationConfig(n_boot=20))
    assert ident.params.steering_ratio == pytest.approx(truth.steering_ratio, rel=0.06)
    assert abs(ident.params.steering_offset) < np.deg2rad(5.0)  # the simulator draws ±2°
    fit = fit_vmm2(ident.params, train, val)
    assert set(fit.variants) == {"paper", "paper_fitted", "steady_state"}
    outs = vmm_outputs(recordings, ident.params, fit.model)
    assert all(np.all(o["delta_vm2_adaptive"] >= o["delta_vm2"]) for o in outs)
    q = vmm_quality(recordings, outs)
    # Paper Table 1: VMM-2 0.25° against VMM-1 0.41°, a factor 0.61; here 0.51 (seed 0).
    assert q["VMM-2"]["all"]["mae"] < 0.6 * q["VMM-1"]["all"]["mae"]
    assert q["VMM-2"]["all"]["mae"] < 0.35  # deg; 0.24-0.29 on the test split of seed 0
