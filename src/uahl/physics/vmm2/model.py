"""The VMM-2 model: vehicle parameters + configuration + noise, its per-sample quantities,
the batch entry points, typed results, and JSON persistence.

Process and output (paper Eq. 7-8): state s = [β, ψ̇], input θ_A = (θ_sw − θ_0)/r_s, the
linear single-track model discretised exactly (:mod:`.discretisation`); the speed and
steering of the *current* sample are held over the step that ends at it (no extra 20 ms
lag). Below ``v_min`` the model divides by a vanishing v, so the prediction holds the
kinematic relation instead: Φ = 0 and the predicted state is
[atan(l_r/l·tan θ_A), v·tan θ_A/l] (Eq. 4-5), with Q as its covariance. Measurement
z = [β̃, ψ̇_obd] (:mod:`.measurement`), H = I, the Joseph-form update of :mod:`.filter`.
β_vm2 = s[0], δ_vm2 = P_ββ (posterior variance of β, rad²). The prior of the first
sample is its own measurement with covariance P0.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import lfilter

from uahl.atomic import read_json, write_text_atomic
from uahl.errors import ConfigError, DataError
from uahl.physics.params import VehicleParams
from uahl.physics.vmm1 import ackermann_angle, vehicle_speed
from uahl.physics.vmm2 import filter as kf
from uahl.physics.vmm2.config import Vmm2Config, Vmm2Noise
from uahl.physics.vmm2.discretisation import zoh
from uahl.physics.vmm2.kernel import phi_p_phi_coefficients, run_loop
from uahl.physics.vmm2.measurement import rough_beta
from uahl.physics.vmm2.stream import Vmm2Stream
from uahl.signals import I_STEERING, I_YAW_RATE, N_INPUTS

FORMAT = "uahl-vmm2/1"
_CHUNK = 1 << 14  # samples per cache-sized block of the per-sample precomputation
PERIOD_RTOL = 1e-3  # a measured period this close to the fitted one counts as equal


@dataclass(frozen=True)
class Vmm2Output:
    """VMM-2 posterior per sample (SI): β_vm2, ψ̇_vm2, δ_vm2 = P_ββ, and the rest of P."""

    beta: np.ndarray
    yaw_rate: np.ndarray
    var_beta: np.ndarray
    var_yaw_rate: np.ndarray
    cov_beta_yaw_rate: np.ndarray
    beta_measured: np.ndarray
    """The rough β̃ that entered the filter."""
    nll: float
    """Mean innovation negative log-likelihood per sample (nats, 2-D Gaussian)."""

    @property
    def delta(self) -> np.ndarray:
        """δ_vm2 = P_ββ (rad²), the paper's uncertainty of VMM-2."""
        return self.var_beta


@dataclass(frozen=True)
class BatchResult:
    """A padded batch's posteriors (B, T) in input order; NaN past each recording's end."""

    beta: np.ndarray
    yaw_rate: np.ndarray
    var_beta: np.ndarray
    cov: np.ndarray
    var_yaw_rate: np.ndarray
    beta_measured: np.ndarray
    n: np.ndarray
    """(B,) valid rows of each recording."""
    nll_sum: np.ndarray | None = None
    """(B,) innovation negative log-likelihood summed over each recording (with_nll)."""

    def outputs(self) -> list[Vmm2Output]:
        """One :class:`Vmm2Output` per recording."""
        return [
            Vmm2Output(
                beta=self.beta[i, :n].copy(),
                yaw_rate=self.yaw_rate[i, :n].copy(),
                var_beta=self.var_beta[i, :n].copy(),
                var_yaw_rate=self.var_yaw_rate[i, :n].copy(),
                cov_beta_yaw_rate=self.cov[i, :n].copy(),
                beta_measured=self.beta_measured[i, :n].copy(),
                nll=float(self.nll_sum[i] / n) if self.nll_sum is not None else float("nan"),
            )
            for i, n in enumerate(self.n)
        ]


@dataclass(frozen=True)
class PreparedBatch:
    """A batch's per-step arrays (T, B), sorted by length; reusable across Q and R."""

    phi: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    u: tuple[np.ndarray, np.ndarray]
    z: tuple[np.ndarray, np.ndarray]
    w: tuple
    """Coefficients of Φ P Φᵀ (see :func:`.kernel.phi_p_phi_coefficients`)."""
    lens: np.ndarray
    order: np.ndarray
    identity: bool
    config: Vmm2Config
    params: VehicleParams


class Vmm2:
    """VMM-2 with its vehicle parameters, configuration and noise (saved together as JSON)."""

    def __init__(
        self,
        params: VehicleParams,
        noise: Vmm2Noise | None = None,
        config: Vmm2Config | None = None,
    ) -> None:
        self.params = params
        self.noise = noise if noise is not None else Vmm2Noise.prior()
        self.config = config if config is not None else Vmm2Config()

    def with_(self, **changes) -> Vmm2:
        """A copy with other ``noise=``, ``params=`` or config fields (e.g. ``measurement=``)."""
        params = changes.pop("params", self.params)
        noise = changes.pop("noise", self.noise)
        return Vmm2(params, noise, replace(self.config, **changes))

    # ---- per-sample quantities, vectorised over any leading shape
    def measurement(self, inputs: np.ndarray) -> np.ndarray:
        """The rough β̃ of the configured variant (rad)."""
        cfg = self.config
        return rough_beta(
            inputs, self.params, cfg.measurement, cfg.v_min, cfg.measurement_gain,
            cfg.measurement_offset,
        )  # fmt: skip

    def transition(self, inputs: np.ndarray):
        """(f11, f12, f21, f22, u1, u2): Φ and the input term Γθ_A (or the kinematic hold)."""
        x = np.asarray(inputs, dtype=np.float64)
        p, cfg = self.params, self.config
        v = vehicle_speed(x)
        theta = ackermann_angle(x[..., I_STEERING], p)
        slow = np.flatnonzero(v < cfg.v_min)
        v_model = v.copy()
        v_model.flat[slow] = cfg.v_min
        f11, f12, f21, f22, u1, u2 = zoh(v_model, p, cfg.dt)
        u1 *= theta
        u2 *= theta
        if slow.size:  # kinematic hold: Φ = 0, state = [β, ψ̇] of Eq. 4-5
            for f in (f11, f12, f21, f22):
                f.flat[slow] = 0.0
            tan_a = np.tan(theta.flat[slow])
            u1.flat[slow] = np.arctan(p.lr / p.wheelbase * tan_a)
            u2.flat[slow] = v.flat[slow] * tan_a / p.wheelbase
        return f11, f12, f21, f22, u1, u2

    # ---- batch
    def filter_batch(
        self,
        inputs: np.ndarray,
        lengths: Sequence[int] | None = None,
        *,
        with_nll: bool = False,
    ) -> BatchResult:
        """Filter a padded batch ``inputs`` (B, T, 9); ``lengths[b]`` valid rows of each.

        Vectorised across the batch, looping over time only. Rows past a recording's
        length are ignored (their outputs are NaN).
        """
        return self.filter_prepared(self.prepare(inputs, lengths), with_nll=with_nll)

    def prepare(self, inputs: np.ndarray, lengths: Sequence[int] | None = None) -> PreparedBatch:
        """Measurements and transition matrices of a padded batch (independent of Q, R)."""
        x = np.asarray(inputs, dtype=np.float64)
        if x.ndim != 3 or x.shape[2] != N_INPUTS:
            raise DataError(f"inputs must have shape (B, T, {N_INPUTS}), got {x.shape}")
        n_rec, n_t = x.shape[:2]
        lens = np.full(n_rec, n_t) if lengths is None else np.asarray(lengths, dtype=np.int64)
        if lens.shape != (n_rec,) or np.any(lens < 1) or np.any(lens > n_t):
            raise DataError("lengths must give 1..T valid rows for each recording")
        # Sort by length (longest first): at step t the active recordings are a prefix.
        # One time-major copy (T, B, 9), so that row t, which the loop reads, is contiguous
        # (cheaper than transposing the 16 per-sample arrays afterwards).
        order = np.argsort(-lens, kind="stable")
        identity = bool(np.all(order == np.arange(n_rec)))
        xt = np.ascontiguousarray(np.swapaxes(x if identity else x[order], 0, 1))
        rows = self._per_sample(xt.reshape(-1, N_INPUTS)).reshape(16, n_t, n_rec)
        return PreparedBatch(
            phi=tuple(rows[0:4]),
            u=tuple(rows[4:6]),
            z=(rows[6], xt[..., I_YAW_RATE]),
            w=(tuple(rows[7:10]), tuple(rows[10:13]), tuple(rows[13:16])),
            lens=lens,
            order=order,
            identity=identity,
            config=self.config,
            params=self.params,
        )

    def _per_sample(self, flat: np.ndarray) -> np.ndarray:
        """Φ, u, β̃ and the Φ P Φᵀ coefficients of every row of ``flat`` (N, 9) → (16, N).

        In chunks that stay in the CPU cache: the ~80 elementwise passes of the
        measurement and the exact discretisation then run from cache, not from memory.
        """
        n = flat.shape[0]
        out = np.empty((16, n))
        for a in range(0, n, _CHUNK):
            c = flat[a : a + _CHUNK]
            o = out[:, a : a + len(c)]
            f = self.transition(c)
            for i in range(6):
                o[i] = f[i]
            o[6] = self.measurement(c)
            for i, coef in enumerate(x for group in phi_p_phi_coefficients(*f[:4]) for x in group):
                o[7 + i] = coef
        return out

    def filter_prepared(self, prep: PreparedBatch, *, with_nll: bool = False) -> BatchResult:
        """Run the filter with this model's noise on a :meth:`prepare`-d batch."""
        if prep.config != self.config or prep.params != self.params:
            raise ValueError("batch was prepared with other parameters or configuration")
        lens, order = prep.lens, prep.order
        lens_sorted = lens[order]
        n_t = prep.z[0].shape[0]
        active = np.searchsorted(-lens_sorted, -np.arange(n_t), side="left")  # (T,)
        out = run_loop(prep.phi, prep.u, prep.z, active, self.noise, with_nll, lens_sorted, prep.w)

        def back(a: np.ndarray) -> np.ndarray:  # (T, B) sorted → (B, T) in input order
            return a.T if prep.identity else a.T[np.argsort(order)]

        beta_measured = np.array(back(prep.z[0]))
        beta_measured[np.arange(n_t)[None, :] >= lens[:, None]] = np.nan
        nll_sum = None
        if with_nll:
            nll_sum = back((out.nll + np.log(2 * np.pi) * lens_sorted)[None, :])[:, 0]
        return BatchResult(
            beta=back(out.s1),
            yaw_rate=back(out.s2),
            var_beta=back(out.p11),
            cov=back(out.p12),
            var_yaw_rate=back(out.p22),
            beta_measured=beta_measured,
            n=lens,
            nll_sum=nll_sum,
        )

    @staticmethod
    def pad(recordings: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Stack recordings' inputs (N_i, 9) into a zero-padded (B, T, 9) and lengths."""
        arrays = [np.asarray(a, dtype=np.float64) for a in recordings]
        for i, a in enumerate(arrays):
            if a.ndim != 2 or a.shape[1] != N_INPUTS or len(a) == 0:
                raise DataError(f"recording {i}: inputs must have shape (N>0, {N_INPUTS})")
        lens = np.array([len(a) for a in arrays])
        padded = np.zeros((len(arrays), lens.max(), N_INPUTS))
        for i, a in enumerate(arrays):
            padded[i, : len(a)] = a
        return padded, lens

    @staticmethod
    def outputs(res: BatchResult) -> list[Vmm2Output]:
        """Split a :meth:`filter_batch` result into one :class:`Vmm2Output` per recording."""
        return res.outputs()

    def for_period(self, dt: float) -> Vmm2:
        """This model at another sample period ``dt`` (s): Φ, Γ discretised at ``dt``, and
        the per-step Q scaled by dt/dt_fit (process noise accumulates with the step's length;
        docs/physics.md, "Sample rate"). Within 0.1 % of the fitted period: this model itself.
        """
        if not (np.isfinite(dt) and dt > 0):
            raise DataError(f"sample period must be a positive number of seconds, got {dt!r}")
        ratio = dt / self.config.dt
        if abs(ratio - 1.0) <= PERIOD_RTOL:
            return self
        n = self.noise
        noise = Vmm2Noise(q=tuple(c * ratio for c in n.q), r=n.r, p0=n.p0, procedure=n.procedure)
        return Vmm2(self.params, noise, replace(self.config, dt=float(dt)))

    def run_batch(
        self, recordings: Sequence[np.ndarray], periods: Sequence[float | None] | None = None
    ) -> list[Vmm2Output]:
        """Filter many recordings' inputs (each (N_i, 9)) at once; one output per recording.

        ``periods[i]``: recording i's measured sample period (s; None: the fitted one). Each
        recording runs at its own period (:meth:`for_period`), never as if it were at the
        rate the model was fitted at.
        """
        if not len(recordings):
            return []
        if periods is None:
            padded, lens = self.pad(recordings)
            return self.filter_batch(padded, lens, with_nll=True).outputs()
        if len(periods) != len(recordings):
            raise ValueError("one period per recording")
        models = [self if p is None else self.for_period(float(p)) for p in periods]
        groups: dict[float, list[int]] = {}
        for i, m in enumerate(models):
            groups.setdefault(m.config.dt, []).append(i)
        out: list[Vmm2Output | None] = [None] * len(recordings)
        for idx in groups.values():
            for i, o in zip(
                idx, models[idx[0]].run_batch([recordings[i] for i in idx]), strict=True
            ):
                out[i] = o
        return out  # type: ignore[return-value]

    def run(self, inputs: np.ndarray) -> Vmm2Output:
        """Filter one recording's inputs (N, 9)."""
        return self.run_batch([inputs])[0]

    # ---- δ_vm2_adaptive: P_ββ scaled by how large the innovations really are
    def innovation_nis(self, inputs: np.ndarray, out: Vmm2Output) -> np.ndarray:
        """Normalised innovation squared yᵀS⁻¹y of every sample (0 at the first).

        Recomputed from the posteriors with the reference filter's step (:mod:`.filter`),
        vectorised over time: prior of t from the posterior of t − 1.
        """
        x = np.asarray(inputs, dtype=np.float64)
        f = self.transition(x)
        z1, z2 = self.measurement(x), x[:, I_YAW_RATE]
        prev = (out.beta, out.yaw_rate, out.var_beta, out.cov_beta_yaw_rate, out.var_yaw_rate)
        post = kf.step(
            *(a[:-1] for a in prev), *(a[1:] for a in f), z1[1:], z2[1:],
            self.noise.q, self.noise.r,
        )  # fmt: skip
        return np.concatenate([[0.0], post.mahalanobis2])

    def delta_adaptive(self, inputs: np.ndarray, out: Vmm2Output) -> np.ndarray:
        """δ_vm2_adaptive = P_ββ · max(1, NIS̄/2) (rad²), NIS̄ the running mean of the NIS.

        A consistent filter has E[NIS] = dim z = 2; where the innovations are larger
        (model mismatch: nonlinear tyres, transients) P_ββ is scaled up by the same factor
        (covariance scaling of adaptive Kalman filters). Onboard signals only; β is not
        changed. Running mean: first-order low-pass with time constant ``adaptive_tau``,
        started at 2.
        """
        nis = self.innovation_nis(inputs, out)
        a = self.config.dt / (self.config.adaptive_tau + self.config.dt)
        mean = lfilter([a], [1.0, -(1.0 - a)], nis, zi=[(1.0 - a) * 2.0])[0]
        return out.var_beta * np.maximum(1.0, 0.5 * mean)

    def stream(self) -> Vmm2Stream:
        """A fresh one-sample-at-a-time filter with this model's numbers."""
        return Vmm2Stream(self.params, self.config, self.noise)

    # ---- persistence
    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "vehicle_params": self.params.to_dict(),
            "config": self.config.to_dict(),
            "noise": {
                "q": list(self.noise.q),
                "r": list(self.noise.r),
                "p0": list(self.noise.p0),
                "order": "(11, 12, 22) of symmetric 2x2, state [beta rad, yaw_rate rad/s]",
                "procedure": self.noise.procedure,
            },
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write the model (params, config, Q, R, P0 and how they were estimated) as JSON."""
        write_text_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "<dict>") -> Vmm2:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            got = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise ConfigError(f"{source}: not a VMM-2 model file (format {got!r})")
        try:
            noise = {k: v for k, v in data["noise"].items() if k != "order"}
            return cls(
                VehicleParams.from_dict(data["vehicle_params"], source=source),
                Vmm2Noise.from_dict(noise, source=f"{source}: noise"),
                Vmm2Config.from_dict(data["config"], source=f"{source}: config"),
            )
        except (KeyError, AttributeError) as exc:
            raise ConfigError(f"{source}: invalid VMM-2 model file: missing {exc}") from None

    @classmethod
    def load(cls, path: str | os.PathLike) -> Vmm2:
        return cls.from_dict(read_json(path, what="VMM-2 model"), source=str(path))
