"""The whole-recording checks of a file, run on a live stream (``uahl stream``).

A file is checked once when it is read: units, signs and scales between the channels
(:func:`uahl.data.validate.check_physics`), the lags between tied signals and the sample
rate (:mod:`uahl.data.timing_checks`). A stream has no end to wait for: the rows are
collected in blocks of :data:`BLOCK_S` seconds, and each full block is checked the same
way. A failed check is named once, in one line, and its label is added to the flags of
every later tick (``lateral_gain_inconsistent``, ``yaw_vs_wheels_lag``), the way
``uahl run`` flags a file.
"""

from __future__ import annotations

import math

import numpy as np

from uahl import signals
from uahl.data import validate
from uahl.data.consistency import check_physics
from uahl.data.timing_checks import run_findings

BLOCK_S = 60.0
"""Seconds of rows per check (enough excitation for the tests on a normal drive)."""


class StreamChecks:
    """Collects SI rows and runs the file checks on each full block."""

    def __init__(self, dt: float = 1.0 / signals.SAMPLE_RATE_HZ, block_s: float = BLOCK_S):
        self.block = max(int(round(block_s / dt)), 10)
        self._time: list[float] = []
        self._rows: list[list[float]] = []
        self.labels: tuple[str, ...] = ()
        """Every label found so far, added to each later tick."""

    def add(self, t: float | None, x: list[float]) -> list[str]:
        """Keep one row; at the end of a block, the one-line messages of new findings."""
        self._time.append(math.nan if t is None else float(t))
        self._rows.append(list(x))
        if len(self._rows) < self.block:
            return []
        time, inputs = np.asarray(self._time), np.asarray(self._rows, dtype=np.float64)
        self._time, self._rows = [], []
        return self._check(time, inputs)

    def _check(self, time: np.ndarray, inputs: np.ndarray) -> list[str]:
        clean = validate.undamaged_rows(inputs) & np.isfinite(time)
        found = [
            (f"{p.column}_{p.kind}", f"{p.column}: {p.message}")
            for p in check_physics(inputs[clean], names={})
            if p.fatal
        ]
        found += run_findings(time, inputs)  # fmt: skip
        messages = []
        for label, message in found:
            if label not in self.labels:
                self.labels += (label,)
                messages.append(f"{message}; flagged {label} from here on")
        return messages
