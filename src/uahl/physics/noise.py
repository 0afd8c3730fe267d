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

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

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


def _mse(beta_sorted: np.ndarray, prep: PreparedBatch, targets: list, masks: list) -> float:
    """The ``"mse"`` objective from β in the loop's sorted (T, B) order (as :func:`_objective`)."""
    beta = beta_sorted.T if prep.identity else beta_sorted.T[np.argsort(prep.order)]
    err = np.concatenate(
        [
            (beta[i, :n] - t)[k]
            for i, (n, t, k) in enumerate(zip(prep.lens, targets, masks, strict=True))
        ]  # fmt: skip
    )
    return float(np.mean(err**2))


def _beta_for_many_q(model: Vmm2, prep: PreparedBatch, qs: np.ndarray) -> np.ndarray:
    """VMM-2's β (T, B, K) in the loop's sorted order for K process-noise pairs
    ``qs[k] = (q_β, q_ψ)`` at once (:func:`_beta_for_variants` with one variant)."""
    return _beta_for_variants([model], [prep], [qs])[0]


def _beta_for_variants(
    models: Sequence[Vmm2], preps: Sequence[PreparedBatch], qs: Sequence[np.ndarray]
) -> list[np.ndarray]:
    """β (T, B, K_v) in the loop's sorted order for each variant v (its own measurement
    z₁, R and P0, on the same Φ, u, ψ̇ and lengths) and each of its K_v process-noise pairs
    ``qs[v][k] = (q_β, q_ψ)``, in one run of the time loop of
    :func:`uahl.physics.vmm2.kernel._loop_diagonal_r` with trailing (V, K) axes.

    The shared inputs (Φ, u, ψ̇, the Φ P Φᵀ coefficients) are (k, 1, 1) views and z₁ a
    (k, V, 1) view that broadcast over the columns, so each element goes through the same
    sequence of IEEE operations as in a run of the kernel with one Q: the β equal the
    kernel's bit for bit (tested), while the per-step dispatch cost, which dominates the
    loop, is paid once for all columns.
    """
    from uahl.physics.vmm2 import filter as kf
    from uahl.physics.vmm2.kernel import _BUFFERS, _predict_into, _update_into

    prep = preps[0]
    phi, u, z2, w = prep.phi, prep.u, prep.z[1], prep.w
    n_t, n_rec = z2.shape
    n_v, n_q = len(models), max(len(q) for q in qs)
    q_all = np.empty((n_v, n_q, 2))
    for v, q in enumerate(qs):  # a variant with fewer pairs repeats its first (unused)
        q_all[v] = q[0]
        q_all[v, : len(q)] = q
    lens_sorted = prep.lens[prep.order]
    active = np.searchsorted(-lens_sorted, -np.arange(n_t), side="left")
    out = np.full((n_t, n_rec, n_v, n_q), np.nan)
    state_all = np.empty((5, n_rec, n_v, n_q))
    for v, (m, pv) in enumerate(zip(models, preps, strict=True)):
        p0 = tuple(np.full(n_rec, c) for c in m.noise.p0)
        first = kf.first(pv.z[0][0], z2[0], p0, m.noise.r)  # Q does not enter the first sample
        state_all[:, :, v, :] = np.array(first[:5])[:, :, None]
    buf_all = np.empty((len(_BUFFERS), n_rec, n_v, n_q))
    r11 = np.array([m.noise.r[0] for m in models])[:, None]
    r22 = np.array([m.noise.r[2] for m in models])[:, None]
    for name, value in (("q11", q_all[:, :, 0]), ("q12", 0.0), ("q22", q_all[:, :, 1]),
                        ("r11", r11), ("r22", r22), ("one", 1.0)):  # fmt: skip
        buf_all[_BUFFERS.index(name)] = value
    out[0] = state_all[0]
    z1 = np.stack([pv.z[0] for pv in preps], axis=2)  # (T, B, V)
    head, tail = (*phi, *u), (z2, *w[0], *w[1], *w[2])
    k_prev = -1
    for t in range(1, n_t):
        k = active[t]
        if k != k_prev:  # (re)bind the views; shrinks when recordings end
            state, buf = tuple(state_all[:, :k]), tuple(buf_all[:, :k])
            k_prev = k
        row = (*(a[t, :k, None, None] for a in head), z1[t, :k, :, None],
               *(a[t, :k, None, None] for a in tail))  # fmt: skip
        _predict_into(state, buf, row)
        _update_into(state, buf, row)
        out[t, :k] = state_all[0, :k]
    return [out[:, :, v, : len(q)] for v, q in enumerate(qs)]


def _same_dynamics(a: PreparedBatch, b: PreparedBatch) -> bool:
    """Whether two prepared batches differ in their measurement z₁ only."""
    if a is b:
        return True
    if not (np.array_equal(a.lens, b.lens) and np.array_equal(a.order, b.order)):
        return False
    pairs = zip((*a.phi, *a.u, a.z[1], *a.w[0], *a.w[1], *a.w[2]),
                (*b.phi, *b.u, b.z[1], *b.w[0], *b.w[1], *b.w[2]), strict=True)  # fmt: skip
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in pairs)


class _Lockstep:
    """The Q searches of several measurement variants (one thread each) in lockstep: a
    request for β waits until every search still running has made one, then all of them
    go through one time loop (:func:`_beta_for_variants`; the loop's cost hardly grows
    with its columns). The values are those of separate runs, bit for bit."""

    #: Requests with more points (the grid) run alone: the loop's memory grows with them.
    MAX_POINTS = 16

    def __init__(self, parties: int) -> None:
        self._cond = threading.Condition()
        self._active = parties
        self._pending: dict[int, tuple] = {}
        self._done: dict[int, object] = {}

    def beta(self, party: int, model: Vmm2, prep: PreparedBatch, qs: np.ndarray) -> np.ndarray:
        if len(qs) > self.MAX_POINTS:
            return _beta_for_many_q(model, prep, qs)
        with self._cond:
            self._pending[party] = (model, prep, qs)
            self._run_if_complete()
            while party not in self._done:
                self._cond.wait()
            result = self._done.pop(party)
        if isinstance(result, BaseException):
            raise result
        return result

    def leave(self) -> None:
        """A search has ended (or failed): the others no longer wait for it."""
        with self._cond:
            self._active -= 1
            self._run_if_complete()

    def _run_if_complete(self) -> None:
        if not self._pending or len(self._pending) < self._active:
            return
        requests, self._pending = self._pending, {}
        parties = list(requests)
        groups: list[list[int]] = []  # parties whose batches differ in z₁ only
        for party in parties:
            for group in groups:
                if _same_dynamics(requests[group[0]][1], requests[party][1]):
                    group.append(party)
                    break
            else:
                groups.append([party])
        for group in groups:
            try:
                betas = _beta_for_variants(*zip(*(requests[p] for p in group), strict=True))
            except Exception as exc:  # handed to every waiting search, raised there
                betas = [exc] * len(group)
            self._done.update(zip(group, betas, strict=True))
        self._cond.notify_all()


def _in_threads(calls: Sequence) -> list:
    """Run the zero-argument ``calls`` in one thread each; their results in order (the
    first failure, in the calls' order, is raised)."""
    results: list = [None] * len(calls)
    errors: list = [None] * len(calls)

    def run(i: int) -> None:
        try:
            results[i] = calls[i]()
        except BaseException as exc:  # re-raised below, in the caller's thread
            errors[i] = exc

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(calls))]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for exc in errors:
        if exc is not None:
            raise exc
    return results


class _MaxCalls(Exception):
    """The objective's call budget is spent (scipy's ``_MaxFuncCallError``)."""


def nelder_mead(func, x0, bounds, *, maxfev: int, xatol: float, fatol: float,
                prefetch=None) -> tuple[np.ndarray, float, int]:  # fmt: skip
    """(x, f(x), calls) of scipy's bounded Nelder-Mead (``minimize(method="Nelder-Mead",
    bounds=..., options={"maxfev", "xatol", "fatol"})``, scipy 1.11-1.17), step for step.

    Written out so that each iteration can ``prefetch`` every point it may ask for
    (reflection, expansion and both contractions; all shrink points) in one batch before
    the first is needed; the points asked, the calls counted and the result are scipy's
    (tested against it).
    """
    lo, hi = (np.asarray(b, dtype=np.float64) for b in zip(*bounds, strict=True))
    x0 = np.clip(np.asarray(x0, dtype=np.float64).flatten(), lo, hi)
    n = len(x0)
    rho, chi, psi, sigma = 1.0, 2.0, 0.5, 0.5
    sim = np.empty((n + 1, n))
    sim[0] = x0
    for k in range(n):
        y = np.array(x0, copy=True)
        y[k] = (1 + 0.05) * y[k] if y[k] != 0 else 0.00025
        sim[k + 1] = y
    sim = np.clip(np.where(sim > hi, 2 * hi - sim, sim), lo, hi)
    calls = [0]

    def f(x) -> float:
        if calls[0] >= maxfev:
            raise _MaxCalls
        calls[0] += 1
        return float(func(np.copy(x)))

    def ahead(points) -> None:
        if prefetch is not None:
            prefetch([np.clip(p, lo, hi) for p in points])

    fsim = np.full(n + 1, np.inf)
    ahead(list(sim))
    try:
        for k in range(n + 1):
            fsim[k] = f(sim[k])
    except _MaxCalls:
        pass
    ind = np.argsort(fsim)
    sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    while calls[0] < maxfev:
        try:
            if (np.max(np.ravel(np.abs(sim[1:] - sim[0]))) <= xatol
                    and np.max(np.abs(fsim[0] - fsim[1:])) <= fatol):  # fmt: skip
                break
            xbar = np.add.reduce(sim[:-1], 0) / n
            xr = np.clip((1 + rho) * xbar - rho * sim[-1], lo, hi)
            xe = np.clip((1 + rho * chi) * xbar - rho * chi * sim[-1], lo, hi)
            xc = np.clip((1 + psi * rho) * xbar - psi * rho * sim[-1], lo, hi)
            xcc = np.clip((1 - psi) * xbar + psi * sim[-1], lo, hi)
            ahead([xr, xe, xc, xcc])
            fxr = f(xr)
            shrink = False
            if fxr < fsim[0]:
                fxe = f(xe)
                sim[-1], fsim[-1] = (xe, fxe) if fxe < fxr else (xr, fxr)
            elif fxr < fsim[-2]:
                sim[-1], fsim[-1] = xr, fxr
            elif fxr < fsim[-1]:
                fxc = f(xc)
                if fxc <= fxr:
                    sim[-1], fsim[-1] = xc, fxc
                else:
                    shrink = True
            else:
                fxcc = f(xcc)
                if fxcc < fsim[-1]:
                    sim[-1], fsim[-1] = xcc, fxcc
                else:
                    shrink = True
            if shrink:
                ahead([sim[0] + sigma * (sim[j] - sim[0]) for j in range(1, n + 1)])
                for j in range(1, n + 1):
                    sim[j] = np.clip(sim[0] + sigma * (sim[j] - sim[0]), lo, hi)
                    fsim[j] = f(sim[j])
        except _MaxCalls:
            pass
        ind = np.argsort(fsim)
        sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    return sim[0], float(np.min(fsim)), calls[0]


def _batchable(model: Vmm2, prep: PreparedBatch, objective: str) -> bool:
    """Whether the kernel runs this batch in its vectorised diagonal-R loop (then
    :func:`_beta_for_many_q` gives its β exactly)."""
    from uahl.physics.vmm2.kernel import SMALL_BATCH

    return objective == "mse" and model.noise.r[1] == 0.0 and len(prep.lens) >= SMALL_BATCH


def fit_q(
    model: Vmm2,
    val: Sequence[Recording],
    *,
    objective: str = "mse",
    grid: Sequence[float] = (-10, -9, -8, -7, -6, -5, -4),
    refine: bool = True,
    max_evals: int = 40,
    lockstep: _Lockstep | None = None,
    party: int = 0,
) -> tuple[tuple[float, float, float], dict]:
    """Q = diag(q_β, q_ψ) minimising the validation objective (procedure step 2).

    ``lockstep``/``party``: run as one of several searches in lockstep (:func:`fit_vmm2`)."""
    if objective not in OBJECTIVES:
        raise ConfigError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    if objective == "mse" and not all(r.has_target for r in val):
        raise DataError("objective 'mse' needs ground-truth β in every validation recording")
    cache: dict[tuple[float, float], float] = {}
    asked: set[tuple[float, float]] = set()  # the points the search asked for
    prep = model.prepare(*Vmm2.pad([r.inputs for r in val]))  # Q does not change Φ, u, z
    targets = [r.target for r in val]
    masks = [wheel_speeds_consistent(r.inputs) for r in val]
    lo, hi = min(grid) - 3.0, max(grid) + 3.0

    batched = _batchable(model, prep, objective)

    def key_of(log_q) -> tuple[float, float]:
        return (round(float(log_q[0]), 6), round(float(log_q[1]), 6))

    def evaluate(keys: list[tuple[float, float]]) -> None:
        """The objective at every new key, in one time loop where the kernel allows."""
        new = [k for k in dict.fromkeys(keys) if k not in cache]
        if batched and new:
            qs = np.array([[10.0**a, 10.0**b] for a, b in new])
            if lockstep is None:
                beta = _beta_for_many_q(model, prep, qs)
            else:
                beta = lockstep.beta(party, model, prep, qs)
            for j, key in enumerate(new):
                cache[key] = _mse(beta[:, :, j], prep, targets, masks)
            return
        for key in new:
            q = (10.0 ** key[0], 0.0, 10.0 ** key[1])
            cache[key] = _objective(
                model.with_(noise=model.noise.with_q(q)), prep, targets, masks, objective
            )

    def cost(log_q: np.ndarray) -> float:
        key = key_of(log_q)
        evaluate([key])
        asked.add(key)
        return cache[key]

    def prefetch(points) -> None:  # the points an iteration may ask for, in one loop
        if batched:
            evaluate([key_of(p) for p in points])

    points = [np.array([a, b], dtype=np.float64) for a in grid for b in grid]
    evaluate([key_of(p) for p in points])  # the whole grid in one loop
    values = [cost(p) for p in points]
    best = points[int(np.argmin(values))]
    if refine:
        x, fun, _ = nelder_mead(cost, best, [(lo, hi), (lo, hi)], maxfev=max_evals, xatol=0.02,
                                fatol=0.0, prefetch=prefetch)  # fmt: skip
        if fun <= min(values):
            best = x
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
        "n_evaluations": len(asked),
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
    # The variants' Q searches run in lockstep, one thread each (the time loop, not the
    # threads, is what is shared: see _Lockstep); each search's values are its own.
    lockstep = _Lockstep(len(measurements))

    def variant(i: int, measurement: str):
        def run() -> Vmm2:
            try:
                return fit_variant(params, replace(base, measurement=measurement), train, val,
                                   objective, lockstep=lockstep, party=i)  # fmt: skip
            finally:
                lockstep.leave()

        return run

    models = _in_threads([variant(i, m) for i, m in enumerate(measurements)])
    for measurement, model in zip(measurements, models, strict=True):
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
    *,
    lockstep: _Lockstep | None = None,
    party: int = 0,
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
    q, q_info = fit_q(model, val, objective=objective, lockstep=lockstep, party=party)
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
