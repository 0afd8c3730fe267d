"""Wall time of a run's named stages (the ``timings_s`` of fit, evaluation and the demo)."""

from __future__ import annotations

import time


class Stopwatch:
    """Each :meth:`lap` stores the seconds since the previous lap (or the start) under a
    stage name, rounded to ``digits``; :meth:`total` is the time since the start."""

    def __init__(self, timings: dict[str, float] | None = None, *, digits: int = 2) -> None:
        self.timings = {} if timings is None else timings
        self.digits = digits
        self.start = self._last = time.perf_counter()

    def lap(self, name: str) -> float:
        now = time.perf_counter()
        self.timings[name] = round(now - self._last, self.digits)
        self._last = now
        return self.timings[name]

    def total(self) -> float:
        return round(time.perf_counter() - self.start, self.digits)
