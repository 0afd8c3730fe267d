"""Online adaptation: slow estimators of the steering offset, the steering ratio and a
cornering-stiffness factor from onboard driving data, for the streaming sensor's VMM-2.

Production parameter learners (steering-angle offset learning of ESC units, tyre
stiffness adaptation) share one pattern, used here for each of the three parameters:
a measurement of the parameter from one sample, taken only where it is observable (a
*gate* on speed, steering, lateral and longitudinal acceleration, yaw acceleration,
brake), a first-order average over the gated samples (time constant ``*_tau`` of gated
driving), a limit on how fast the estimate may move (``*_rate``), hard bounds around the
prior, and flags: ``learned`` once ``min_evidence_s`` of gated driving went in, ``valid``
while the estimate is finite and inside its bounds (an estimate that is not is put back
to the prior and counted in ``resets``).

All three come from the steady-state single-track relation (docs/physics.md)

    θ_sw = θ_0 + r_s · atan(l ψ̇ / v) + (r_s K_us) · a_y,   K_us = K_us,prior / c

(c scales both axles' cornering stiffness, so the understeer gradient scales by 1/c),
linear in (θ_0, r_s, r_s K_us): one recursive least-squares fit with exponential
forgetting (time constant ``forget_tau`` of gated driving) started at the prior with the
prior's covariance (``prior_sd_*``), which it never exceeds, so a direction the driving
does not excite stays at the prior instead of winding up; innovations beyond
``huber_k`` standard deviations are clipped (one odd sample moves nothing far). The
samples are quasi-steady (|ψ̈|, |a_x|, brake small; v ≥ 2 m/s, |a_y| ≤ 4.5 m/s², the
linear tyre range), and each parameter's *gate* says where it is observable and counts
its evidence:

* **steering offset θ_0**: straight driving (v ≥ 5 m/s, |ψ̇| ≤ 2 °/s, |a_y| ≤ 0.7 m/s²);
* **steering ratio r_s**: slow steady turns (3–15 m/s, |a_y| ≤ 2 m/s², ≥ 20° of steering
  wheel), where the kinematic term dominates;
* **cornering-stiffness factor c = K_us,prior / K̂_us**: steady turns at speed
  (v ≥ 8 m/s, 1.5 ≤ |a_y| ≤ 4.5 m/s²), where the understeer angle shows. Not observable
  on a car whose prior is neutral (|K_us,prior| tiny): c then stays 1.

What VMM-2 gets follows the fit at most ``*_rate`` per second and inside the bounds.

Samples that are not finite, whose four wheel speeds disagree (spin, lock), that are
beyond the plausible ranges, that the input guard repaired, or that are taken while
standing or reversing never enter any estimator. The state is JSON
(:meth:`OnlineAdaptation.to_dict`), kept per vehicle with the sensor bundle
(``adaptation/VEHICLE.json``, :mod:`uahl.sensor.bundle`).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from uahl.atomic import write_text_atomic
from uahl.config import Config, Constraints, Interval, positive
from uahl.errors import ConfigError
from uahl.physics.params import VehicleParams
from uahl.physics.vmm2.stream import Vmm2Stream
from uahl.signals import (
    DEG,
    I_BRAKE,
    I_LAT_ACC,
    I_STEERING,
    I_WHEEL_FL,
    I_WHEEL_FR,
    I_WHEEL_RL,
    I_WHEEL_RR,
    I_YAW_RATE,
    SAMPLE_RATE_HZ,
)

FORMAT = "uahl-adaptation/1"
ESTIMATORS = ("steering_offset", "steering_ratio", "stiffness_factor")


@dataclass(frozen=True)
class AdaptationConfig(Config):
    """Gates, forgetting, rate limits and bounds of the three estimators (SI)."""

    dt: float = 1.0 / SAMPLE_RATE_HZ
    # --- every sample that enters the fit
    min_speed: float = 2.0
    max_lat_acc: float = 4.5
    max_wheel_spread: float = 0.08
    """Largest (max − min)/v of the four wheel speeds (no spin, no lock)."""
    max_long_acc: float = 1.5
    """|a_x| (from the wheel speeds, low-passed), m/s²."""
    max_yaw_acc: float = 15.0 * DEG
    """|ψ̈| (low-passed), rad/s²: quasi-steady only."""
    max_brake: float = 5.0
    """bar."""
    derivative_tau: float = 0.2
    """s, the low-pass of a_x and ψ̈."""
    min_turn_yaw_rate: float = 2.0 * DEG
    """A turn sample needs this |ψ̇| (below it, only straight driving enters)."""
    forget_tau: float = 600.0
    """s of gated driving: the fit's memory."""
    measurement_sd: float = 20.0 * DEG
    """σ of θ_sw about the steady-state relation per sample, rad: ≈ 3° of driver wander
    and transients, × √50 because these errors stay correlated for about a second (50
    samples), so that the prior weighs as much as a second of driving, not one sample."""
    huber_k: float = 3.0
    prior_sd_offset: float = 5.0 * DEG
    prior_sd_ratio: float = 0.1
    """Relative to the prior ratio."""
    prior_sd_stiffness: float = 0.5
    """Relative to the prior r_s K_us."""
    # --- the gates (evidence per parameter)
    offset_min_speed: float = 5.0
    offset_max_yaw_rate: float = 2.0 * DEG
    offset_max_lat_acc: float = 0.7
    ratio_speed: tuple[float, float] = (3.0, 15.0)
    ratio_min_steer: float = 20.0 * DEG
    ratio_max_lat_acc: float = 2.0
    stiffness_min_speed: float = 8.0
    stiffness_lat_acc: tuple[float, float] = (1.5, 4.5)
    # --- rate limits (per second of driving) and bounds around the prior
    offset_rate: float = 0.2 * DEG
    offset_bound: float = 15.0 * DEG
    """± around the prior's offset, rad at the steering wheel."""
    ratio_rate: float = 0.005
    """Relative change per second."""
    ratio_bound: float = 0.2
    """± relative to the prior's ratio."""
    stiffness_rate: float = 0.02
    """Change of the factor c per second."""
    stiffness_bounds: tuple[float, float] = (0.5, 2.0)
    min_understeer: float = 2e-4
    """|K_us,prior| below this (rad/(m/s²)): c is not observable and stays 1."""
    min_evidence_s: float = 10.0
    """s of a parameter's gated driving before it counts as learned."""
    update_every: int = 50
    """Ticks between two hand-overs of the estimates to VMM-2 (1 s)."""

    _constraints: ClassVar[Constraints] = {
        **{name: [positive()] for name in (
            "dt", "min_speed", "max_lat_acc", "max_wheel_spread", "max_long_acc",
            "max_yaw_acc", "max_brake", "derivative_tau", "min_turn_yaw_rate", "forget_tau",
            "measurement_sd", "huber_k", "prior_sd_offset", "prior_sd_ratio",
            "prior_sd_stiffness", "offset_min_speed", "offset_max_yaw_rate",
            "offset_max_lat_acc", "ratio_min_steer", "ratio_max_lat_acc",
            "stiffness_min_speed", "offset_rate", "offset_bound", "ratio_rate", "ratio_bound",
            "stiffness_rate", "min_understeer", "min_evidence_s")},
        "update_every": [Interval(int, 1, None)],
    }  # fmt: skip

    def _check(self) -> None:
        lo, hi = self.stiffness_bounds
        if not 0 < lo < 1 < hi:
            raise ConfigError(f"AdaptationConfig.stiffness_bounds must hold 1: {lo}, {hi}")
        if not 0 < self.ratio_speed[0] < self.ratio_speed[1]:
            raise ConfigError("AdaptationConfig.ratio_speed needs 0 < low < high")
        if not 0 < self.stiffness_lat_acc[0] < self.stiffness_lat_acc[1]:
            raise ConfigError("AdaptationConfig.stiffness_lat_acc needs 0 < low < high")


@dataclass
class SlowEstimator:
    """One parameter handed to VMM-2: follows its fit rate-limited, inside its bounds."""

    value: float
    prior: float
    low: float
    high: float
    rate: float
    """Largest change per second."""
    evidence_s: float = 0.0
    """Seconds of driving inside this parameter's gate."""
    resets: int = 0

    def follow(self, target: float, dt: float) -> None:
        if not math.isfinite(target):
            self.value, self.resets = self.prior, self.resets + 1
            return
        limit = self.rate * dt
        new = self.value + min(max(target - self.value, -limit), limit)
        self.value = min(max(new, self.low), self.high)

    @property
    def valid(self) -> bool:
        return math.isfinite(self.value) and self.low <= self.value <= self.high

    def to_dict(self) -> dict[str, float]:
        return {"value": self.value, "prior": self.prior, "low": self.low, "high": self.high,
                "evidence_s": self.evidence_s, "resets": self.resets}  # fmt: skip


@dataclass
class OnlineAdaptation:
    """The three estimators of one car around its prior parameters (module docstring)."""

    prior: VehicleParams
    config: AdaptationConfig = field(default_factory=AdaptationConfig)

    def __post_init__(self) -> None:
        p, c = self.prior, self.config
        r = p.steering_ratio
        self.k_prior = p.understeer_gradient()
        self.stiffness_observable = abs(self.k_prior) >= c.min_understeer
        self.offset = SlowEstimator(p.steering_offset, p.steering_offset,
                                    p.steering_offset - c.offset_bound,
                                    p.steering_offset + c.offset_bound, c.offset_rate)
        self.ratio = SlowEstimator(r, r, r * (1 - c.ratio_bound), r * (1 + c.ratio_bound),
                                   c.ratio_rate * r)
        lo, hi = c.stiffness_bounds
        self.stiffness = SlowEstimator(1.0, 1.0, lo, hi, c.stiffness_rate)  # fmt: skip
        # The fit: θ = (θ_0, r_s, r_s K_us), its covariance P ≤ P0 (the prior's).
        self.theta = np.array([p.steering_offset, r, r * self.k_prior])
        sd_k = c.prior_sd_stiffness * max(abs(r * self.k_prior), r * c.min_understeer)
        self.p0 = np.array([c.prior_sd_offset, c.prior_sd_ratio * r, sd_k]) ** 2
        self.cov = np.diag(self.p0)
        self._v_prev = math.nan
        self._yaw_prev = math.nan
        self.long_acc = 0.0
        self.yaw_acc = 0.0
        self.ticks = 0

    # ------------------------------------------------------------------ estimates
    @property
    def stiffness_factor(self) -> float:
        return self.stiffness.value

    @property
    def estimators(self) -> dict[str, SlowEstimator]:
        return {"steering_offset": self.offset, "steering_ratio": self.ratio,
                "stiffness_factor": self.stiffness}  # fmt: skip

    def learned(self) -> dict[str, bool]:
        need = self.config.min_evidence_s
        out = {k: e.evidence_s >= need for k, e in self.estimators.items()}
        out["stiffness_factor"] &= self.stiffness_observable
        return out

    def valid(self) -> dict[str, bool]:
        return {k: e.valid for k, e in self.estimators.items()}

    def params(self) -> VehicleParams:
        """The prior with the adapted offset, ratio and both stiffnesses × c."""
        p, c = self.prior, self.stiffness_factor
        return p.with_(steering_offset=self.offset.value, steering_ratio=self.ratio.value,
                       cornering_stiffness_front=p.cornering_stiffness_front * c,
                       cornering_stiffness_rear=p.cornering_stiffness_rear * c)  # fmt: skip

    # ------------------------------------------------------------------ one sample
    def _derivatives(self, v: float, yaw: float) -> None:
        dt, tau = self.config.dt, self.config.derivative_tau
        a = dt / (tau + dt)
        if math.isfinite(self._v_prev):
            self.long_acc += a * ((v - self._v_prev) / dt - self.long_acc)
            self.yaw_acc += a * ((yaw - self._yaw_prev) / dt - self.yaw_acc)
        self._v_prev, self._yaw_prev = v, yaw

    def _quasi_steady(self, x, v: float) -> bool:
        c = self.config
        wheels = [x[i] for i in (I_WHEEL_FL, I_WHEEL_FR, I_WHEEL_RL, I_WHEEL_RR)]
        return (
            v >= c.min_speed
            and (max(wheels) - min(wheels)) <= c.max_wheel_spread * v
            and abs(self.long_acc) <= c.max_long_acc
            and abs(self.yaw_acc) <= c.max_yaw_acc
            and abs(x[I_BRAKE]) <= c.max_brake
            and abs(x[I_YAW_RATE]) <= 100 * DEG
            and abs(x[I_LAT_ACC]) <= c.max_lat_acc
            and abs(x[I_STEERING]) <= 900 * DEG
        )

    def _gates(self, v: float, yaw: float, ay: float, steer: float) -> tuple[bool, bool, bool]:
        c = self.config
        straight = (v >= c.offset_min_speed and abs(yaw) <= c.offset_max_yaw_rate
                    and abs(ay) <= c.offset_max_lat_acc)  # fmt: skip
        slow_turn = (c.ratio_speed[0] <= v <= c.ratio_speed[1]
                     and abs(steer) >= c.ratio_min_steer and abs(ay) <= c.ratio_max_lat_acc
                     and abs(yaw) >= c.min_turn_yaw_rate)  # fmt: skip
        at_speed = (self.stiffness_observable and v >= c.stiffness_min_speed
                    and c.stiffness_lat_acc[0] <= abs(ay) <= c.stiffness_lat_acc[1]
                    and abs(yaw) >= c.min_turn_yaw_rate)  # fmt: skip
        return straight, slow_turn, at_speed

    def _fit(self, h: np.ndarray, y: float) -> None:
        """One robust RLS step with forgetting, the covariance capped at the prior's."""
        c = self.config
        ph = self.cov @ h
        s = float(h @ ph) + c.measurement_sd**2
        e = y - float(h @ self.theta)
        limit = c.huber_k * math.sqrt(s)
        e = min(max(e, -limit), limit)
        gain = ph / s
        self.theta = self.theta + gain * e
        lam = 1.0 - c.dt / c.forget_tau
        cov = (self.cov - np.outer(gain, ph)) / lam
        scale = np.sqrt(np.minimum(1.0, self.p0 / np.maximum(np.diag(cov), 1e-300)))
        self.cov = cov * np.outer(scale, scale)

    def _follow(self) -> None:
        """Hand the fit to the three estimators (rate limits, bounds)."""
        dt = self.config.dt
        offset, ratio, rk = (float(v) for v in self.theta)
        self.offset.follow(offset, dt)
        self.ratio.follow(ratio, dt)
        if self.stiffness_observable and ratio > 0:
            k_us = rk / ratio
            self.stiffness.follow(self.k_prior / k_us if k_us * self.k_prior > 0 else
                                  self.stiffness.high, dt)  # fmt: skip

    def update(self, x, *, bad: bool = False) -> bool:
        """One 50 Hz row (9 SI values); ``bad``: the input guard repaired it (skipped).
        True when the estimates are due to be handed to VMM-2 (every ``update_every``)."""
        self.ticks += 1
        due = self.ticks % self.config.update_every == 0
        if bad or not all(math.isfinite(float(v)) for v in x):
            self._v_prev = math.nan  # a gap: no derivative across it
            return due
        v = 0.25 * (x[I_WHEEL_FL] + x[I_WHEEL_FR] + x[I_WHEEL_RL] + x[I_WHEEL_RR])
        yaw, ay, sw = x[I_YAW_RATE], x[I_LAT_ACC], x[I_STEERING]
        self._derivatives(v, yaw)
        if not self._quasi_steady(x, v):
            return due
        straight, slow_turn, at_speed = self._gates(v, yaw, ay, sw - self.offset.value)
        if not (straight or abs(yaw) >= self.config.min_turn_yaw_rate):
            return due  # neither straight nor turning: a slow drift of the heading
        dt = self.config.dt
        # Each direction of the fit learns only inside its gate; outside, its term is
        # taken at the current estimate (at speed, atan(lψ̇/v) and a_y are collinear, so
        # the ratio learns in slow turns and r_s K_us in turns at speed).
        regressor = np.array([1.0, math.atan(self.prior.wheelbase * yaw / v), ay])
        turning = abs(yaw) >= self.config.min_turn_yaw_rate
        use = np.array([True, turning and abs(ay) <= self.config.ratio_max_lat_acc,
                        at_speed])  # fmt: skip
        known = float(regressor[~use] @ self.theta[~use])
        self._fit(np.where(use, regressor, 0.0), sw - known)
        for gate, est in ((straight, self.offset), (slow_turn, self.ratio),
                          (at_speed, self.stiffness)):  # fmt: skip
            if gate:
                est.evidence_s += dt
        self._follow()
        if not all(math.isfinite(t) for t in self.theta):  # never: the fit restarts
            self.theta = np.array([e.prior for e in (self.offset, self.ratio)]
                                  + [self.prior.steering_ratio * self.k_prior])
            self.cov = np.diag(self.p0)
        return due

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "prior": self.prior.to_dict(),
            "config": self.config.to_dict(),
            "estimators": {k: e.to_dict() for k, e in self.estimators.items()},
            "fit": {"theta": self.theta.tolist(), "covariance": self.cov.tolist(),
                    "order": "steering_offset rad, steering_ratio, steering_ratio * K_us"},
            "learned": self.learned(),
            "valid": self.valid(),
            "params": self.params().to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "<adaptation>") -> OnlineAdaptation:
        """Restore a saved state (the fit, the estimates and their evidence)."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ConfigError(f"{source}: not an adaptation state (format "
                              f"{data.get('format') if isinstance(data, dict) else None!r})")
        prior = VehicleParams.from_dict(data["prior"], source=source)
        config = AdaptationConfig.from_dict(_tuples(data.get("config", {})), source=source)
        out = cls(prior, config)
        for key, est in out.estimators.items():
            saved = data.get("estimators", {}).get(key, {})
            value = saved.get("value", est.prior)
            if isinstance(value, (int, float)) and math.isfinite(value):
                est.value = min(max(float(value), est.low), est.high)
            est.evidence_s = float(saved.get("evidence_s", 0.0))
            est.resets = int(saved.get("resets", 0))
        fit = data.get("fit", {})
        theta = np.asarray(fit.get("theta", out.theta), dtype=np.float64)
        cov = np.asarray(fit.get("covariance", out.cov), dtype=np.float64)
        if theta.shape == (3,) and cov.shape == (3, 3) and np.all(np.isfinite(cov)) \
                and np.all(np.isfinite(theta)):
            out.theta, out.cov = theta, cov
        return out


def _tuples(config: dict) -> dict:
    """JSON lists back to the config's tuples."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in config.items()}


def retuned(stream: Vmm2Stream, params: VehicleParams, model) -> Vmm2Stream:
    """A VMM-2 stream on new ``params`` (``model``: the :class:`uahl.physics.vmm2.Vmm2` of
    its config and noise) carrying on from ``stream``'s state and covariance."""
    new = Vmm2Stream(params, model.config, model.noise)
    for name in ("s1", "s2", "p11", "p12", "p22", "started", "nis_mean", "delta_adaptive"):
        setattr(new, name, getattr(stream, name))
    return new



def vehicle_name(bundle) -> str:
    """The car a sensor bundle was fitted for (its manifest's ``vehicle``; older bundles:
    the default car)."""
    car = bundle.manifest.get("vehicle") or {}
    name = car.get("name") if isinstance(car, dict) else None
    return str(name) if name else "smart_fortwo"


def adaptation_for(bundle, vehicle: str | None = None,
                   config: AdaptationConfig | None = None) -> OnlineAdaptation:
    """The bundle's saved adaptation of ``vehicle`` (default: the bundle's car), or a fresh
    one around the bundle's parameters."""
    name = vehicle or vehicle_name(bundle)
    state = getattr(bundle, "adaptation", {}).get(name)
    if state is not None:
        out = OnlineAdaptation.from_dict(state, source=f"adaptation/{name}.json")
        return out if config is None else _with_config(out, config)
    return OnlineAdaptation(bundle.params, config or AdaptationConfig())


def _with_config(adaptation: OnlineAdaptation, config: AdaptationConfig) -> OnlineAdaptation:
    data = adaptation.to_dict()
    data["config"] = config.to_dict()
    return OnlineAdaptation.from_dict(data)


def save_adaptation(sensor_dir: str | os.PathLike, vehicle: str,
                    adaptation: OnlineAdaptation) -> Path:
    """Write one car's state into a sensor folder (``adaptation/VEHICLE.json``, atomic)."""
    path = Path(sensor_dir) / "adaptation" / f"{vehicle}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(adaptation.to_dict(), indent=2) + "\n")
    return path
