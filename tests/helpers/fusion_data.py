"""The synthetic fusion components (known noise, :mod:`uahl.fusion.synthetic`) as D_f."""

from __future__ import annotations

import numpy as np

from uahl.fusion.columns import EF_COLUMNS
from uahl.fusion.synthetic import synthetic_fusion_data
from uahl.sensor.fit import FusionData


def synthetic_d_f(n: int, seed: int, scale: float = 1.0) -> FusionData:
    """``n`` rows with every column the registry's fusions read; ``scale`` multiplies every
    β (truth and estimates): 5 puts them far outside a fit at 1."""
    X, y, _ = synthetic_fusion_data(n, seed)
    cols = {c: X[:, i] for i, c in enumerate(EF_COLUMNS)}
    for c in ("beta_ml", "beta_vm1", "beta_vm2"):
        cols[c] = scale * cols[c]
    cols["lat_acc"] = np.random.default_rng(seed + 100).uniform(-6.0, 6.0, n)
    cols["delta_vm2_paper"] = cols["delta_vm2"]
    cols["delta_vm2_adaptive"] = 1.5 * cols["delta_vm2"]
    return FusionData(cols, scale * y)
