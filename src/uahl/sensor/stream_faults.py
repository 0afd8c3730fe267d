"""The streaming sensor's answers to faults (a mixin of
:class:`uahl.sensor.stream.VirtualSensor`): missing ticks bridged by linear
interpolation, the last estimate repeated for a tick out of order or a duplicate, and the
VMM-2 fallback, whose variance never claims less than the recent clean one.

The faults are found elsewhere: each row's by :class:`uahl.sensor.faults.InputGuard`, the
tick's timing by :meth:`uahl.sensor.stream.VirtualSensor.step`, whole blocks of rows by
:mod:`uahl.sensor.stream_checks`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from uahl.sensor.estimate import Estimate
from uahl.sensor.faults import Flag


class FaultHandling:
    """The fault answers of :class:`~uahl.sensor.stream.VirtualSensor`, on its state
    (``faults``, ``dt``, ``fusion_name``, the last row, estimate and clean variance, the
    tick counter) and its per-tick steps (``_models``, ``_push_window``)."""

    def _fill_gap(self, row: np.ndarray, n: int) -> None:
        """Bridge ``n`` missing ticks by linear interpolation (marked bad in the window)."""
        prev, new = np.asarray(self._last_row), np.asarray(row)
        for k in range(1, n + 1):
            xi = prev + (new - prev) * (k / (n + 1))
            self._models(xi)
            self._push_window(xi, True)
            self._tick += 1

    def _repeat(self, flag: Flag, t: float) -> Estimate:
        if self._last is None:  # nothing to repeat yet: an honest "know nothing" answer
            var = math.radians(self.faults.fallback_floor_deg) ** 2 * 100
            return Estimate(
                t,
                0.0,
                var,
                math.nan,
                math.nan,
                {},
                flag | Flag.COLD_START | Flag.ML_FALLBACK | Flag.RAISED_UNCERTAINTY,
                -1,
                self.fusion_name,
            )
        return replace(self._last, flags=self._last.flags | flag)

    def _track_clean(self, var: float) -> None:
        """Slow average (1 s) of the clean variance: the fallback never claims less."""
        a = self.dt / 1.0
        self._clean_var = var if self._clean_var is None else (1 - a) * self._clean_var + a * var

    def _fallback(self, comps: dict[str, float]) -> tuple[float, float]:
        cfg = self.faults
        p = comps["delta_vm2"]
        var = max(cfg.fallback_inflation * p, math.radians(cfg.fallback_floor_deg) ** 2)
        if self._clean_var is not None:
            var = max(var, cfg.fallback_inflation * self._clean_var)
        beta = comps["beta_vm2"]
        if not math.isfinite(beta):
            beta = comps["beta_vm1"] if math.isfinite(comps["beta_vm1"]) else 0.0
        if not math.isfinite(var):
            var = math.radians(cfg.fallback_floor_deg) ** 2 * 100
        return beta, var
