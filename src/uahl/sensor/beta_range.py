"""The physically possible sideslip angle: no estimate outside it ever leaves the sensor.

A damaged weight file (values scaled by 10⁶) makes the ML model say β = −5·10⁸ degrees,
and a diverged filter can do the same for VMM-2. A car's sideslip angle cannot leave the
plausible range of the reference channel (:data:`uahl.signals.SIDESLIP`, ±60°: beyond it
the car is spinning, and the reference and every model are off their physics). A
component outside it is dropped for the tick (NaN, as if it had not run: an ML estimate
dropped is an ML fallback to VMM-2) and named ``beta_ml_out_of_range``; a fused β outside
it is a fusion fallback. On a clean drive no estimate comes near the range, so nothing
here changes a clean output.
"""

from __future__ import annotations

import math

from uahl import signals

BETA_MIN, BETA_MAX = signals.SIDESLIP.plausible_si
"""The physically possible β, rad."""

#: The components screened on every tick, before the fusion sees them.
SCREENED = ("beta_vm1", "beta_vm2")


def possible(beta: float) -> bool:
    """Whether ``beta`` (rad) is a finite, physically possible sideslip angle."""
    return BETA_MIN <= beta <= BETA_MAX  # NaN compares False


def label(key: str) -> str:
    """The flag label of a dropped component: ``"beta_ml_out_of_range"``."""
    return f"{key}_out_of_range"


def screen(comps: dict[str, float], keys=SCREENED) -> tuple[str, ...]:
    """Set each component of ``keys`` outside the possible range to NaN (dropped);
    the labels of those dropped."""
    dropped = ()
    for key in keys:
        value = comps.get(key, math.nan)
        if not math.isnan(value) and not possible(value):
            comps[key] = math.nan
            dropped += (label(key),)
    return dropped
