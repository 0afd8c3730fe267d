"""The distribution check: channels of a recording that cannot be the signal the sensor was
trained on (a switch written where a pressure was trained, a dead channel while the
vehicle moves, values far outside the training range).

Unlike the checks of :mod:`uahl.data.validate`, which judge a recording by itself, this
one compares it with the training data (its :class:`uahl.data.windows.Normalizer`), and
its findings are flags, not errors. :mod:`uahl.data.validate` re-exports
:func:`check_distribution` and :class:`DistributionFinding`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from uahl import signals

#: Finite samples a channel needs before its distribution is judged.
MIN_DISTRIBUTION_SAMPLES = 50
#: A percentile (1st or 99th) this many training standard deviations from the training
#: mean: the channel is not on the training data's scale (a unit, a factor, an offset).
FAR_OUTSIDE_SIGMAS = 10.0
#: Mean wheel speed (m/s) above which a constant steering, yaw-rate or a_y channel is dead.
MOVING_SPEED = 1.0


@dataclass(frozen=True)
class DistributionFinding:
    """A channel whose values cannot come from the distribution the sensor was trained on."""

    key: str
    kind: str
    """``constant``, ``two_valued`` or ``outside_training``."""
    message: str

    @property
    def label(self) -> str:
        """The flag name of the finding: ``"brake_pressure_two_valued"``."""
        return f"{self.key}_{self.kind}"


def check_distribution(
    inputs: np.ndarray, normalizer=None, *, names: dict[str, str] | None = None
) -> list[DistributionFinding]:
    """Channels of the SI inputs ``(N, 9)`` that cannot be the trained signal.

    * two-valued: exactly two distinct values (a switch; e.g. a brake switch written as
      ``True``/``False`` or 0/1 where the model was trained on pressures);
    * constant while the vehicle moves (a dead or unconnected channel; a constant brake at
      0, no braking, is normal);
    * outside the training range: the 1st or 99th percentile more than
      :data:`FAR_OUTSIDE_SIGMAS` training standard deviations from the training mean
      (``normalizer``: :class:`uahl.data.windows.Normalizer`; skipped without one).

    Only finite values count, and a channel needs :data:`MIN_DISTRIBUTION_SAMPLES` of them.
    """
    inputs = np.asarray(inputs, dtype=np.float64)
    names = names or {}
    out: list[DistributionFinding] = []
    wheels = inputs[:, [signals.IDX[k] for k in signals.WHEEL_SPEED_KEYS]]
    with warnings.catch_warnings():  # rows without any finite wheel speed: no speed
        warnings.simplefilter("ignore", RuntimeWarning)
        speed = np.nanmedian(np.abs(np.nanmean(wheels, axis=1))) if len(inputs) else 0.0
    moving = bool(np.isfinite(speed) and speed > MOVING_SPEED)
    for j, channel in enumerate(signals.INPUT_CHANNELS):
        key = channel.key
        col = names.get(key, key)
        v = inputs[:, j]
        v = v[np.isfinite(v)]
        if v.size < MIN_DISTRIBUTION_SAMPLES:
            continue
        distinct = np.unique(v[:10_000]) if v.size > 10_000 else np.unique(v)
        if distinct.size <= 2 and v.size > 10_000:
            distinct = np.unique(v)
        f = channel.si_to_file
        if distinct.size == 2:
            a, b = (float(f(x)) for x in distinct)
            what = " (a brake switch read as a pressure?)" if key == "brake_pressure" else ""
            out.append(DistributionFinding(key, "two_valued", (
                f"{col}: only two values, {a:g} and {b:g}, in {v.size} rows: a switch, not "
                f"the measured signal the sensor was trained on{what}")))  # fmt: skip
            continue
        if distinct.size == 1:
            value = float(distinct[0])
            if (key == "brake_pressure" and value == 0.0) or (
                key not in ("brake_pressure",) and not moving
            ):
                continue
            out.append(DistributionFinding(key, "constant", (
                f"{col}: constant {float(f(value)):g} in all {v.size} rows"
                f"{' while the vehicle moves' if moving else ''}: a dead or unconnected "
                f"channel")))  # fmt: skip
            continue
        if normalizer is None:
            continue
        mean = float(normalizer.input_mean[j])
        std = float(normalizer.input_std[j])
        lo, hi = np.percentile(v, [1.0, 99.0])
        far = max((hi - mean) / std, (mean - lo) / std)
        if far > FAR_OUTSIDE_SIGMAS:
            edge = hi if (hi - mean) >= (mean - lo) else lo
            out.append(DistributionFinding(key, "outside_training", (
                f"{col}: {'99th' if edge == hi else '1st'} percentile {float(f(edge)):.4g} "
                f"is {far:.0f} σ from the training mean {float(f(mean)):.4g} "
                f"(σ {std:.3g} SI): not the training data's unit or scale")))  # fmt: skip
    return out
