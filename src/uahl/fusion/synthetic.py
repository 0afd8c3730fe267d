"""Synthetic fusion data with a known answer, for tests and examples.

Truth β ~ N(0, (2°)²). Each component is the truth plus Gaussian noise whose standard
deviation its δ states (heteroscedastic, known):

* ML: σ_ml = 0.15°·e^{0.8 g}; δ_ml = min(σ_ml², 1 deg²) (the clip of docs/conventions.md);
* VMM-1: δ_vm1 = 0.002·e^{g} rad/s, σ_vm1 = 0.05° + 0.25°·δ_vm1/0.002 (Hypothesis 1:
  the β error grows with the yaw-rate residual), doubled above 20 km/h where the
  kinematic model fails;
* VMM-2: σ_vm2 = 0.2°·e^{0.5 g}; δ_vm2 = σ_vm2²;

g independent standard normals, speed uniform in [1, 30] m/s. The inverse-variance
weighted mean of the three is the best linear fusion; any fusion that reads the δ's
must beat each component.
"""

from __future__ import annotations

import numpy as np

from uahl.fusion.columns import EF_COLUMNS
from uahl.signals import DEG


def synthetic_fusion_data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X with ``EF_COLUMNS``, y in rad, true noise sd per component (n, 3) in rad)."""
    rng = np.random.default_rng(seed)
    beta = rng.normal(0.0, 2.0 * DEG, n)
    speed = rng.uniform(1.0, 30.0, n)
    g = rng.standard_normal((n, 3))
    sd_ml = 0.15 * DEG * np.exp(0.8 * g[:, 0])
    delta_vm1 = 0.002 * np.exp(g[:, 1])
    sd_vm1 = (0.05 * DEG + 0.25 * DEG * delta_vm1 / 0.002) * np.where(speed > 20 / 3.6, 2.0, 1.0)
    sd_vm2 = 0.2 * DEG * np.exp(0.5 * g[:, 2])
    sd = np.column_stack([sd_ml, sd_vm1, sd_vm2])
    est = beta[:, None] + sd * rng.standard_normal((n, 3))
    cols = {
        "beta_ml": est[:, 0],
        "delta_ml": np.minimum(sd_ml**2, DEG**2),
        "beta_vm1": est[:, 1],
        "delta_vm1": delta_vm1,
        "beta_vm2": est[:, 2],
        "delta_vm2": sd_vm2**2,
        "speed": speed,
    }
    return np.column_stack([cols[c] for c in EF_COLUMNS]), beta, sd
