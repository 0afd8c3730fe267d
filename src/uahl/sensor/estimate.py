"""What the streaming sensor answers per tick: :class:`Estimate` (β, its variance and 90 %
interval, the fusion's own output, the components, the status flags and the faulty
channels), its CSV row in file units (:data:`ROW_COLUMNS`) and the per-tick arrays of a
list of them (:func:`estimates_to_arrays`). :class:`uahl.sensor.stream.VirtualSensor`
makes them.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uahl.metrics import unit_quantile
from uahl.sensor.faults import FAULT_FLAGS, Flag, flag_names
from uahl.signals import DEG

Z90 = 1.6448536269514722  # standard normal 95 % quantile: a central 90 % interval
COMPONENT_KEYS = (
    "beta_ml", "delta_ml", "variance_ml", "beta_vm1", "delta_vm1", "beta_vm2", "delta_vm2",
    "delta_vm2_paper", "delta_vm2_adaptive", "ml_trust",
)  # fmt: skip


@functools.lru_cache(maxsize=64)
def _z90(nu: float) -> float:
    """Half width of the central 90 % interval per unit standard deviation."""
    return Z90 if math.isinf(nu) else unit_quantile(0.95, nu)


@dataclass
class Estimate:
    """The sensor's output for one tick, SI (rad, rad²).

    ``beta`` and ``variance`` are the sensor's answer (never NaN); ``beta_fused`` and
    ``variance_fused`` the fusion's own output (NaN when it did not run); ``components``
    the fusion inputs of this tick; ``ml_age`` the forecast step used (ticks since the ML
    window closed, −1 without an ML value); ``flags`` the status bits; ``faults`` the
    channels behind them.
    """

    time: float
    beta: float
    variance: float
    beta_fused: float
    variance_fused: float
    components: dict[str, float]
    flags: Flag
    ml_age: int = -1
    fusion: str = ""
    faults: tuple[str, ...] = ()
    """The input faults of this tick by channel (``"yaw_rate_nan"``; :mod:`uahl.sensor.faults`)."""
    nu: float = math.inf
    """The predictive's tails: Student-t ν of the fusion's recalibration, ∞ (Gaussian) for
    the fallback (:mod:`uahl.fusion.calibration`); ``variance`` is its variance."""

    @property
    def std(self) -> float:
        return math.sqrt(self.variance)

    @property
    def beta_low90(self) -> float:
        """Lower end of the central 90 % interval (Gaussian, or Student-t with ``nu``), rad."""
        return self.beta - _z90(self.nu) * self.std

    @property
    def beta_high90(self) -> float:
        return self.beta + _z90(self.nu) * self.std

    @property
    def ok(self) -> bool:
        """No fault flag (a forecast from an earlier window is not a fault)."""
        return not (self.flags & FAULT_FLAGS)

    def row(self) -> dict[str, Any]:
        """File units for CSV output: degrees, deg², the flags as int and as names
        (:func:`uahl.sensor.faults.flag_names`: ``"gap|ml_fallback|raised_uncertainty"``)."""
        out: dict[str, Any] = {
            "time": self.time,
            "beta_deg": self.beta / DEG,
            "beta_low90_deg": self.beta_low90 / DEG,
            "beta_high90_deg": self.beta_high90 / DEG,
            "variance_deg2": self.variance / DEG**2,
            "nu": self.nu,
            "beta_fused_deg": self.beta_fused / DEG,
            "variance_fused_deg2": self.variance_fused / DEG**2,
        }
        for key in COMPONENT_KEYS:
            value = self.components.get(key, math.nan)
            if key.startswith("beta"):
                out[f"{key}_deg"] = value / DEG
            elif key == "delta_vm1":
                out["delta_vm1_deg_s"] = value / DEG
            elif key == "ml_trust":  # s_t of the online ML trust: a ratio
                out["ml_trust"] = value
            else:
                out[f"{key}_deg2"] = value / DEG**2
        out["ml_age"] = self.ml_age
        out["status"] = int(self.flags)
        out["flags"] = flag_names(self.flags, self.faults)
        return out


ROW_COLUMNS = tuple(
    Estimate(0.0, 0.0, 1.0, 0.0, 1.0, {}, Flag.OK).row().keys()
)  # column order of :meth:`Estimate.row`


def estimates_to_arrays(estimates: Sequence[Estimate]) -> dict[str, np.ndarray]:
    """Per-tick arrays (SI) of a list of estimates: beta, variance, components, flags."""
    out: dict[str, np.ndarray] = {
        "time": np.array([e.time for e in estimates]),
        "beta": np.array([e.beta for e in estimates]),
        "variance": np.array([e.variance for e in estimates]),
        "beta_fused": np.array([e.beta_fused for e in estimates]),
        "variance_fused": np.array([e.variance_fused for e in estimates]),
        "flags": np.array([int(e.flags) for e in estimates], dtype=np.int64),
        "ml_age": np.array([e.ml_age for e in estimates], dtype=np.int64),
    }
    for key in COMPONENT_KEYS:
        out[key] = np.array([e.components.get(key, math.nan) for e in estimates])
    return out
