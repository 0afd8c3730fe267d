"""Estimating VMM-2's noise covariances R and Q from data (estimated, not hand-typed:
docs/physics.md, "Design decisions").

Procedure (:func:`fit_vmm2`):

1. **R from measurement residuals on the training scenarios.**
   Only samples with consistent wheel speeds count (no spin/lock,
   :func:`uahl.physics.vmm1.wheel_speeds_consistent`), here and in step 2.
   R_ββ = mean((β̃ − β)²), the mean squared error of the rough measurement against the
   reference β (bias included: the filter treats it as noise, so its full size counts).
   R_ψψ: from the onboard yaw rate alone — the white-noise variance of ψ̇_obd from its
   second differences, σ² = mean(Δ²ψ̇²) / 6 (a smooth signal's Δ² at 50 Hz is
   negligible; Var Δ²w = 6σ² for white w; extreme 0.5 % left out). Never from a
   simulator's true yaw rate, even when a recording carries one: the model must be the
   same whether recordings come from memory or from files (docs/physics.md).
   R is diagonal (the two sensors are separate).
2. **Q by minimising the validation error.** Q = diag(q_β, q_ψ) per step; log10 q on a
   coarse grid, then Nelder-Mead from the best grid point. Objective ``"mse"``: mean squared
   β error on the validation scenarios (needs β); ``"nll"``: the innovation negative
   log-likelihood (needs only onboard signals).
3. **Measurement variant** (``"paper"`` Eq. 6 as printed, ``"paper_fitted"`` Eq. 6 with a
   gain and offset fitted on the training split, or ``"steady_state"``): all are fitted;
   the one with the lower validation MAE of β is the default (all are reported).

P0 = R. The result is a :class:`uahl.physics.vmm2.Vmm2` whose JSON holds Q, R, P0 and this
procedure's record (objective values, sample counts).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import minimize

from uahl.data.recording import Recording, same_rate
from uahl.errors import ConfigError, DataError
from uahl.physics.params import VehicleParams
from uahl.physics.vmm1 import vehicle_speed, wheel_speeds_consistent
from uahl.physics.vmm2 import MEASUREMENTS, PreparedBatch, Vmm2, Vmm2Config, Vmm2Noise
from uahl.physics.vmm2.measurement import fit_paper_gain
from uahl.signals import DEG, I_YAW_RATE

OBJECTIVES = ("mse", "nll")


def yaw_rate_noise_variance(yaw_rates: Sequence[np.ndarray]) -> float:
    """White-noise variance of measured yaw rates from second differences.

    Var(Δ²w) = 6σ² for white noise w; a smooth signal's Δ² at 50 Hz is small, and the
    largest 0.5 % of |Δ²| (fast transients) are left out. A mean square, not a MAD: a
    quantised CAN signal has Δ² = 0 most of the time, and its quantisation noise is real.
    """
    d2 = np.concatenate([np.diff(np.asarray(y, dtype=np.float64), 2) for y in yaw_rates])
    if d2.size < 10:
        raise DataError("yaw-rate noise: need at least 12 samples", column="yaw_rate")
    a = np.abs(d2)
    kept = d2[a <= np.quantile(a, 0.995)]
    return float(max(np.mean(kept**2) / 6.0, 1e-12))


def estimate_r(model: Vmm2, train: Sequence[Recording]) -> tuple[tuple[float, float, float], dict]:
    """R = diag(R_ββ, R_ψψ) from the training recordings (procedure step 1)."""
    if not all(r.has_target for r in train):
        raise DataError("estimating R needs ground-truth β in every training recording")
    ok = [wheel_speeds_consistent(r.inputs) for r in train]
    err = np.concatenate(
        [(model.measurement(r.inputs) - r.target)[k] for r, k in zip(train, ok, strict=True)]
    )
    if err.size < 10:
        raise DataError("estimating R: fewer than 10 samples with consistent wheel speeds")
    r_bb = float(np.mean(err**2))
    r_yy = yaw_rate_noise_variance([r.inputs[:, I_YAW_RATE] for r in train])
    how = "white-noise variance from second differences of the measured yaw rate"
    r_bb = max(r_bb, 1e-12)
    r_yy = max(r_yy, 1e-12)
    info = {
        "R_beta": f"mean squared error of the {model.config.measurement} measurement vs β",
        "R_yaw_rate": how,
        "n_train_samples": int(err.size),
        "rms_beta_measurement_deg": float(np.sqrt(r_bb) / DEG),
        "sigma_yaw_rate_deg_s": float(np.sqrt(r_yy) / DEG),
    }
    return (r_bb, 0.0, r_yy), info


def _objective(
    model: Vmm2, prep: PreparedBatch, targets: list, masks: list, objective: str
) -> float:
    res = model.filter_prepared(prep, with_nll=objective == "nll")
    if objective == "nll":
        return float(np.sum(res.nll_sum) / np.sum(res.n))
    err = np.concatenate(
        [
            (res.beta[i, :n] - t)[k]
            for i, (n, t, k) in enumerate(zip(res.n, targets, masks, strict=True))
        ]
    )
    return float(np.mean(err**2))


def fit_q(
    model: Vmm2,
    val: Sequence[Recording],
    *,
    objective: str = "mse",
    grid: Sequence[float] = (-10, -9, -8, -7, -6, -5, -4),
    refine: bool = True,
    max_evals: int = 40,
) -> tuple[tuple[float, float, float], dict]:
    """Q = diag(q_β, q_ψ) minimising the validation objective (procedure step 2)."""
    if objective not in OBJECTIVES:
        raise ConfigError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    if objective == "mse" and not all(r.has_target for r in val):
        raise DataError("objective 'mse' needs ground-truth β in every validation recording")
    cache: dict[tuple[float, float], float] = {}
    prep = model.prepare(*Vmm2.pad([r.inputs for r in val]))  # Q does not change Φ, u, z
    targets = [r.target for r in val]
    masks = [wheel_speeds_consistent(r.inputs) for r in val]
    lo, hi = min(grid) - 3.0, max(grid) + 3.0

    def cost(log_q: np.ndarray) -> float:
        key = (round(float(log_q[0]), 6), round(float(log_q[1]), 6))
        if key not in cache:
            q = (10.0 ** key[0], 0.0, 10.0 ** key[1])
            cache[key] = _objective(
                model.with_(noise=model.noise.with_q(q)), prep, targets, masks, objective
            )
        return cache[key]

    points = [np.array([a, b], dtype=np.float64) for a in grid for b in grid]
    values = [cost(p) for p in points]
    best = points[int(np.argmin(values))]
    if refine:
        res = minimize(
            cost,
            best,
            method="Nelder-Mead",
            bounds=[(lo, hi), (lo, hi)],
            options={"maxfev": max_evals, "xatol": 0.02, "fatol": 0.0},
        )
        if res.fun <= min(values):
            best = res.x
    q = (float(10.0 ** best[0]), 0.0, float(10.0 ** best[1]))
    # A q within a decade of the search's lower edge means "trust the model": the filter
    # then all but ignores that measurement (gain P/R → 0); variants then give ~equal β.
    at_lower = [name for name, x in zip(("q_beta", "q_yaw_rate"), best, strict=True)
                if x <= lo + 1.0]  # fmt: skip
    info = {
        "Q": f"diag(q_beta, q_yaw_rate) minimising validation {objective} "
        "(log10 grid, then Nelder-Mead)",
        "objective": objective,
        "objective_value": cost(best),
        "n_evaluations": len(cache),
        "log10_q_bounds": [lo, hi],
        "at_lower_bound": at_lower,
    }
    return q, info


def fitting_period(recordings: Sequence[Recording]) -> float:
    """The one sample period (s) of the recordings VMM-2 is fitted on (Q is per step).

    Recordings at different rates are refused: Q fitted on a mix would be right for none.
    """
    periods = {r.name: p for r in recordings if (p := r.stored_period) is not None}
    if not periods:
        return Vmm2Config().dt
    lo, hi = min(periods.values()), max(periods.values())
    if not same_rate(hi, lo):
        slow, fast = max(periods, key=periods.get), min(periods, key=periods.get)
        raise DataError(
            f"fitting VMM-2 on recordings at different sample rates ({fast}: {1 / lo:.4g} Hz, "
            f"{slow}: {1 / hi:.4g} Hz); resample them to one rate first"
        )
    return float(np.median(list(periods.values())))


@dataclass
class Vmm2Fit:
    """The chosen model and what each measurement variant achieved on validation."""

    model: Vmm2
    variants: dict[str, Vmm2] = field(default_factory=dict)
    validation_mae_deg: dict[str, float] = field(default_factory=dict)


def fit_vmm2(
    params: VehicleParams,
    train: Sequence[Recording],
    val: Sequence[Recording],
    *,
    measurements: Sequence[str] = MEASUREMENTS,
    objective: str = "mse",
    config: Vmm2Config | None = None,
) -> Vmm2Fit:
    """Fit R (train) and Q (validation) for each measurement variant; pick by validation MAE."""
    if not train or not val:
        raise DataError("fitting VMM-2 needs training and validation recordings")
    base = config if config is not None else Vmm2Config(dt=fitting_period([*train, *val]))
    fit = Vmm2Fit(model=None)  # type: ignore[arg-type]
    for measurement in measurements:
        model = fit_variant(params, replace(base, measurement=measurement), train, val, objective)
        fit.variants[measurement] = model
        fit.validation_mae_deg[measurement] = validation_mae_deg(model, val)
    ranked = sorted(fit.variants, key=lambda k: np.nan_to_num(fit.validation_mae_deg[k], nan=1e9))
    chosen = ranked[0]
    model = fit.variants[chosen]
    procedure = dict(model.noise.procedure)
    procedure["measurement_choice"] = {
        "chosen": chosen,
        "validation_mae_deg": fit.validation_mae_deg,
        "rule": "lowest validation MAE of beta",
    }
    fit.model = model.with_(
        noise=Vmm2Noise(q=model.noise.q, r=model.noise.r, p0=model.noise.p0, procedure=procedure)
    )
    return fit


def fit_variant(
    params: VehicleParams,
    config: Vmm2Config,
    train: Sequence[Recording],
    val: Sequence[Recording],
    objective: str = "mse",
) -> Vmm2:
    """One measurement variant: (its gain and offset,) R on train, Q on validation."""
    info: dict = {}
    if config.measurement == "paper_fitted":
        if not all(r.has_target for r in train):
            raise DataError("the paper_fitted measurement needs ground-truth β in training")
        inputs = np.concatenate([r.inputs for r in train])
        use = wheel_speeds_consistent(inputs) & (vehicle_speed(inputs) >= config.v_min)
        gain, offset = fit_paper_gain(inputs, np.concatenate([r.target for r in train]), use)
        config = replace(config, measurement_gain=gain, measurement_offset=offset)
        info["measurement_fit"] = (
            f"beta ~ gain * Eq. 6 + offset, least squares on {int(use.sum())} training samples"
        )
    model = Vmm2(params, Vmm2Noise.prior(), config)
    r, r_info = estimate_r(model, train)
    model = model.with_(noise=Vmm2Noise(q=model.noise.q, r=r, p0=r))
    q, q_info = fit_q(model, val, objective=objective)
    return model.with_(noise=Vmm2Noise(q=q, r=r, p0=r, procedure={**info, **r_info, **q_info}))


def validation_mae_deg(model: Vmm2, val: Sequence[Recording]) -> float:
    """MAE of β (deg) on the validation recordings (consistent wheel speeds); NaN without β."""
    if not all(rec.has_target for rec in val):
        return float("nan")
    outs = model.run_batch([rec.inputs for rec in val])
    err = np.concatenate(
        [
            (o.beta - rec.target)[wheel_speeds_consistent(rec.inputs)]
            for o, rec in zip(outs, val, strict=True)
        ]
    )
    return float(np.mean(np.abs(err)) / DEG)
