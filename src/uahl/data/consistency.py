"""Scale checks between channels that physics ties together: a factor on one signal is caught.

:func:`uahl.data.validate.check_physics` names the known unit mistakes (a factor 3.6,
57.3 or -1). A scale wrong by any other factor (a DBC factor off by 10 on the yaw rate)
passed. Here each tie's measured value is held against a tolerance band measured on
clean drives (the simulator's three preset cars, several hours, and the real ReV-StED
sample; docs/data.md lists the measurements) widened by a safety factor, so that a
clean drive never fires and a factor beyond the band always does:

* ``lateral_gain``: slope of a_y on v·ψ̇ (steady cornering: a_y = v·ψ̇, slope 1);
* ``rear_track``: slope of the rear wheel-speed difference on ψ̇ (the rear track, m);
* ``speedometer_gain``: speedometer / mean wheel speed (the speedometer over-reads a
  few per cent);
* ``steering_gain``: median v·δ_sw/ψ̇ at low a_y, the steering ratio times the
  wheelbase (m); against the car's own value where the car is known.

Every check returns a :class:`Check` (measured value, band, verdict), printed by
``uahl data check``; those outside their band become fatal :class:`Problem` s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uahl.data import validate
from uahl.data.validate import PhysicsRatios, Problem


@dataclass(frozen=True)
class Check:
    """One consistency or timing test: what was measured against which band."""

    name: str
    measured: float | None
    """None: the recording has too little excitation for the test."""
    low: float
    high: float
    unit: str
    column: str
    """The channel blamed when the test fails (canonical key)."""
    meaning: str
    """What the value is, for the report and the error."""
    hint: str = ""

    @property
    def tested(self) -> bool:
        return self.measured is not None and np.isfinite(self.measured)

    @property
    def passed(self) -> bool:
        return not self.tested or self.low <= self.measured <= self.high

    def line(self) -> str:
        """``lateral_gain  1.02  [0.7, 1.4]  ok  (a_y / (v·yaw rate))``."""
        value = "n/a" if not self.tested else f"{self.measured:.4g}"
        verdict = "not tested" if not self.tested else ("ok" if self.passed else "FAILS")
        unit = f" {self.unit}" if self.unit else ""
        return (f"{self.name:<22} {value:>9}{unit:<4} tolerance [{self.low:.4g}, "
                f"{self.high:.4g}]{unit}  {verdict:<10} {self.meaning}")  # fmt: skip

    def problem(self, names: dict[str, str]) -> Problem | None:
        """The failure as a fatal :class:`Problem` naming the channel, None if it passed."""
        if self.passed:
            return None
        unit = f" {self.unit}" if self.unit else ""
        return Problem(
            f"inconsistent_{self.name}",
            f"{self.meaning} = {self.measured:.4g}{unit}, outside the tolerance "
            f"[{self.low:.4g}, {self.high:.4g}]{unit} that clean drives stay in: "
            f"{self.hint or 'a scale (factor) is wrong'}; run `uahl data check` for every "
            f"check",
            names.get(self.column, self.column),
        )


# Bands: the clean drives' range widened by a safety margin (see the module docstring).
# Measured (bench/check_false_alarms.py, docs/data.md) over whole files and 60 s stream
# blocks: a_y/(v·ψ̇) 0.92-2.16 (a wet drive near the limit: a_y = v·(ψ̇ + β̇)), so the
# upper bound is 2.16 x 1.6; the rear track 1.10-2.52 m, upper bound 2.52 x 1.4.
LATERAL_GAIN = (0.6, 3.5)
REAR_TRACK_M = (0.45, 3.5)
# The speedometer: 1.5-2 stays the non-fatal warning of check_physics (an odd ratio).
SPEEDOMETER_GAIN = (0.5, 2.0)
STEERING_GAIN_M = (12.0, 260.0)
#: With the car known: measured / (steering ratio x wheelbase), around the understeer.
STEERING_GAIN_RELATIVE = (0.45, 4.0)


def scale_checks(stats: PhysicsRatios, steering_ratio_x_wheelbase: float | None = None
                 ) -> list[Check]:  # fmt: skip
    """The four scale checks on :func:`uahl.data.validate.physics_ratios`'s statistics."""
    checks = [
        Check("lateral_gain", stats.lat_acc_over_v_yaw, *LATERAL_GAIN, "", "yaw_rate",
              "a_y / (v·yaw rate)", "the yaw rate, the lateral acceleration or the speeds "
              "carry a wrong factor"),
        Check("rear_track", stats.rear_track_m, *REAR_TRACK_M, "m", "yaw_rate",
              "(v_rr − v_rl) / yaw rate (the rear track)",
              "the yaw rate or the wheel speeds carry a wrong factor"),
        Check("speedometer_gain", stats.speedometer_over_wheels, *SPEEDOMETER_GAIN, "",
              "speedometer", "speedometer / mean wheel speed",
              "the speedometer or the wheel speeds carry a wrong factor"),
    ]  # fmt: skip
    product = stats.steering_ratio_x_wheelbase_m
    if steering_ratio_x_wheelbase:
        relative = None if product is None else product / steering_ratio_x_wheelbase
        checks.append(Check("steering_gain", relative, *STEERING_GAIN_RELATIVE, "",
                            "steering_wheel_angle",
                            "v·steering / yaw rate over the car's steering ratio x wheelbase",
                            "the steering wheel angle (or the yaw rate) carries a wrong "
                            "factor, or the steering ratio is not this car's"))  # fmt: skip
    else:
        checks.append(Check("steering_gain", product, *STEERING_GAIN_M, "m",
                            "steering_wheel_angle",
                            "v·steering / yaw rate (steering ratio x wheelbase)",
                            "the steering wheel angle carries a wrong factor"))  # fmt: skip
    return checks


def scale_problems(stats: PhysicsRatios, names: dict[str, str]) -> list[Problem]:
    """The failed scale checks as fatal problems (the first failure per channel)."""
    out: list[Problem] = []
    seen: set[str | None] = set()
    for check in scale_checks(stats):
        p = check.problem(names)
        if p is not None and p.column not in seen:
            out.append(p)
            seen.add(p.column)
    return out


def check_physics(inputs: np.ndarray, *, names: dict[str, str]) -> list[Problem]:
    """:func:`uahl.data.validate.check_physics` and, when it finds nothing fatal, the
    scale checks: the test every reader of a recording runs."""
    problems = validate.check_physics(inputs, names=names)
    if any(p.fatal for p in problems):
        return problems
    return problems + scale_problems(validate.physics_ratios(inputs), names)
