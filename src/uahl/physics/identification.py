"""Vehicle-parameter identification from recordings (``uahl identify``; docs/physics.md,
"Design decisions": identify from onboard data where the physics allows).

What the physics allows, in this order (each step uses the previous steps' results):

1. **Steering ratio r_s — onboard signals only.** At low lateral acceleration the road
   wheel angle is the kinematic angle plus the understeer term,
   θ_A = atan(l·ψ̇/v) + K_us·a_y (v from the wheel speeds), so
   θ_sw = r_s·atan(l·ψ̇/v) + (r_s·K_us)·a_y + θ_0  (θ_0: steering-wheel offset),
   fitted by robust (Huber) regression on quasi-steady samples (|a_y| ≤ 3 m/s²,
   v ≥ 2 m/s, |ψ̇| ≥ 2 °/s, |ψ̈| ≤ 20 °/s²). When the data cannot separate the two
   regressors (|corr| > 0.9, e.g. one constant-speed turn), K_us is taken from the given
   parameters and only r_s and θ_0 are fitted. Scaling θ_sw by k scales r_s by k.
2. **l_r — needs ground-truth β.** The steady-state single-track relation
   β = l_r·ψ̇/v − m·l_f/(l·C_r)·a_y + β_0 (kinematic β plus the rear slip angle), by Huber
   regression on quasi-steady samples, the a_y coefficient again fixed from the given
   parameters when collinear.
3. **C_f, C_r — needs β.** The linear single-track model in equation-error form: the axle
   forces follow from the two equations of motion without integrating anything,
   F_yf = (m·l_r·a_y + I_z·ψ̈)/l, F_yr = (m·l_f·a_y − I_z·ψ̈)/l, and the slip angles from
   the state, α_f = θ_A − β − l_f·ψ̇/v, α_r = −β + l_r·ψ̇/v; C = Huber slope of F_y on α
   in the linear range (|a_y| ≤ 3 m/s², |α| ≤ 4°, v ≥ 5 m/s). ψ̈ is a Savitzky-Golay
   derivative.
   Only C/m is identifiable from lateral dynamics; the stiffnesses are for the given mass.

Every step uses only samples whose four wheel speeds agree (no spin or lock; see
:func:`uahl.physics.vmm1.wheel_speeds_consistent`). Confidence intervals: moving-block
bootstrap (2 s blocks, which keeps the residuals' autocorrelation inside a block) of the
whole regression, percentile intervals.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from scipy.signal import savgol_filter

from uahl.config import Config, Constraints, Interval, positive
from uahl.data.recording import Recording
from uahl.errors import DataError
from uahl.physics.params import VehicleParams
from uahl.physics.vmm1 import (
    ackermann_angle,
    rear_axle_speed,
    vehicle_speed,
    wheel_speeds_consistent,
)
from uahl.signals import DEG, I_LAT_ACC, I_STEERING, I_YAW_RATE, SAMPLE_RATE_HZ


@dataclass(frozen=True)
class IdentificationConfig(Config):
    """Sample selection and bootstrap settings (SI)."""

    min_speed: float = 2.0
    max_lat_acc: float = 3.0
    min_yaw_rate: float = 2.0 * DEG
    max_yaw_accel: float = 20.0 * DEG
    stiffness_min_speed: float = 5.0
    max_slip_angle: float = 4.0 * DEG
    """Linear tyre range for the stiffness fit; larger |α| are leverage points."""
    collinear_corr: float = 0.9
    block_s: float = 2.0
    n_boot: int = 100
    ci: float = 0.95
    max_samples: int = 20_000
    """Longer selections are thinned evenly (keeps the fit and bootstrap to seconds)."""
    min_samples: int = 50
    max_relative_ci: float = 0.25
    """Identified stiffnesses replace the given ones only if their CI is this narrow."""
    seed: int = 0

    _constraints: ClassVar[Constraints] = {
        **{
            name: [positive()]
            for name in (
                "min_speed",
                "max_lat_acc",
                "min_yaw_rate",
                "max_yaw_accel",
                "stiffness_min_speed",
                "max_slip_angle",
                "block_s",
                "max_relative_ci",
            )
        },  # fmt: skip
        "collinear_corr": [Interval(float, 0, 1, closed="neither")],
        "ci": [Interval(float, 0, 1, closed="neither")],
        "n_boot": [Interval(int, 10, None)],
        "min_samples": [Interval(int, 10, None)],
        "max_samples": [Interval(int, 10, None)],
        "seed": [Interval(int, 0, None)],
    }


@dataclass(frozen=True)
class Estimate:
    """One identified quantity with its bootstrap confidence interval."""

    name: str
    value: float
    low: float
    high: float
    unit: str
    n_samples: int
    method: str

    def __post_init__(self) -> None:
        for name in ("value", "low", "high"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "n_samples", int(self.n_samples))


@dataclass
class IdentificationResult:
    params: VehicleParams
    """The input parameters with the identified ones replaced."""
    estimates: dict[str, Estimate] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    vehicle: str = "given parameters"
    """The car the given parameters describe (a preset, a file)."""
    provenance: dict[str, str] = field(default_factory=dict)
    """Every VehicleParams field → ``data`` (identified here), ``vehicle`` (as given) or
    ``prior`` (the generic prior of :mod:`uahl.physics.vehicle_prior`)."""

    def report(self) -> str:
        """A plain-text table (file units: deg, m, N/rad), then the parameters used and
        which of them the data determined, the vehicle gave or the prior supplied."""
        lines = [f"{'parameter':<28} {'estimate':>12} {'CI low':>12} {'CI high':>12}  unit   n"]
        for e in self.estimates.values():
            lines.append(
                f"{e.name:<28} {e.value:>12.5g} {e.low:>12.5g} {e.high:>12.5g}  "
                f"{e.unit:<6} {e.n_samples}"
            )
        return "\n".join(lines + [f"note: {n}" for n in self.notes] + self.used_lines())

    def used_lines(self) -> list[str]:
        """The parameters used (SI; the offset in deg), grouped by where they came from."""
        values = self.params.to_dict()
        values["steering_offset"] = values["steering_offset"] / DEG
        groups = (("data", "determined by the data"), ("vehicle", f"from {self.vehicle}"),
                  ("prior", "supplied by the generic prior"))  # fmt: skip
        out = [f"parameters used ({self.vehicle}; SI, steering_offset in deg):"]
        for key, title in groups:
            names = [k for k, v in self.provenance.items() if v == key]
            if names:
                out.append(f"  {title}: " + ", ".join(f"{k} {values[k]:.5g}" for k in names))
        return out


# ------------------------------------------------------------------------------ helpers
def _huber(design: np.ndarray, y: np.ndarray, *, max_iter: int = 100,
           start: np.ndarray | None = None) -> np.ndarray:
    """Huber regression coefficients [slopes..., intercept] by IRLS.

    Hand-written because it runs hundreds of times inside the bootstrap: this 2-3
    parameter IRLS is about 10× faster than scipy's ``least_squares(loss="huber")`` or
    sklearn's ``HuberRegressor`` (generic optimisers) and reaches the same minimum (the
    Huber loss is convex). The scale σ = 1.4826·MAD of the current residuals is updated
    every iteration (threshold 1.345σ), so the fit is scale-equivariant: y·k gives
    coefficients·k. ``start`` (the full sample's coefficients, for a bootstrap draw)
    replaces the least-squares start: the same fixed point in fewer iterations.
    """
    a = np.column_stack([design, np.ones(len(y))])
    coef = _weighted_lstsq(a, y, None) if start is None else np.asarray(start, float)
    for _ in range(max_iter):
        resid = y - a @ coef
        sigma = 1.4826 * np.median(np.abs(resid - np.median(resid)))
        if not sigma > 0:
            return coef
        w = np.minimum(1.0, 1.345 * sigma / np.maximum(np.abs(resid), 1e-300))
        new = _weighted_lstsq(a, y, w)
        done = np.all(np.abs(new - coef) <= 1e-11 * (np.abs(coef) + 1e-9 * sigma))
        coef = new
        if done:
            break
    return coef


def _weighted_lstsq(a: np.ndarray, y: np.ndarray, w: np.ndarray | None) -> np.ndarray:
    """argmin Σ w·(y − a·c)² by the normal equations (a has 2-3 columns, so the k×k solve
    costs nothing next to an SVD of the n×k matrix); lstsq if they are singular."""
    aw = a if w is None else a * w[:, None]
    try:
        return np.linalg.solve(aw.T @ a, aw.T @ y)
    except np.linalg.LinAlgError:
        root = np.ones(len(y)) if w is None else np.sqrt(w)
        return np.linalg.lstsq(a * root[:, None], y * root, rcond=None)[0]


def _thin(idx: np.ndarray, max_samples: int) -> np.ndarray:
    if idx.size <= max_samples:
        return idx
    return idx[np.linspace(0, idx.size - 1, max_samples).round().astype(np.int64)]


def _block_bootstrap(
    design: np.ndarray, y: np.ndarray, cfg: IdentificationConfig, transform
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point estimate and percentile CI of ``transform(coefficients)`` (moving blocks)."""
    coef = _huber(design, y)
    point = np.asarray(transform(coef), dtype=np.float64)
    n = y.size
    block = max(1, min(n // 5, int(round(cfg.block_s * SAMPLE_RATE_HZ))))
    n_blocks = math.ceil(n / block)
    rng = np.random.default_rng(cfg.seed)
    draws = np.empty((cfg.n_boot, point.size))
    for b in range(cfg.n_boot):
        starts = rng.integers(0, n - block + 1, size=n_blocks)
        idx = (starts[:, None] + np.arange(block)[None, :]).ravel()[:n]
        draws[b] = transform(_huber(design[idx], y[idx], start=coef))
    alpha = (1.0 - cfg.ci) / 2.0
    low, high = np.quantile(draws, [alpha, 1.0 - alpha], axis=0)
    return point, low, high


def _yaw_accel(recordings: Sequence[Recording]) -> np.ndarray:
    parts = []
    for rec in recordings:
        yaw = rec.inputs[:, I_YAW_RATE]
        dt = 1.0 / (rec.measured_rate or SAMPLE_RATE_HZ)
        if len(rec) >= 11:
            parts.append(savgol_filter(yaw, 11, 2, deriv=1, delta=dt))
        else:
            parts.append(np.gradient(yaw, dt) if len(rec) > 1 else np.zeros(len(rec)))
    return np.concatenate(parts)


# ---------------------------------------------------------------------------- the steps
def _quasi_steady_cornering(
    inputs: np.ndarray, v: np.ndarray, yaw_accel: np.ndarray, cfg: IdentificationConfig
) -> np.ndarray:
    """Indices of quasi-steady cornering samples (steps 1 and 2 use the same selection)."""
    return np.flatnonzero(
        wheel_speeds_consistent(inputs)
        & (v >= cfg.min_speed)
        & (np.abs(inputs[:, I_LAT_ACC]) <= cfg.max_lat_acc)
        & (np.abs(inputs[:, I_YAW_RATE]) >= cfg.min_yaw_rate)
        & (np.abs(yaw_accel) <= cfg.max_yaw_accel)
    )


def identify_steering_ratio(
    inputs: np.ndarray, yaw_accel: np.ndarray, params: VehicleParams, cfg: IdentificationConfig
) -> tuple[dict[str, Estimate], list[str]]:
    """Step 1 (onboard only): r_s, and K_us and the steering offset where separable."""
    v = rear_axle_speed(inputs)  # v_x, see rear_axle_speed
    yaw, ay, sw = inputs[:, I_YAW_RATE], inputs[:, I_LAT_ACC], inputs[:, I_STEERING]
    sel = _quasi_steady_cornering(inputs, v, yaw_accel, cfg)
    if sel.size < cfg.min_samples:
        raise DataError(
            f"steering ratio: only {sel.size} quasi-steady cornering samples "
            f"(v ≥ {cfg.min_speed} m/s, |a_y| ≤ {cfg.max_lat_acc} m/s², "
            f"|ψ̇| ≥ {cfg.min_yaw_rate / DEG:.1f} °/s); need {cfg.min_samples}",
            column="steering_wheel_angle",
        )
    sel = _thin(sel, cfg.max_samples)
    kin = np.arctan(params.wheelbase * yaw[sel] / v[sel])
    notes = []
    corr = abs(np.corrcoef(kin, ay[sel])[0, 1]) if np.std(ay[sel]) > 0 else 1.0
    if corr <= cfg.collinear_corr:
        design = np.column_stack([kin, ay[sel]])
        point, low, high = _block_bootstrap(
            design, sw[sel], cfg, lambda c: (c[0], c[1] / c[0], c[2])
        )
        k_label = "fitted"
    else:
        k_us = params.understeer_gradient()
        notes.append(
            f"steering ratio: atan(l·ψ̇/v) and a_y are collinear here (|corr| = {corr:.2f}); "
            f"understeer gradient fixed at the given parameters' {k_us / DEG:.3f} °/(m/s²)"
        )
        design = (kin + k_us * ay[sel])[:, None]
        point, low, high = _block_bootstrap(design, sw[sel], cfg, lambda c: (c[0], k_us, c[1]))
        k_label = "fixed"
    method = "Huber θ_sw ~ atan(lψ̇/v) + a_y, block bootstrap"
    est = {
        "steering_ratio": Estimate(
            "steering_ratio", point[0], low[0], high[0], "-", sel.size, method
        ),
        "steering_offset_deg": Estimate(
            "steering_offset_deg", point[2] / DEG, low[2] / DEG, high[2] / DEG, "deg",
            sel.size, method,
        ),
    }  # fmt: skip
    if k_label == "fitted":
        est["understeer_gradient_deg"] = Estimate(
            "understeer_gradient_deg", point[1] / DEG, low[1] / DEG, high[1] / DEG,
            "deg/(m/s2)", sel.size, method,
        )  # fmt: skip
    return est, notes


def identify_lr(
    inputs: np.ndarray,
    beta: np.ndarray,
    yaw_accel: np.ndarray,
    params: VehicleParams,
    cfg: IdentificationConfig,
) -> tuple[dict[str, Estimate], list[str]]:
    """Step 2 (needs β): l_r from the steady-state relation β = l_r ψ̇/v − c a_y + β_0."""
    v = rear_axle_speed(inputs)  # v_x, see rear_axle_speed
    yaw, ay = inputs[:, I_YAW_RATE], inputs[:, I_LAT_ACC]
    sel = _quasi_steady_cornering(inputs, v, yaw_accel, cfg)
    if sel.size < cfg.min_samples:
        raise DataError(f"l_r: only {sel.size} quasi-steady cornering samples", column="sideslip")
    sel = _thin(sel, cfg.max_samples)
    w = yaw[sel] / v[sel]
    notes = []
    corr = abs(np.corrcoef(w, ay[sel])[0, 1]) if np.std(ay[sel]) > 0 else 1.0
    if corr <= cfg.collinear_corr:
        point, low, high = _block_bootstrap(
            np.column_stack([w, ay[sel]]), beta[sel], cfg, lambda c: (c[0], -c[1])
        )
    else:
        c_fixed = params.mass * params.lf / (params.wheelbase * params.cornering_stiffness_rear)
        notes.append(
            f"l_r: ψ̇/v and a_y are collinear here (|corr| = {corr:.2f}); rear slip term "
            "fixed at the given parameters"
        )
        point, low, high = _block_bootstrap(
            w[:, None], beta[sel] + c_fixed * ay[sel], cfg, lambda c: (c[0], c_fixed)
        )
    method = "Huber β ~ ψ̇/v + a_y (steady state), block bootstrap"
    return {"lr": Estimate("lr", point[0], low[0], high[0], "m", sel.size, method)}, notes


def identify_cornering_stiffness(
    inputs: np.ndarray,
    beta: np.ndarray,
    yaw_accel: np.ndarray,
    params: VehicleParams,
    cfg: IdentificationConfig,
) -> dict[str, Estimate]:
    """Step 3 (needs β): C_f, C_r from axle forces vs slip angles (single-track model)."""
    v = vehicle_speed(inputs)
    yaw, ay = inputs[:, I_YAW_RATE], inputs[:, I_LAT_ACC]
    m, iz, l, lf, lr = params.mass, params.yaw_inertia, params.wheelbase, params.lf, params.lr
    fast = np.maximum(v, cfg.stiffness_min_speed)
    alpha_f = ackermann_angle(inputs[:, I_STEERING], params) - beta - lf * yaw / fast
    alpha_r = -beta + lr * yaw / fast
    sel = np.flatnonzero(
        wheel_speeds_consistent(inputs)
        & (v >= cfg.stiffness_min_speed)
        & (np.abs(ay) <= cfg.max_lat_acc)
        & (np.abs(alpha_f) <= cfg.max_slip_angle)
        & (np.abs(alpha_r) <= cfg.max_slip_angle)
    )
    if sel.size < cfg.min_samples:
        raise DataError(
            f"cornering stiffness: only {sel.size} samples at v ≥ {cfg.stiffness_min_speed} m/s",
            column="sideslip",
        )
    sel = _thin(sel, cfg.max_samples)
    alpha_f, alpha_r = alpha_f[sel], alpha_r[sel]
    fy_f = (m * lr * ay[sel] + iz * yaw_accel[sel]) / l
    fy_r = (m * lf * ay[sel] - iz * yaw_accel[sel]) / l
    out = {}
    for name, alpha, force in (
        ("cornering_stiffness_front", alpha_f, fy_f),
        ("cornering_stiffness_rear", alpha_r, fy_r),
    ):
        point, low, high = _block_bootstrap(alpha[:, None], force, cfg, lambda c: (c[0],))
        out[name] = Estimate(
            name, point[0], low[0], high[0], "N/rad", sel.size,
            "Huber F_y ~ α (single-track equation error), block bootstrap",
        )  # fmt: skip
    return out


def _provenance(result: IdentificationResult, prior_fields: Sequence[str]) -> dict[str, str]:
    """Where each parameter came from (the stiffnesses count as data only where their
    estimates replaced the given ones)."""
    data = {"steering_ratio", "steering_offset", *result.estimates}
    stiff = result.estimates.get("cornering_stiffness_rear")
    if stiff is None or result.params.cornering_stiffness_rear != stiff.value:
        data -= {"cornering_stiffness_front", "cornering_stiffness_rear"}
    return {f: "data" if f in data else "prior" if f in prior_fields else "vehicle"
            for f in result.params.to_dict()}


def identify(
    recordings: Sequence[Recording],
    params: VehicleParams | None = None,
    config: IdentificationConfig | None = None,
    *,
    vehicle: str = "given parameters",
    prior_fields: Sequence[str] = (),
) -> IdentificationResult:
    """Identify r_s (onboard only) and, when every recording has β, l_r, C_f and C_r.

    ``params`` must be the car's: r_s is identified relative to its wheelbase (only
    r_s / l is observable onboard). ``vehicle`` names the car in the report,
    ``prior_fields`` the fields that came from the generic prior (reported as such)."""
    params = params if params is not None else VehicleParams()
    cfg = config if config is not None else IdentificationConfig()
    recordings = list(recordings)
    if not recordings:
        raise DataError("no recordings to identify parameters from")
    inputs = np.concatenate([r.inputs for r in recordings])
    yaw_accel = _yaw_accel(recordings)
    result = IdentificationResult(params=params, vehicle=vehicle)
    est, notes = identify_steering_ratio(inputs, yaw_accel, params, cfg)
    result.estimates.update(est)
    result.notes += notes
    current = params.with_(
        steering_ratio=float(est["steering_ratio"].value),
        steering_offset=float(est["steering_offset_deg"].value * DEG),
    )
    if all(r.has_target for r in recordings):
        beta = np.concatenate([r.target for r in recordings])
        est, notes = identify_lr(inputs, beta, yaw_accel, current, cfg)
        result.estimates.update(est)
        result.notes += notes
        lr = float(est["lr"].value)
        if not 0.0 < lr < params.wheelbase:
            raise DataError(f"identified l_r = {lr:.3f} m is outside (0, l = "
                            f"{params.wheelbase:.3f} m); check β's sign/unit and the car's "
                            "wheelbase (--vehicle)")
        current = current.with_(lr=lr)
        try:
            est = identify_cornering_stiffness(inputs, beta, yaw_accel, current, cfg)
        except DataError as exc:
            result.notes.append(f"cornering stiffnesses not identified: {exc}")
        else:
            result.estimates.update(est)
            vague = [
                e.name
                for e in est.values()
                if not (e.low > 0 and (e.high - e.low) <= cfg.max_relative_ci * e.value)
            ]
            if vague:
                result.notes.append(
                    f"{', '.join(vague)}: confidence interval wider than "
                    f"{cfg.max_relative_ci:.0%} of the estimate or not positive (too little "
                    "excitation at speed); kept the given cornering stiffnesses"
                )
            else:
                current = current.with_(**{k: float(e.value) for k, e in est.items()})
    else:
        result.notes.append("no ground-truth β in every recording: l_r, C_f, C_r not identified")
    result.params = current
    result.provenance = _provenance(result, prior_fields)
    return result
