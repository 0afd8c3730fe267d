"""``uahl data check FILE``: every consistency and timing check, measured value and band.

So that a user sees why a file was flagged or refused: the unit and sign tests' ratios
(:func:`uahl.data.validate.physics_ratios`), the scale checks
(:mod:`uahl.data.consistency`), the lags between tied signals and the sample rate
(:mod:`uahl.data.timing_checks`), each with its tolerance and verdict, and the first
problem the reader itself would refuse the file for.
"""

from __future__ import annotations

from dataclasses import dataclass

from uahl.data import validate
from uahl.data.consistency import Check, check_physics, scale_checks
from uahl.data.recording import Recording
from uahl.data.timing_checks import rate_check, signal_lags


@dataclass(frozen=True)
class CheckReport:
    name: str
    checks: tuple[Check, ...]
    ratios: validate.PhysicsRatios
    problems: tuple[validate.Problem, ...]
    """Every finding of :func:`uahl.data.validate.check_physics` (fatal or not)."""

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    @property
    def refused(self) -> bool:
        return any(p.fatal for p in self.problems)

    def to_text(self) -> str:
        lines = [f"checks of {self.name}", f"physics   {self.ratios.to_text()}"]
        lines += [f"  {c.line()}" for c in self.checks]
        lines += [f"  {'problem' if p.fatal else 'warning'}: column {p.column!r}: {p.message}"
                  for p in self.problems]  # fmt: skip
        n_tested = sum(c.tested for c in self.checks)
        verdict = "refused (a unit, sign or scale is wrong)" if self.refused else (
            "flagged" if self.failed else "passes")  # fmt: skip
        lines.append(f"verdict   {verdict}: {len(self.failed)} of {n_tested} tested check(s) "
                     f"outside their tolerance")  # fmt: skip
        return "\n".join(lines)


def check_recording(rec: Recording) -> CheckReport:
    """Every check on a recording (damaged rows left out of the physics tests)."""
    clean = validate.undamaged_rows(rec.inputs)
    ratios = validate.physics_ratios(rec.inputs[clean])
    checks = (*scale_checks(ratios), *signal_lags(rec.time, rec.inputs), rate_check(rec.time))
    problems = check_physics(rec.inputs[clean], names={})
    return CheckReport(rec.name, tuple(checks), ratios, tuple(problems))
