"""The virtual sensor on the car: one 50 Hz CAN row in, β and its uncertainty out.

:class:`VirtualSensor` runs a sensor bundle (:mod:`uahl.sensor.bundle`) one tick at a
time with the same arithmetic as the batch evaluation
(:func:`uahl.sensor.bundle.batch_estimate`), so that on clean data both agree to 1e-5:

* VMM-1 and VMM-2 (:class:`uahl.physics.vmm1.Vmm1`, :class:`uahl.physics.vmm2.Vmm2Stream`)
  carry their state from tick to tick;
* the ML model (a backend of :mod:`uahl.sensor.backends`: torch or onnxruntime) sees the
  last L normalised rows (a ring buffer written twice, so that the window is always one
  contiguous slice without copying), the decoder its last B+1 rows followed by F zero
  rows (docs/conventions.md, windows);
* the fusion gets the row of the tick in the columns its bundle record names
  (:class:`uahl.fusion.FittedFusion`), and runs in its per-row form
  (:func:`uahl.fusion.row_predictor`; DF in numpy) or as an exported ONNX graph.

Latency compensation (the paper's rolling forecast): the model predicts t = L … L+F.
With ``ml_every=k`` the model runs only every k-th tick, and with ``ml_delay=d`` its
result becomes usable d ticks after its window closed; in between, the tick uses the
forecast step (age of the window) of the latest usable result, so every tick still gets
a fused estimate. A result older than F ticks is stale: the sensor falls back to VMM-2.

Faults (:mod:`uahl.sensor.faults`): every row is checked and repaired before any model
sees it; rows that were repaired count as bad in the ML window; with more than
``max_bad_rows`` bad rows in the window, while standing still, reversing, or before the
window is full, β comes from VMM-2 with a raised variance. β and its variance are
never NaN. Component values that do not exist at a tick (β_ml before the first window)
are NaN. The sensor's answers to faults (a gap bridged, a tick repeated, the VMM-2
fallback) are :mod:`uahl.sensor.stream_faults`; its output, :class:`Estimate`, is
:mod:`uahl.sensor.estimate`.

Asynchronous buses: :meth:`VirtualSensor.push` takes per-channel updates with their own
timestamps; :meth:`VirtualSensor.tick` samples them on the 50 Hz tick with the
closest-preceding rule of :mod:`uahl.data.sync` (the last update with ``t <= t_tick``).
"""

from __future__ import annotations

import bisect
import math
import os
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from uahl import signals
from uahl.errors import ConfigError, DataError
from uahl.fusion import column_value, row_predictor
from uahl.ml.student_t import delta_ml, scaled_delta_ml
from uahl.physics.vmm1 import Vmm1
from uahl.sensor import beta_range
from uahl.sensor.adaptation import (
    AdaptationConfig,
    adaptation_for,
    retuned,
    save_adaptation,
)
from uahl.sensor.adaptation import vehicle_name as adaptation_vehicle
from uahl.sensor.backends import make_backend
from uahl.sensor.bundle import load
from uahl.sensor.estimate import ROW_COLUMNS as ROW_COLUMNS  # re-exported: the CSV's columns
from uahl.sensor.estimate import Estimate
from uahl.sensor.faults import (
    FAULT_FLAGS,
    FaultConfig,
    Flag,
    InputGuard,
    motion_bits,
)
from uahl.sensor.ml_trust import OnlineTrust
from uahl.sensor.stream_faults import FaultHandling
from uahl.signals import INPUT_KEYS, N_INPUTS, SAMPLE_RATE_HZ

# Flag bits as ints for the per-tick path
_RESTART, _MISSING_TICK, _GAP_FILLED, _ML_FORECAST, _COLD_START, _RAISED, _FUSION_FALLBACK = (
    int(f) for f in (Flag.RESTART, Flag.MISSING_TICK, Flag.GAP_FILLED, Flag.ML_FORECAST,
                     Flag.COLD_START, Flag.RAISED_UNCERTAINTY, Flag.FUSION_FALLBACK))  # fmt: skip
_ML_FALLBACK, _REVERSING = int(Flag.ML_FALLBACK), int(Flag.REVERSING)
_BETA_RANGE = int(Flag.BETA_OUT_OF_RANGE)
_NOT_MOVING, _FAULT_BITS = int(Flag.STANDSTILL | Flag.REVERSING), int(FAULT_FLAGS)
# Ticks the online ML trust does not count: an input or timing fault (the batch path has
# none on a clean recording; standstill is its own speed rule in uahl.sensor.ml_trust).
_TRUST_SKIP = _FAULT_BITS & ~(_NOT_MOVING | int(Flag.COLD_START))

_FLAGS: dict[int, Flag] = {}


def _flag(bits: int) -> Flag:
    """``Flag(bits)``, cached (constructing a composite enum value costs per tick)."""
    flag = _FLAGS.get(bits)
    if flag is None:
        flag = _FLAGS[bits] = Flag(bits)
    return flag


# ----------------------------------------------------------------------------- the sensor
@dataclass
class _MlResult:
    window_tick: int
    available_tick: int
    beta: np.ndarray
    variance: np.ndarray | None
    bad_rows: int


@dataclass
class _Channel:
    """Pushed updates of one channel: pending (time-sorted) and the current one."""

    pending: list[tuple[float, float]] = field(default_factory=list)
    current: tuple[float, float] | None = None


class VirtualSensor(FaultHandling):
    """Streaming β estimator over a sensor bundle; see the module docstring."""

    def __init__(
        self,
        bundle,
        *,
        backend: str = "torch",
        fusion: str | None = None,
        ml_every: int = 1,
        ml_delay: int = 0,
        faults: FaultConfig | None = None,
        onnx_dir: str | os.PathLike | None = None,
        dt: float = 1.0 / SAMPLE_RATE_HZ,
        adapt: bool | AdaptationConfig = False,
        vehicle: str | None = None,
    ) -> None:
        self.bundle = bundle
        # Online adaptation (uahl.sensor.adaptation): VMM-2's offset, ratio and stiffness
        # learnt while driving, per car, kept across restarts (it is slow by design).
        self.adaptation = None
        if adapt:
            self.adaptation = adaptation_for(
                bundle, vehicle, adapt if isinstance(adapt, AdaptationConfig) else None)
            self.vehicle = vehicle or adaptation_vehicle(bundle)
        w = bundle.window
        self.L, self.B, self.F = w.encoder_length, w.context_length, w.forecast_length
        if ml_every < 1 or ml_delay < 0:
            raise ConfigError(f"need ml_every >= 1 and ml_delay >= 0, got {ml_every}, {ml_delay}")
        self.ml_every, self.ml_delay, self.dt = int(ml_every), int(ml_delay), float(dt)
        self.faults = faults or FaultConfig()
        self.fusion_name = fusion or bundle.default_fusion
        if self.fusion_name not in bundle.fusions:
            raise ConfigError(
                f"unknown fusion {self.fusion_name!r}; the bundle has {sorted(bundle.fusions)}"
            )
        record = bundle.fusions[self.fusion_name]
        self.columns = record.columns
        self._nu = record.nu
        self._fusion_row = np.zeros((1, len(self.columns)), dtype=np.float64)
        self.uncertainty_key = bundle.uncertainty_key
        self.backend = make_backend(bundle, backend, onnx_dir)
        # The fusion of one row: an exported DF net on the onnx backend, otherwise the
        # estimator's per-row form (DF in numpy, :func:`uahl.fusion.row_predictor`).
        self.fusion = self.backend.exported_fusion(self.fusion_name, record)
        if self.fusion is None:
            self.fusion = row_predictor(record.estimator)
        self._mean = np.asarray(bundle.normalizer.input_mean, dtype=np.float64)
        self._std = np.asarray(bundle.normalizer.input_std, dtype=np.float64)
        self._mean_list, self._std_list = self._mean.tolist(), self._std.tolist()
        self._vmm1 = Vmm1(bundle.params)
        self._ml_scale = float(getattr(bundle, "ml_variance_scale", 1.0))
        reference = getattr(bundle, "ml_trust", None)
        self._trust = None if reference is None else OnlineTrust(reference)
        self.reset()

    @classmethod
    def load(
        cls,
        sensor_dir: str | os.PathLike,
        backend: str = "torch",
        fusion: str | None = None,
        **kwargs,
    ) -> VirtualSensor:
        """Load a sensor bundle folder (``uahl fit`` output) and build the sensor on it."""
        onnx_dir = kwargs.pop("onnx_dir", None)
        if backend == "onnx" and onnx_dir is None:
            onnx_dir = os.path.join(os.fspath(sensor_dir), "onnx")
        return cls(load(sensor_dir, baselines=False), backend=backend, fusion=fusion,
                   onnx_dir=onnx_dir, **kwargs)  # fmt: skip

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything: empty window, fresh filters, no pushed updates (a cold start)."""
        self._restart()
        if self._trust is not None:  # a new drive (a long gap keeps what it measured)
            self._trust.reset()
        self._channels: dict[str, _Channel] = {}
        self._push_flags = Flag.OK
        self._last_tick_time = -math.inf

    def save_adaptation(self, sensor_dir: str | os.PathLike) -> None:
        """Keep what the online adaptation learnt with the sensor folder (per car)."""
        if self.adaptation is None:
            raise ConfigError("this sensor runs without online adaptation (adapt=True)")
        save_adaptation(sensor_dir, self.vehicle, self.adaptation)
        if hasattr(self.bundle, "adaptation"):
            self.bundle.adaptation[self.vehicle] = self.adaptation.to_dict()

    def _restart(self) -> None:
        """Empty window and fresh filters; pushed bus updates are kept (a long gap)."""
        self._vmm2 = self.bundle.vmm2.stream()
        if getattr(self, "adaptation", None) is not None:
            self._vmm2 = retuned(self._vmm2, self.adaptation.params(), self.bundle.vmm2)
        self._adaptive = hasattr(self._vmm2, "delta_adaptive")
        if self.uncertainty_key != "delta_vm2" and not self._adaptive:
            raise ConfigError(
                f"the bundle's fusions use {self.uncertainty_key!r}, which this version of "
                f"uahl.physics does not compute one sample at a time"
            )
        self._guard = InputGuard(self.bundle.params, self.faults)
        self._ring = np.zeros((2 * self.L, N_INPUTS), dtype=np.float32)
        self._bad = np.zeros(self.L, dtype=bool)
        self._n_bad = 0  # == self._bad.sum(), kept per tick
        self._pos = 0
        self._filled = 0
        self._tick = -1
        self._t_last: float | None = None
        self._t_grid = 0.0
        self._x_dec = np.zeros((self.B + self.F + 1, N_INPUTS), dtype=np.float32)
        self._ml: _MlResult | None = None
        self._ml_pending: deque[_MlResult] = deque()
        self._last_run = -(10**9)
        self._clean_var: float | None = None
        self._last: Estimate | None = None

    @property
    def window_full(self) -> bool:
        return self._filled >= self.L

    @property
    def bad_rows(self) -> int:
        """Bad rows in the current ML window."""
        return self._n_bad

    def _mark_last_row_bad(self) -> None:
        i = (self._pos - 1) % self.L
        if not self._bad[i]:
            self._bad[i] = True
            self._n_bad += 1

    # ------------------------------------------------------------------ input parsing
    def _row_of(self, sample) -> tuple[np.ndarray, float | None]:
        if type(sample) is list and len(sample) == N_INPUTS:  # the usual row: no ABC check
            return sample, None
        if isinstance(sample, Mapping):
            t = sample.get("time")
            x = [float(sample.get(k, math.nan)) for k in INPUT_KEYS]
            return x, (None if t is None else float(t))
        if len(sample) != N_INPUTS:
            raise DataError(
                f"a sample needs {N_INPUTS} input values (Eq. 15 order), got {len(sample)}"
            )
        return sample, None

    # ------------------------------------------------------------------ one tick
    def step(self, sample, t: float | None = None) -> Estimate:
        """One 50 Hz row: a mapping (canonical keys, optional ``time``), 9 SI values in
        Eq. 15 order, or ``None`` for a tick without a sample (the last inputs are held)."""
        flags = 0  # Flag bits as an int until the Estimate (enum arithmetic costs per tick)
        if sample is not None:
            x, t_sample = self._row_of(sample)
            t = t_sample if t_sample is not None else t
        if t is None:
            t = 0.0 if self._t_last is None else self._t_last + self.dt
        t = float(t)
        ticks = 1
        if self._t_last is not None:
            if not math.isfinite(t) or t < self._t_last:
                return self._repeat(Flag.OUT_OF_ORDER, t)
            # Ticks on the nominal 50 Hz grid, so that timestamp jitter below half a tick
            # neither looks like a gap nor like a duplicate.
            ticks = round((t - self._t_grid) / self.dt)
            if ticks < 1:
                return self._repeat(Flag.DUPLICATE, t)
            if ticks - 1 > self.faults.max_gap_ticks:
                self._restart()
                flags |= _RESTART
                ticks = 1
        elif not math.isfinite(t):
            t = 0.0
        if self._t_last is None:
            self._t_grid = t
        else:  # follow a slowly drifting clock, not the jitter
            nominal = self._t_grid + ticks * self.dt
            self._t_grid = nominal + 0.05 * (t - nominal)
        if sample is None:
            row, bad = self._guard.hold(), True
            flags |= _MISSING_TICK
            faults = ()
        else:
            row, guard_flags, bad = self._guard.check(x, ticks)
            flags |= guard_flags
            faults = self._guard.faults
        if ticks > 1:
            self._fill_gap(row, ticks - 1)
            flags |= _GAP_FILLED
        self._t_last = t
        est = self._advance(t, row, bad, flags)
        est.faults = (*faults, *est.faults) if est.faults else faults
        return est

    def _models(self, row) -> dict[str, float]:
        b1, _, d1 = self._vmm1.update(row)
        b2, _, p = self._vmm2.update(row)
        comps = {"beta_vm1": b1, "delta_vm1": d1, "beta_vm2": b2, "delta_vm2": p}
        comps["delta_vm2_paper"] = p
        if self._adaptive:  # VMM-2's onboard-only δ, updated by the same step
            comps["delta_vm2_adaptive"] = self._vmm2.delta_adaptive
        # H's delta_vm2 column is the δ the fusions were fitted on (as batch_estimate)
        comps["delta_vm2"] = comps[self.uncertainty_key]
        self._last_row = row
        return comps

    def _push_window(self, row, bad: bool) -> None:
        # (x − mean)/std in float64, then float32 on assignment: the batch windows'
        # arithmetic exactly (plain floats: cheaper than numpy for 9 values)
        z = [(v - m) / sd for v, m, sd in zip(row, self._mean_list, self._std_list, strict=True)]
        i = self._pos
        self._ring[i] = z
        self._ring[i + self.L] = z
        self._n_bad += bool(bad) - bool(self._bad[i])
        self._bad[i] = bad
        self._pos = (i + 1) % self.L
        self._filled += 1

    def _advance(self, t: float, row, bad: bool, flags: int) -> Estimate:
        self._tick += 1
        comps = self._models(row)
        dropped = beta_range.screen(comps)  # an impossible β never reaches the fusion
        if dropped:
            flags |= _BETA_RANGE
        if self.adaptation is not None and self.adaptation.update(
                row, bad=bad or bool(flags & FAULT_FLAGS)):
            self._vmm2 = retuned(self._vmm2, self.adaptation.params(), self.bundle.vmm2)
        self._push_window(row, bad)
        if self._push_flags:
            flags |= int(self._push_flags)
            self._push_flags = Flag.OK
        motion = motion_bits(row, self.faults)
        flags |= motion
        if motion & _REVERSING:
            self._mark_last_row_bad()
        self._run_ml()
        ml = self._current_ml()
        age = -1 if ml is None else self._tick - ml.window_tick
        if ml is not None:
            comps["beta_ml"] = beta_ml = float(ml.beta[age])
            if not beta_range.possible(beta_ml):  # e.g. damaged weights: an ML fallback
                comps["beta_ml"] = beta_ml = math.nan
                flags |= _BETA_RANGE
                dropped += (beta_range.label("beta_ml"),)
            if ml.variance is not None:
                variance = float(ml.variance[age])
                scale = self._ml_scale  # > 1: a sensor moved to another car (ml_trust)
                if self._trust is not None:  # the online ML trust of this drive
                    clean = not (flags & _TRUST_SKIP or ml.bad_rows or self._n_bad)
                    s_t = (self._trust.update(beta_ml, comps["beta_vm2"],
                                              row[signals.I_SPEEDOMETER],
                                              row[signals.I_LAT_ACC], self.dt)
                           if clean else self._trust.scale)  # fmt: skip
                    comps["ml_trust"] = s_t
                    scale = max(scale, s_t)
                if scale != 1.0:
                    comps["variance_ml"], comps["delta_ml"] = scaled_delta_ml(variance, scale)
                else:
                    comps["variance_ml"], comps["delta_ml"] = variance, delta_ml(variance)
            else:
                comps["delta_ml"] = comps["variance_ml"] = math.nan
            if age > 0:
                flags |= _ML_FORECAST
        else:
            comps["beta_ml"] = comps["delta_ml"] = comps["variance_ml"] = beta_ml = math.nan
        if not self.window_full:
            flags |= _COLD_START
        comps["speed"] = float(row[signals.I_SPEEDOMETER])
        comps["lat_acc"] = float(row[signals.I_LAT_ACC])  # fusion context
        ml_ok = (
            ml is not None
            and ml.bad_rows <= self.faults.max_bad_rows
            and math.isfinite(beta_ml)
            and not (motion & _NOT_MOVING)
        )
        beta_f = var_f = math.nan
        if ml is not None and math.isfinite(beta_ml):
            beta_f, var_f = self._fuse(comps)
            if math.isfinite(beta_f) and not beta_range.possible(beta_f):
                beta_f = var_f = math.nan  # a fusion fallback
                flags |= _BETA_RANGE
                dropped += (beta_range.label("beta_fused"),)
        if ml_ok and math.isfinite(beta_f) and math.isfinite(var_f) and var_f >= 0:
            beta, var = beta_f, var_f
            if flags & _FAULT_BITS or ml.bad_rows or self._n_bad:
                var *= self.faults.fault_inflation
                flags |= _RAISED
            else:
                self._track_clean(var)
        else:
            if ml_ok:
                flags |= _FUSION_FALLBACK
            beta, var = self._fallback(comps)
            flags |= _ML_FALLBACK | _RAISED
        del comps["speed"], comps["lat_acc"]
        est = Estimate(t, beta, var, beta_f, var_f, comps, _flag(flags), age, self.fusion_name,
                       dropped, nu=math.inf if flags & _ML_FALLBACK else self._nu)  # fmt: skip
        self._last = est
        return est

    # ------------------------------------------------------------------ ML scheduling
    def _run_ml(self) -> None:
        if not self.window_full or self._tick - self._last_run < self.ml_every:
            return
        self._last_run = self._tick
        window = self._ring[self._pos : self._pos + self.L]
        self._x_dec[: self.B + 1] = window[self.L - 1 - self.B :]
        beta, var = self.backend(window, self._x_dec)
        result = _MlResult(self._tick, self._tick + self.ml_delay, beta, var, self.bad_rows)
        self._ml_pending.append(result)

    def _current_ml(self) -> _MlResult | None:
        while self._ml_pending and self._ml_pending[0].available_tick <= self._tick:
            self._ml = self._ml_pending.popleft()
        if self._ml is not None and self._tick - self._ml.window_tick > self.F:
            return None  # stale: older than the forecast horizon
        return self._ml

    # ------------------------------------------------------------------ fusion, fallback
    def _fuse(self, comps: dict[str, float]) -> tuple[float, float]:
        values = [column_value(comps, c) for c in self.columns]
        for v in values:  # plain floats: cheaper than np.isfinite on one row
            if not math.isfinite(v):
                return math.nan, math.nan
        X = self._fusion_row  # one preallocated row: cheaper than a new array per tick
        X[0] = values
        with np.errstate(all="ignore"):
            beta, var = self.fusion.predict(X, return_var=True)
        return float(np.asarray(beta).flat[0]), float(np.asarray(var).flat[0])

    # ------------------------------------------------------------------ asynchronous bus
    def push(self, channel: str | int, value: float, t: float) -> None:
        """One channel's update with its own timestamp (any order, any rate)."""
        key = INPUT_KEYS[channel] if isinstance(channel, int) else channel
        if key not in INPUT_KEYS:
            raise DataError(f"unknown channel {channel!r}; known: {', '.join(INPUT_KEYS)}")
        ch = self._channels.setdefault(key, _Channel())
        t = float(t)
        stamps = [p[0] for p in ch.pending]
        if (ch.current is not None and t <= ch.current[0]) or not math.isfinite(t):
            dup = ch.current is not None and t == ch.current[0]
            self._push_flags |= Flag.DUPLICATE if dup else Flag.OUT_OF_ORDER
            return
        i = bisect.bisect_left(stamps, t)
        if i < len(stamps) and stamps[i] == t:
            self._push_flags |= Flag.DUPLICATE
            return
        if i < len(stamps):
            self._push_flags |= Flag.OUT_OF_ORDER  # reordered, still in time: kept
        if t <= self._last_tick_time:
            self._push_flags |= Flag.LATE
        ch.pending.insert(i, (t, float(value)))

    def tick(self, t: float) -> Estimate:
        """Sample the pushed channels at ``t`` (closest preceding update) and step."""
        t = float(t)
        x = [math.nan] * N_INPUTS
        stale = False
        for j, key in enumerate(INPUT_KEYS):
            ch = self._channels.get(key)
            if ch is None:
                continue
            while ch.pending and ch.pending[0][0] <= t:
                ch.current = ch.pending.pop(0)
            if ch.current is None:
                continue
            if t - ch.current[0] > self.faults.max_age_s:
                stale = True  # NaN: the guard substitutes it
            else:
                x[j] = ch.current[1]
        if stale:
            self._push_flags |= Flag.STALE_CHANNEL
        self._last_tick_time = max(self._last_tick_time, t)
        return self.step(x, t)

    # ------------------------------------------------------------------ whole recordings
    def run(self, inputs: np.ndarray, time: np.ndarray) -> list[Estimate]:
        """Every row of a recording, in order (a fresh sensor state is not implied)."""
        x = np.asarray(inputs, dtype=np.float64)
        return [
            self.step(row, t) for row, t in zip(x.tolist(), np.asarray(time).tolist(), strict=True)
        ]
