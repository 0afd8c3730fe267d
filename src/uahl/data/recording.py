"""The in-memory recording type shared by every part of the package.

A :class:`Recording` is numpy-backed rather than a pandas frame: the window dataset
indexes views into one contiguous ``(N, 9)`` float64 array (no copies, zero-copy
``torch.from_numpy``), the Kalman filter and the simulator work on plain arrays, and
the streaming sensor handles one row at a time. pandas is used at the file edge only
(:meth:`Recording.to_frame` / :meth:`Recording.from_frame`).

All values are SI, ISO 8855 (see :mod:`uahl.signals`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from uahl import signals
from uahl.data.validate import median_period
from uahl.errors import DataError

RATE_TOLERANCE = 0.01
"""Two sample rates (or periods) within this relative distance are one rate: CAN jitter
moves the median period by far less. The windows, resampling, the ML models' rate check,
VMM-2's fit and ``uahl data inspect`` all decide "same rate" by it."""


EXACT_BETA = "sim_beta"
"""The ``extra`` channel holding the exact β at the CoG (rad) where the data come from the
simulator (``uahl simulate --exact-beta`` or ``--include-truth``, and the demo's data).
The reference β (the target) is what a Correvit measures, with its noise; where a
recording holds both, the evaluation also scores every estimator against the exact β
and reports the reference's own error (docs/evaluation.md, "The reference's own
error")."""


def same_rate(rate: float, reference: float) -> bool:
    """Whether ``rate`` is ``reference`` within :data:`RATE_TOLERANCE` (rates or periods)."""
    return abs(rate / reference - 1.0) <= RATE_TOLERANCE


@dataclass(frozen=True)
class Scenario:
    """A contiguous maneuver segment ``[start, stop)`` (row indices) of one recording."""

    scenario_id: str
    start: int
    stop: int
    maneuver: str = "unknown"
    driver: str = "unknown"
    friction: float | None = None
    wet: bool = False
    seed: int | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.start < self.stop:
            raise DataError(
                f"scenario {self.scenario_id!r}: need 0 <= start < stop, got "
                f"start={self.start}, stop={self.stop}"
            )

    @property
    def n_samples(self) -> int:
        return self.stop - self.start


@dataclass
class Recording:
    """One recording: time, the 9 onboard inputs (Eq. 15 order), the target when present.

    ``inputs[:, j]`` is channel ``signals.INPUT_CHANNELS[j]``; ``target`` is β at the CoG in
    rad or ``None`` for a vehicle without a reference sensor. ``scenarios`` cover the rows
    without overlap, in order; a recording without scenario information is one scenario.
    ``extra`` holds optional further SI channels (e.g. simulator truth) by name.
    """

    name: str
    time: np.ndarray
    inputs: np.ndarray
    target: np.ndarray | None = None
    scenarios: tuple[Scenario, ...] = ()
    source: str | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    """What the reader did to the file's values (a time unit converted, gaps filled,
    resampled), one line each, for the user to see."""

    def __post_init__(self) -> None:
        self.time = np.ascontiguousarray(self.time, dtype=np.float64)
        self.inputs = np.ascontiguousarray(self.inputs, dtype=np.float64)
        n = self.time.shape[0]
        where = self.source or self.name
        if self.time.ndim != 1:
            raise DataError(f"{where}: time must be 1-D, got shape {self.time.shape}")
        if self.inputs.shape != (n, signals.N_INPUTS):
            raise DataError(
                f"{where}: inputs must have shape ({n}, {signals.N_INPUTS}), "
                f"got {self.inputs.shape}"
            )
        if self.target is not None:
            self.target = np.ascontiguousarray(self.target, dtype=np.float64)
            if self.target.shape != (n,):
                raise DataError(f"{where}: target must have shape ({n},), got {self.target.shape}")
        for key, values in self.extra.items():
            if np.shape(values)[0] != n:
                raise DataError(f"{where}: extra channel {key!r} has wrong length")
        if not self.scenarios and n > 0:
            self.scenarios = (Scenario(scenario_id=self.name, start=0, stop=n),)
        self.scenarios = tuple(self.scenarios)
        expected_start = 0
        for sc in self.scenarios:
            if sc.start < expected_start or sc.stop > n:
                raise DataError(
                    f"{where}: scenario {sc.scenario_id!r} [{sc.start}, {sc.stop}) overlaps "
                    f"another or leaves the recording (0..{n})"
                )
            expected_start = sc.stop

    def __len__(self) -> int:
        return int(self.time.shape[0])

    @property
    def has_target(self) -> bool:
        return self.target is not None

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0]) if len(self) > 1 else 0.0

    @property
    def sample_period(self) -> float:
        """Measured sample period in s: the median time step (robust to CAN jitter and to
        a few gaps). Physics and ML compare it with the rate they assume."""
        if len(self) < 2:
            raise DataError(f"{self.source or self.name}: fewer than 2 samples, no rate")
        return median_period(self.time)

    @property
    def sample_rate(self) -> float:
        """Measured sample rate in Hz, ``1 / sample_period``."""
        return 1.0 / self.sample_period

    @property
    def measured_rate(self) -> float | None:
        """:attr:`sample_rate`, or None below 2 samples (no rate to check)."""
        return self.sample_rate if len(self) > 1 else None

    @property
    def stored_period(self) -> float | None:
        """:attr:`sample_period` to 1 ns (0.02 for 50 Hz time stamps): the period a model
        fitted on this recording keeps in its JSON; None below 2 samples."""
        if len(self) < 2:
            return None
        dt = round(self.sample_period, 9)
        if not dt > 0:
            raise DataError("time does not increase: no sample period", file=self.source,
                            column="time")  # fmt: skip
        return dt

    def channel(self, key: str) -> np.ndarray:
        """One input channel (a view) or the target, by canonical key."""
        if key == signals.TARGET.key:
            if self.target is None:
                raise KeyError(f"{self.source or self.name}: no target channel")
            return self.target
        if key == signals.TIME.key:
            return self.time
        if key in signals.IDX:
            return self.inputs[:, signals.IDX[key]]
        if key in self.extra:
            return self.extra[key]
        raise KeyError(f"{self.source or self.name}: no channel {key!r}")

    def slice(self, start: int, stop: int, name: str | None = None) -> Recording:
        """Rows ``[start, stop)`` as views, with the scenarios clipped to them."""
        scenarios = tuple(
            replace(sc, start=max(sc.start, start) - start, stop=min(sc.stop, stop) - start)
            for sc in self.scenarios
            if sc.stop > start and sc.start < stop
        )
        return Recording(
            name=name or self.name,
            time=self.time[start:stop],
            inputs=self.inputs[start:stop],
            target=None if self.target is None else self.target[start:stop],
            scenarios=scenarios,
            source=self.source,
            extra={k: v[start:stop] for k, v in self.extra.items()},
            notes=self.notes,
        )

    def scenario(self, scenario_id: str) -> Recording:
        for sc in self.scenarios:
            if sc.scenario_id == scenario_id:
                return self.slice(sc.start, sc.stop, name=sc.scenario_id)
        raise KeyError(f"{self.name}: no scenario {scenario_id!r}")

    def to_frame(self) -> pd.DataFrame:
        """Canonical SI frame: ``time``, the 9 input keys, ``sideslip`` when present."""
        data = {signals.TIME.key: self.time}
        for j, ch in enumerate(signals.INPUT_CHANNELS):
            data[ch.key] = self.inputs[:, j]
        if self.target is not None:
            data[signals.TARGET.key] = self.target
        for key, values in self.extra.items():
            data[key] = values
        return pd.DataFrame(data)

    @classmethod
    def from_frame(
        cls,
        frame: pd.DataFrame,
        *,
        name: str,
        scenarios: tuple[Scenario, ...] = (),
        source: str | None = None,
    ) -> Recording:
        """Inverse of :meth:`to_frame`; unknown columns become ``extra``."""
        missing = [c for c in (signals.TIME.key, *signals.INPUT_KEYS) if c not in frame]
        if missing:
            raise DataError(f"{source or name}: missing canonical column(s) {missing}")
        known = {signals.TIME.key, *signals.INPUT_KEYS, signals.TARGET.key}
        return cls(
            name=name,
            time=frame[signals.TIME.key].to_numpy(np.float64),
            inputs=frame[list(signals.INPUT_KEYS)].to_numpy(np.float64),
            target=(
                frame[signals.TARGET.key].to_numpy(np.float64)
                if signals.TARGET.key in frame
                else None
            ),
            scenarios=scenarios,
            source=source,
            extra={c: frame[c].to_numpy() for c in frame.columns if c not in known},
        )


def common_rate(recordings: Sequence[Recording]) -> float:
    """The one sample rate (Hz) of a set of recordings: the median of their measured rates
    (the windows refuse mixed rates); :data:`uahl.signals.SAMPLE_RATE_HZ` when none has
    two samples."""
    rates = [r for r in (rec.measured_rate for rec in recordings) if r is not None]
    return float(np.median(rates)) if rates else signals.SAMPLE_RATE_HZ
