"""VMM-2: wheel-speed sideslip measurement and a linear single-track Kalman filter.

Paper Eq. 6-8, as SPEC "VMM-2" settles them.

Measurement (``z = [β̃, ψ̇_obd]``, Eq. 7), two variants:

* ``"paper"`` — Eq. 6 exactly as printed: v_x = mean of the four wheel speeds,
  v_y = (v_fr − v_fl + v_rr − v_rl)/2, β̃ = atan(v_y / v_x) (β̃ = 0 when v_x ≤ 0.1 m/s,
  where the quotient is undefined). Physically this difference is ψ̇·track, not a lateral
  velocity, so β̃ is a poor measurement; its noise variance R_ββ is correspondingly large.
* ``"steady_state"`` — the single-track steady-state pseudo-measurement
  β_ss = l_r·ψ̇/v − m·l_f·a_y/(l·C_r) (rear slip angle from the rear axle force
  m·l_f·a_y/l), and the kinematic β (Eq. 4) below ``v_min``.

Process model: state s = [β, ψ̇], input θ_A = θ_sw / r_s, the linear single-track model

    A(v) = [[−(C_f+C_r)/(m v),      (C_r l_r − C_f l_f)/(m v²) − 1],
            [(C_r l_r − C_f l_f)/I_z, −(C_f l_f² + C_r l_r²)/(I_z v)]],
    B(v) = [C_f/(m v), C_f l_f/I_z]ᵀ,

discretised exactly (zero-order hold) at every step: Φ = e^{A h}, Γ = ∫₀ʰ e^{Aτ} dτ B.
For a 2×2 matrix both have a closed form (Cayley-Hamilton, see :func:`zoh`), which is
what makes the filter fast enough to batch; it is cross-checked against
``scipy.linalg.expm`` in the tests. The speed and steering of the *current* sample are
held over the step that ends at it (no extra 20 ms lag). Below ``v_min`` (2 m/s) the
model divides by a vanishing v, so the prediction holds the kinematic relation instead:
Φ = 0 and the predicted state is [atan(l_r/l·tan θ_A), v·tan θ_A/l] (Eq. 4-5), with the
process noise Q as its covariance.

Update: H = I, Joseph form P⁺ = (I−K)P⁻(I−K)ᵀ + K R Kᵀ (numerically safe, as FilterPy).
Output (Eq. 8): β_vm2 = s[0], δ_vm2 = P_ββ (posterior variance of β, rad²).

Initialisation: the prior of the first sample is its own measurement with covariance P0.

Batched (:meth:`Vmm2.filter_batch`): vectorised across recordings, looping over time
only (:func:`_kf_loop`, the arithmetic of :func:`_kf_step` written into preallocated
buffers). The streaming form (:class:`Vmm2Stream`) and batches of fewer than 8 recordings
run :func:`_kf_step` (+ − × ÷ only) on Python floats. All agree with FilterPy to 1e-9.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Literal

import numpy as np

from uahl.atomic import read_json, write_text_atomic
from uahl.errors import UahlError
from uahl.physics.params import VehicleParams
from uahl.physics.vmm1 import _AY, _FL, _FR, _RL, _RR, _SW, _YAW, vehicle_speed
from uahl.signals import N_INPUTS, SAMPLE_RATE_HZ

Measurement = Literal["paper", "steady_state"]
MEASUREMENTS: tuple[str, ...] = ("paper", "steady_state")
FORMAT = "uahl-vmm2/1"
_VX_MIN_PAPER = 0.1  # m/s; below it atan(v_y/v_x) of Eq. 6 is undefined → β̃ = 0
_Z_TAYLOR = 0.1  # |q h|² below which cosh/sinhc come from their Taylor polynomials
# Taylor coefficients in z, highest power first (Horner): cosh √z = Σ zᵏ/(2k)!,
# sinh √z/√z = Σ zᵏ/(2k+1)!; degree 7: truncation < 0.1⁸/16! ≈ 5e-22 for |z| ≤ 0.1.
_C_TAYLOR = tuple(1.0 / math.factorial(2 * k) for k in range(7, -1, -1))
_S_TAYLOR = tuple(1.0 / math.factorial(2 * k + 1) for k in range(7, -1, -1))
_DET_TOL = 1e-4  # |det(A)|·h² below which Γ's closed form loses digits → series


# --------------------------------------------------------------------------- noise / config
@dataclass(frozen=True)
class Vmm2Noise:
    """Q, R and the initial P0 as symmetric 2×2 matrices stored (11, 12, 22), SI units.

    State/measurement order [β (rad), ψ̇ (rad/s)]. ``procedure`` records how the values
    were obtained (see :mod:`uahl.physics.noise`).
    """

    q: tuple[float, float, float]
    r: tuple[float, float, float]
    p0: tuple[float, float, float]
    procedure: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        for name in ("q", "r", "p0"):
            m11, m12, m22 = (float(x) for x in getattr(self, name))
            if not (m11 > 0 and m22 > 0 and m11 * m22 - m12 * m12 > 0):
                raise ValueError(f"Vmm2Noise.{name} must be positive definite, got {m11, m12, m22}")
            object.__setattr__(self, name, (m11, m12, m22))

    @classmethod
    def prior(cls) -> Vmm2Noise:
        """Values from sensor data sheets only (before any estimation from data).

        R_ψψ: yaw-rate noise σ 0.3 °/s (vehicle-facts); R_ββ: a 1° rough measurement;
        Q: 0.1° and 0.5 °/s per step. Used only when no fitted model is given.
        """
        d = math.pi / 180
        return cls(
            q=((0.1 * d) ** 2, 0.0, (0.5 * d) ** 2),
            r=((1.0 * d) ** 2, 0.0, (0.3 * d) ** 2),
            p0=((1.0 * d) ** 2, 0.0, (0.3 * d) ** 2),
            procedure={"method": "prior from sensor data sheets, not estimated"},
        )

    @staticmethod
    def matrix(m: tuple[float, float, float]) -> np.ndarray:
        return np.array([[m[0], m[1]], [m[1], m[2]]])


@dataclass(frozen=True)
class Vmm2Config:
    """Settings of VMM-2 besides the vehicle parameters and the noise."""

    measurement: Measurement = "steady_state"
    """Default chosen by validation MAE (docs/physics.md)."""
    v_min: float = 2.0
    """m/s; below it the kinematic relation is held instead of dividing by v (SPEC)."""
    dt: float = 1.0 / SAMPLE_RATE_HZ

    def __post_init__(self) -> None:
        if self.measurement not in MEASUREMENTS:
            raise ValueError(f"measurement must be one of {MEASUREMENTS}, got {self.measurement!r}")
        if not (self.v_min > 0 and self.dt > 0):
            raise ValueError("v_min and dt must be positive")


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


# --------------------------------------------------------------------- continuous model, ZOH
def _model_constants(p: VehicleParams) -> tuple[float, ...]:
    m, iz, lf, lr = p.mass, p.yaw_inertia, p.lf, p.lr
    cf, cr = p.cornering_stiffness_front, p.cornering_stiffness_rear
    return (
        -(cf + cr) / m,  # a11·v
        (cr * lr - cf * lf) / m,  # (a12 + 1)·v²
        (cr * lr - cf * lf) / iz,  # a21
        -(cf * lf * lf + cr * lr * lr) / iz,  # a22·v
        cf / m,  # b1·v
        cf * lf / iz,  # b2
    )


def continuous_matrices(speed, params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """A(v) (..., 2, 2) and B(v) (..., 2) of the linear single-track model (for tests/docs)."""
    v = np.asarray(speed, dtype=np.float64)
    c11, c12, a21, c22, cb1, b2 = _model_constants(params)
    a = np.empty(v.shape + (2, 2))
    a[..., 0, 0], a[..., 0, 1] = c11 / v, c12 / v**2 - 1.0
    a[..., 1, 0], a[..., 1, 1] = a21, c22 / v
    b = np.empty(v.shape + (2,))
    b[..., 0], b[..., 1] = cb1 / v, b2
    return a, b


def _psi_series(a11, a12, a21, a22, h, terms: int = 30):
    """Ψ = ∫₀ʰ e^{Aτ}dτ = h·Σ (Ah)^k/(k+1)! by Horner; arithmetic only (arrays or floats).

    Used only where det(A) ≈ 0 (an oversteering vehicle at its critical speed), where
    the closed form A⁻¹(Φ − I) cancels; |A h| ≤ ~2 above v_min, so 30 terms are exact.
    """
    m11, m12, m21, m22 = a11 * h, a12 * h, a21 * h, a22 * h
    s11, s12, s21, s22 = 1.0 + 0 * m11, 0 * m11, 0 * m11, 1.0 + 0 * m11
    for k in range(terms, 0, -1):
        c = 1.0 / (k + 1)
        s11, s12, s21, s22 = (
            1.0 + c * (m11 * s11 + m12 * s21),
            c * (m11 * s12 + m12 * s22),
            c * (m21 * s11 + m22 * s21),
            1.0 + c * (m21 * s12 + m22 * s22),
        )
    return h * s11, h * s12, h * s21, h * s22


def zoh(speed, params: VehicleParams, dt: float):
    """Exact zero-order-hold discretisation Φ(v), Γ(v) of the single-track model, vectorised.

    For a 2×2 matrix A = μI + N with μ = tr(A)/2, N² = q²I (q² = μ² − det A), so

        e^{Ah} = e^{μh} [cosh(qh) I + h·sinh(qh)/(qh) N],
        ∫₀ʰ e^{Aτ}dτ = E0 I + E1 N,
        E0 = [e^{μh}(μ cosh qh − q² h sinhc) − μ] / det A,
        E1 = [e^{μh}(μ h sinhc − cosh qh) + 1] / det A,

    with cosh/sinhc turning into cos/sinc when q² < 0 (complex eigenvalues). Real
    arithmetic throughout. ``speed`` must be > 0. Returns (f11, f12, f21, f22, g1, g2).
    """
    v = np.asarray(speed, dtype=np.float64)
    c11, c12, a21, c22, cb1, b2 = _model_constants(params)
    # Written for few passes over memory: this runs on every sample of a data set.
    inv_v = 1.0 / v
    a11 = c11 * inv_v
    a22 = c22 * inv_v
    b1 = cb1 * inv_v
    a12 = inv_v * inv_v
    a12 *= c12
    a12 -= 1.0
    mu = a11 + a22
    mu *= 0.5
    n11 = a11 - a22
    n11 *= 0.5
    q2 = n11 * n11
    q2 += a12 * a21
    z = q2 * (dt * dt)
    # C(z) = cosh √z, S(z) = sinh √z / √z are entire in z = q²h² (cos/sinc of √−z for
    # complex eigenvalues). |z| is small at 50 Hz (< 0.06 for the Smart above 2 m/s), where
    # a degree-7 Taylor polynomial is exact to rounding and cheaper than cos, sin, sqrt;
    # larger |z| (other vehicles, low v_min) get the closed forms.
    ch = np.full_like(z, _C_TAYLOR[0])
    shc = np.full_like(z, _S_TAYLOR[0])
    for c_k, s_k in zip(_C_TAYLOR[1:], _S_TAYLOR[1:], strict=True):
        ch *= z
        ch += c_k
        shc *= z
        shc += s_k
    big = np.flatnonzero(np.abs(z) > _Z_TAYLOR)
    if big.size:
        zb = z.flat[big]
        rb = np.sqrt(np.abs(zb))
        pos = zb > 0.0
        ch.flat[big] = np.where(pos, np.cosh(rb), np.cos(rb))
        shc.flat[big] = np.where(pos, np.sinh(rb), np.sin(rb)) / rb
    e = mu * dt
    np.exp(e, out=e)
    es = e * shc
    es *= dt
    ech = e * ch
    f11 = es * n11
    f22 = ech - f11
    f11 += ech
    f12 = es * a12
    f21 = es * a21
    # Γ = (E0 I + E1 N) B; det A = μ² − q²
    det = mu * mu
    det -= q2
    bad = np.flatnonzero(np.abs(det) * (dt * dt) < _DET_TOL)
    if bad.size:
        det.flat[bad] = 1.0
    e0 = mu * ch
    e0 -= q2 * shc * dt
    e0 *= e
    e0 -= mu
    e0 /= det
    e1 = mu * shc
    e1 *= dt
    e1 -= ch
    e1 *= e
    e1 += 1.0
    e1 /= det
    psi12 = e1 * a12
    psi21 = e1 * a21
    e1 *= n11
    psi11 = e0 + e1
    psi22 = e0 - e1
    if bad.size:
        s11, s12, s21, s22 = _psi_series(
            a11.flat[bad], a12.flat[bad], a21 + 0 * a11.flat[bad], a22.flat[bad], dt
        )
        psi11.flat[bad], psi12.flat[bad], psi21.flat[bad], psi22.flat[bad] = s11, s12, s21, s22
    g1 = psi11 * b1
    g1 += psi12 * b2
    g2 = psi21 * b1
    g2 += psi22 * b2
    return f11, f12, f21, f22, g1, g2


def _zoh_scalar(v: float, k: tuple[float, ...], dt: float):
    """:func:`zoh` for one float speed with :mod:`math` (streaming path, embeddable)."""
    c11, c12, a21, c22, cb1, b2 = k
    inv_v = 1.0 / v
    a11 = c11 * inv_v
    a12 = c12 * inv_v * inv_v - 1.0
    a22 = c22 * inv_v
    b1 = cb1 * inv_v
    mu = 0.5 * (a11 + a22)
    n11 = 0.5 * (a11 - a22)
    q2 = n11 * n11 + a12 * a21
    z = q2 * (dt * dt)
    if z > 0.0:
        r = math.sqrt(z)
        ch, shc = math.cosh(r), math.sinh(r) / r
    elif z < 0.0:
        r = math.sqrt(-z)
        ch, shc = math.cos(r), math.sin(r) / r
    else:
        ch, shc = 1.0, 1.0
    e = math.exp(mu * dt)
    es = e * dt * shc
    f11, f22, f12, f21 = e * ch + es * n11, e * ch - es * n11, es * a12, es * a21
    det = mu * mu - q2
    if abs(det) * (dt * dt) < _DET_TOL:
        psi11, psi12, psi21, psi22 = _psi_series(a11, a12, a21, a22, dt)
    else:
        e0 = (e * (mu * ch - q2 * dt * shc) - mu) / det
        e1 = (e * (mu * dt * shc - ch) + 1.0) / det
        psi11, psi12, psi21, psi22 = e0 + e1 * n11, e1 * a12, e1 * a21, e0 - e1 * n11
    return f11, f12, f21, f22, psi11 * b1 + psi12 * b2, psi21 * b1 + psi22 * b2


# ----------------------------------------------------------------------------- measurements
def rough_beta_paper(inputs: np.ndarray) -> np.ndarray:
    """β̃ of Eq. 6 exactly as printed (rad), for inputs (..., 9)."""
    x = np.asarray(inputs, dtype=np.float64)
    vx = 0.25 * (x[..., _FL] + x[..., _FR] + x[..., _RL] + x[..., _RR])
    vy = 0.5 * (x[..., _FR] - x[..., _FL] + x[..., _RR] - x[..., _RL])
    ok = vx > _VX_MIN_PAPER
    return np.where(ok, np.arctan(vy / np.where(ok, vx, 1.0)), 0.0)


def rough_beta_steady_state(
    inputs: np.ndarray, params: VehicleParams, v_min: float = 2.0
) -> np.ndarray:
    """β_ss = l_r·ψ̇/v − m·l_f·a_y/(l·C_r) (rad); the kinematic β (Eq. 4) below ``v_min``."""
    x = np.asarray(inputs, dtype=np.float64)
    v = vehicle_speed(x)
    slow = np.flatnonzero(v < v_min)
    v.flat[slow] = 1.0
    beta = params.lr * x[..., _YAW] / v
    beta -= (params.mass * params.lf / (params.wheelbase * params.cornering_stiffness_rear)) * x[
        ..., _AY
    ]
    if slow.size:
        theta = x[..., _SW].flat[slow] / params.steering_ratio
        beta.flat[slow] = np.arctan(params.lr / params.wheelbase * np.tan(theta))
    return beta


def rough_beta(inputs: np.ndarray, params: VehicleParams, measurement: Measurement, v_min: float):
    if measurement == "paper":
        return rough_beta_paper(inputs)
    return rough_beta_steady_state(inputs, params, v_min)


# ------------------------------------------------------------------------------ KF kernel
def _kf_step(s1, s2, p11, p12, p22, f11, f12, f21, f22, u1, u2, z1, z2, q, r):
    """One predict + Joseph update with H = I. Only + − × ÷, so floats or arrays alike.

    Returns (s1, s2, p11, p12, p22, det S, yᵀS⁻¹y).
    """
    q11, q12, q22 = q
    r11, r12, r22 = r
    # predict: s = Φ s + u, P = Φ P Φᵀ + Q
    x1 = f11 * s1 + f12 * s2 + u1
    x2 = f21 * s1 + f22 * s2 + u2
    m11 = f11 * p11 + f12 * p12
    m12 = f11 * p12 + f12 * p22
    m21 = f21 * p11 + f22 * p12
    m22 = f21 * p12 + f22 * p22
    a11 = m11 * f11 + m12 * f12 + q11
    a12 = m11 * f21 + m12 * f22 + q12
    a22 = m21 * f21 + m22 * f22 + q22
    return _kf_update(x1, x2, a11, a12, a22, z1, z2, r11, r12, r22)


def _kf_update(x1, x2, a11, a12, a22, z1, z2, r11, r12, r22):
    """Joseph-form update of prior (x, A) with measurement z, H = I."""
    s11, s12, s22 = a11 + r11, a12 + r12, a22 + r22
    det = s11 * s22 - s12 * s12
    i11, i12, i22 = s22 / det, -s12 / det, s11 / det
    k11 = a11 * i11 + a12 * i12
    k12 = a11 * i12 + a12 * i22
    k21 = a12 * i11 + a22 * i12
    k22 = a12 * i12 + a22 * i22
    y1, y2 = z1 - x1, z2 - x2
    quad = y1 * (i11 * y1 + i12 * y2) + y2 * (i12 * y1 + i22 * y2)
    n1 = x1 + k11 * y1 + k12 * y2
    n2 = x2 + k21 * y1 + k22 * y2
    # (I − K) A (I − K)ᵀ + K R Kᵀ
    c11, c12, c21, c22 = 1.0 - k11, -k12, -k21, 1.0 - k22
    t11 = c11 * a11 + c12 * a12
    t12 = c11 * a12 + c12 * a22
    t21 = c21 * a11 + c22 * a12
    t22 = c21 * a12 + c22 * a22
    w11 = k11 * r11 + k12 * r12
    w12 = k11 * r12 + k12 * r22
    w21 = k21 * r11 + k22 * r12
    w22 = k21 * r12 + k22 * r22
    p11 = t11 * c11 + t12 * c12 + w11 * k11 + w12 * k12
    p12 = t11 * c21 + t12 * c22 + w11 * k21 + w12 * k22
    p22 = t21 * c21 + t22 * c22 + w21 * k21 + w22 * k22
    return n1, n2, p11, p12, p22, det, quad


# ------------------------------------------------------------------------------------ model
def _phi_p_phi_coefficients(f11, f12, f21, f22):
    """Coefficients of Φ P Φᵀ in (p11, p12, p22), per entry (11, 12, 22)."""
    return (
        (f11 * f11, 2.0 * f11 * f12, f12 * f12),
        (f11 * f21, f11 * f22 + f12 * f21, f12 * f22),
        (f21 * f21, 2.0 * f21 * f22, f22 * f22),
    )


_CHUNK = 1 << 14  # samples per cache-sized block of the per-sample precomputation
_SMALL_BATCH = 8  # below this many recordings the float loop beats numpy's dispatch cost


def _kf_loop_floats(phi, u, z, lens_sorted, noise: Vmm2Noise, with_nll: bool) -> dict:
    """The time loop for a few recordings: :func:`_kf_step` on Python floats, one by one."""
    n_t, n_rec = z[0].shape
    out = np.full((5, n_t, n_rec), np.nan)
    nll = np.zeros(n_rec)
    q, r = noise.q, noise.r
    for b in range(n_rec):
        n = int(lens_sorted[b])
        f11, f12, f21, f22, u1, u2, z1, z2 = (a[:n, b].tolist() for a in (*phi, *u, *z))
        s1, s2, p11, p12, p22, det, quad = _kf_update(z1[0], z2[0], *noise.p0, z1[0], z2[0], *r)
        acc = 0.5 * (math.log(det) + quad)
        rows = [(s1, s2, p11, p12, p22)]
        for t in range(1, n):
            s1, s2, p11, p12, p22, det, quad = _kf_step(
                s1, s2, p11, p12, p22,
                f11[t], f12[t], f21[t], f22[t], u1[t], u2[t], z1[t], z2[t], q, r,
            )  # fmt: skip
            if with_nll:
                acc += 0.5 * (math.log(det) + quad)
            rows.append((s1, s2, p11, p12, p22))
        out[:, :n, b] = np.array(rows).T
        nll[b] = acc
    o1, o2, o11, o12, o22 = out
    return {"s1": o1, "s2": o2, "p11": o11, "p12": o12, "p22": o22, "nll": nll}


def _kf_loop(
    phi, u, z, active, noise: Vmm2Noise, with_nll: bool, lens_sorted: np.ndarray, w=None
) -> dict:
    """The batched filter's time loop over (T, B) arrays, vectorised across B.

    Each numpy call on a few hundred values costs about 1 µs of dispatch, whatever the
    arithmetic, so this loop is written for few calls: every operation writes into a
    preallocated buffer (``out=``), constants are arrays (Python floats cost more), Φ P Φᵀ
    uses per-step coefficients computed for all steps at once, and with a diagonal R the
    gain comes as K = I − R S⁻¹ (= A S⁻¹ since S = A + R), which also gives the Joseph
    factor I − K = R S⁻¹ directly. Same arithmetic as :func:`_kf_step` up to rounding.
    """
    f11, f12, f21, f22 = phi
    u1, u2 = u
    z1, z2 = z
    n_t, n_rec = z1.shape
    if n_rec < _SMALL_BATCH:
        return _kf_loop_floats(phi, u, z, lens_sorted, noise, with_nll)
    out = np.full((5, n_t, n_rec), np.nan)
    o1, o2, o11, o12, o22 = out
    # t = 0: prior = first measurement with covariance P0, then the update.
    first = _kf_update(z1[0], z2[0], *(np.full(n_rec, c) for c in noise.p0), z1[0], z2[0], *noise.r)
    out[:, 0] = first[:5]
    nll = 0.5 * (np.log(first[5]) + first[6])
    if noise.r[1] != 0.0:  # correlated measurement noise: the plain kernel
        s1, s2, p11, p12, p22 = first[:5]
        for t in range(1, n_t):
            k = active[t]
            s1, s2, p11, p12, p22, det, quad = _kf_step(
                s1[:k], s2[:k], p11[:k], p12[:k], p22[:k],
                f11[t, :k], f12[t, :k], f21[t, :k], f22[t, :k], u1[t, :k], u2[t, :k],
                z1[t, :k], z2[t, :k], noise.q, noise.r,
            )  # fmt: skip
            nll[:k] += 0.5 * (np.log(det) + quad)
            out[:, t, :k] = s1, s2, p11, p12, p22
        return {"s1": o1, "s2": o2, "p11": o11, "p12": o12, "p22": o22, "nll": nll}

    # Φ P Φᵀ = W1·p11 + W2·p12 + W3·p22 entrywise, for symmetric P.
    wa, wb, wc = _phi_p_phi_coefficients(*phi) if w is None else w
    mul, add, sub, rec = np.multiply, np.add, np.subtract, np.reciprocal
    state_all = np.array(first[:5])  # rows s1, s2, p11, p12, p22
    names = (
        "x1 x2 a11 a12 a22 s11 s22 det inv i11 j12 i22 c11 c22 k11 k12 k21 k22 "
        "y1 y2 t11 t12 t21 t22 tmp q11 q12 q22 r11 r22 one"
    ).split()
    buf_all = np.empty((len(names), n_rec))
    for name, val in (("q11", 0), ("q12", 1), ("q22", 2)):
        buf_all[names.index(name)] = noise.q[val]
    buf_all[names.index("r11")], buf_all[names.index("r22")] = noise.r[0], noise.r[2]
    buf_all[names.index("one")] = 1.0
    k_prev = -1
    for t in range(1, n_t):
        k = active[t]
        if k != k_prev:  # (re)bind buffer views; shrinks when recordings end
            s1, s2, p11, p12, p22 = state_all[:, :k]
            (x1, x2, a11, a12, a22, s11, s22, det, inv, i11, j12, i22, c11, c22, k11, k12,
             k21, k22, y1, y2, t11, t12, t21, t22, tmp, q11, q12, q22, r11, r22,
             one) = buf_all[:, :k]  # fmt: skip
            k_prev = k
        if k == n_rec:
            g11, g12, g21, g22, v1, v2, m1, m2 = (
                f11[t],
                f12[t],
                f21[t],
                f22[t],
                u1[t],
                u2[t],
                z1[t],
                z2[t],
            )
            wa1, wa2, wa3 = wa[0][t], wa[1][t], wa[2][t]
            wb1, wb2, wb3 = wb[0][t], wb[1][t], wb[2][t]
            wc1, wc2, wc3 = wc[0][t], wc[1][t], wc[2][t]
        else:
            g11, g12, g21, g22, v1, v2, m1, m2 = (
                a[t, :k] for a in (f11, f12, f21, f22, u1, u2, z1, z2)
            )
            wa1, wa2, wa3 = (a[t, :k] for a in wa)
            wb1, wb2, wb3 = (a[t, :k] for a in wb)
            wc1, wc2, wc3 = (a[t, :k] for a in wc)
        # predict: x = Φ s + u, A = Φ P Φᵀ + Q
        mul(g11, s1, out=x1), mul(g12, s2, out=tmp), add(x1, tmp, out=x1), add(x1, v1, out=x1)
        mul(g21, s1, out=x2), mul(g22, s2, out=tmp), add(x2, tmp, out=x2), add(x2, v2, out=x2)
        mul(wa1, p11, out=a11), mul(wa2, p12, out=tmp), add(a11, tmp, out=a11)
        mul(wa3, p22, out=tmp), add(a11, tmp, out=a11), add(a11, q11, out=a11)
        mul(wb1, p11, out=a12), mul(wb2, p12, out=tmp), add(a12, tmp, out=a12)
        mul(wb3, p22, out=tmp), add(a12, tmp, out=a12), add(a12, q12, out=a12)
        mul(wc1, p11, out=a22), mul(wc2, p12, out=tmp), add(a22, tmp, out=a22)
        mul(wc3, p22, out=tmp), add(a22, tmp, out=a22), add(a22, q22, out=a22)
        # S = A + R, S⁻¹ = [[i11, −j12], [−j12, i22]]
        add(a11, r11, out=s11), add(a22, r22, out=s22)
        mul(s11, s22, out=det), mul(a12, a12, out=tmp), sub(det, tmp, out=det), rec(det, out=inv)
        mul(s22, inv, out=i11), mul(a12, inv, out=j12), mul(s11, inv, out=i22)
        # I − K = R S⁻¹ = [[c11, −k12], [−k21, c22]];  K = [[1 − c11, k12], [k21, 1 − c22]]
        mul(r11, i11, out=c11), mul(r22, i22, out=c22)
        mul(r11, j12, out=k12), mul(r22, j12, out=k21)
        sub(one, c11, out=k11), sub(one, c22, out=k22)
        # state update s = x + K (z − x)
        sub(m1, x1, out=y1), sub(m2, x2, out=y2)
        mul(k11, y1, out=s1), add(s1, x1, out=s1), mul(k12, y2, out=tmp), add(s1, tmp, out=s1)
        mul(k21, y1, out=s2), add(s2, x2, out=s2), mul(k22, y2, out=tmp), add(s2, tmp, out=s2)
        # Joseph: P = (I − K) A (I − K)ᵀ + K R Kᵀ
        mul(c11, a11, out=t11), mul(k12, a12, out=tmp), sub(t11, tmp, out=t11)
        mul(c11, a12, out=t12), mul(k12, a22, out=tmp), sub(t12, tmp, out=t12)
        mul(c22, a12, out=t21), mul(k21, a11, out=tmp), sub(t21, tmp, out=t21)
        mul(c22, a22, out=t22), mul(k21, a12, out=tmp), sub(t22, tmp, out=t22)
        mul(t11, c11, out=p11), mul(t12, k12, out=tmp), sub(p11, tmp, out=p11)
        mul(k11, k11, out=tmp), mul(tmp, r11, out=tmp), add(p11, tmp, out=p11)
        mul(k12, k12, out=tmp), mul(tmp, r22, out=tmp), add(p11, tmp, out=p11)
        mul(t12, c22, out=p12), mul(t11, k21, out=tmp), sub(p12, tmp, out=p12)
        mul(k11, k21, out=tmp), mul(tmp, r11, out=tmp), add(p12, tmp, out=p12)
        mul(k12, k22, out=tmp), mul(tmp, r22, out=tmp), add(p12, tmp, out=p12)
        mul(t22, c22, out=p22), mul(t21, k21, out=tmp), sub(p22, tmp, out=p22)
        mul(k21, k21, out=tmp), mul(tmp, r11, out=tmp), add(p22, tmp, out=p22)
        mul(k22, k22, out=tmp), mul(tmp, r22, out=tmp), add(p22, tmp, out=p22)
        if with_nll:  # 2·NLL increment − log 2π: log det S + yᵀ S⁻¹ y
            quad = y1 * (i11 * y1 - j12 * y2) + y2 * (i22 * y2 - j12 * y1)
            nll[:k] += 0.5 * (np.log(det) + quad)
        out[:, t, :k] = state_all[:, :k]
    return {"s1": o1, "s2": o2, "p11": o11, "p12": o12, "p22": o22, "nll": nll}


@dataclass(frozen=True)
class PreparedBatch:
    """A batch's per-step arrays (T, B), sorted by length; reusable across Q and R."""

    phi: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    u: tuple[np.ndarray, np.ndarray]
    z: tuple[np.ndarray, np.ndarray]
    w: tuple
    """Coefficients of Φ P Φᵀ (see :func:`_phi_p_phi_coefficients`)."""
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
        return rough_beta(inputs, self.params, self.config.measurement, self.config.v_min)

    def transition(self, inputs: np.ndarray):
        """(f11, f12, f21, f22, u1, u2): Φ and the input term Γθ_A (or the kinematic hold)."""
        x = np.asarray(inputs, dtype=np.float64)
        p, cfg = self.params, self.config
        v = vehicle_speed(x)
        theta = x[..., _SW] / p.steering_ratio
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
    ) -> dict:
        """Filter a padded batch ``inputs`` (B, T, 9); ``lengths[b]`` valid rows of each.

        Vectorised across the batch, looping over time only. Rows past a recording's
        length are ignored (their outputs are NaN). Returns arrays of shape (B, T):
        ``beta, yaw_rate, var_beta, cov, var_yaw_rate, beta_measured``, ``n`` (B,) and,
        with ``with_nll``, ``nll_sum`` (B,): the innovation negative log-likelihood.
        """
        return self.filter_prepared(self.prepare(inputs, lengths), with_nll=with_nll)

    def prepare(self, inputs: np.ndarray, lengths: Sequence[int] | None = None) -> PreparedBatch:
        """Measurements and transition matrices of a padded batch (independent of Q, R)."""
        x = np.asarray(inputs, dtype=np.float64)
        if x.ndim != 3 or x.shape[2] != N_INPUTS:
            raise ValueError(f"inputs must have shape (B, T, {N_INPUTS}), got {x.shape}")
        n_rec, n_t = x.shape[:2]
        lens = np.full(n_rec, n_t) if lengths is None else np.asarray(lengths, dtype=np.int64)
        if lens.shape != (n_rec,) or np.any(lens < 1) or np.any(lens > n_t):
            raise ValueError("lengths must give 1..T valid rows for each recording")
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
            z=(rows[6], xt[..., _YAW]),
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
            for i, coef in enumerate(x for group in _phi_p_phi_coefficients(*f[:4]) for x in group):
                o[7 + i] = coef
        return out

    def filter_prepared(self, prep: PreparedBatch, *, with_nll: bool = False) -> dict:
        """Run the filter with this model's noise on a :meth:`prepare`-d batch."""
        if prep.config != self.config or prep.params != self.params:
            raise ValueError("batch was prepared with other parameters or configuration")
        lens, order = prep.lens, prep.order
        lens_sorted = lens[order]
        n_t = prep.z[0].shape[0]
        active = np.searchsorted(-lens_sorted, -np.arange(n_t), side="left")  # (T,)
        out = _kf_loop(prep.phi, prep.u, prep.z, active, self.noise, with_nll, lens_sorted, prep.w)

        def back(a: np.ndarray) -> np.ndarray:  # (T, B) sorted → (B, T) in input order
            return a.T if prep.identity else a.T[np.argsort(order)]

        res = {
            "beta": back(out["s1"]),
            "yaw_rate": back(out["s2"]),
            "var_beta": back(out["p11"]),
            "cov": back(out["p12"]),
            "var_yaw_rate": back(out["p22"]),
            "beta_measured": np.array(back(prep.z[0])),
            "n": lens,
        }
        if with_nll:
            res["nll_sum"] = back((out["nll"] + np.log(2 * np.pi) * lens_sorted)[None, :])[:, 0]
        pad = np.arange(n_t)[None, :] >= lens[:, None]
        res["beta_measured"][pad] = np.nan
        return res

    @staticmethod
    def pad(recordings: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Stack recordings' inputs (N_i, 9) into a zero-padded (B, T, 9) and lengths."""
        arrays = [np.asarray(a, dtype=np.float64) for a in recordings]
        for i, a in enumerate(arrays):
            if a.ndim != 2 or a.shape[1] != N_INPUTS or len(a) == 0:
                raise ValueError(f"recording {i}: inputs must have shape (N>0, {N_INPUTS})")
        lens = np.array([len(a) for a in arrays])
        padded = np.zeros((len(arrays), lens.max(), N_INPUTS))
        for i, a in enumerate(arrays):
            padded[i, : len(a)] = a
        return padded, lens

    @staticmethod
    def outputs(res: dict) -> list[Vmm2Output]:
        """Split a :meth:`filter_batch` result into one :class:`Vmm2Output` per recording."""
        return [
            Vmm2Output(
                beta=res["beta"][i, :n].copy(),
                yaw_rate=res["yaw_rate"][i, :n].copy(),
                var_beta=res["var_beta"][i, :n].copy(),
                var_yaw_rate=res["var_yaw_rate"][i, :n].copy(),
                cov_beta_yaw_rate=res["cov"][i, :n].copy(),
                beta_measured=res["beta_measured"][i, :n].copy(),
                nll=float(res["nll_sum"][i] / n) if "nll_sum" in res else float("nan"),
            )
            for i, n in enumerate(res["n"])
        ]

    def run_batch(self, recordings: Sequence[np.ndarray]) -> list[Vmm2Output]:
        """Filter many recordings' inputs (each (N_i, 9)) at once; one output per recording."""
        if not len(recordings):
            return []
        padded, lens = self.pad(recordings)
        return self.outputs(self.filter_batch(padded, lens, with_nll=True))

    def run(self, inputs: np.ndarray) -> Vmm2Output:
        """Filter one recording's inputs (N, 9)."""
        return self.run_batch([inputs])[0]

    def stream(self) -> Vmm2Stream:
        """A fresh one-sample-at-a-time filter with this model's numbers."""
        return Vmm2Stream(self)

    # ---- persistence
    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "vehicle_params": self.params.to_dict(),
            "config": asdict(self.config),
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
        if data.get("format") != FORMAT:
            raise UahlError(f"{source}: not a VMM-2 model file (format {data.get('format')!r})")
        try:
            noise = data["noise"]
            return cls(
                VehicleParams.from_dict(data["vehicle_params"], source=source),
                Vmm2Noise(
                    q=tuple(noise["q"]),
                    r=tuple(noise["r"]),
                    p0=tuple(noise["p0"]),
                    procedure=noise.get("procedure", {}),
                ),
                Vmm2Config(**data["config"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise UahlError(f"{source}: invalid VMM-2 model file: {exc}") from exc

    @classmethod
    def load(cls, path: str | os.PathLike) -> Vmm2:
        return cls.from_dict(read_json(path, what="VMM-2 model"), source=str(path))


class Vmm2Stream:
    """One-sample-at-a-time VMM-2 for the streaming sensor; floats and :mod:`math` only.

    ``update(sample)`` takes one CAN sample (9 SI values, SPEC order) and returns
    (β_vm2, ψ̇_vm2, δ_vm2 = P_ββ). It gives the same numbers as :meth:`Vmm2.run`.
    """

    __slots__ = (
        "_k", "_dt", "_vmin", "_lr_l", "_inv_l", "_inv_rs", "_ss_a", "_ss_lr", "_paper",
        "_q", "_r", "_p0", "s1", "s2", "p11", "p12", "p22", "started",
    )  # fmt: skip

    def __init__(self, model: Vmm2) -> None:
        p, cfg = model.params, model.config
        self._k = _model_constants(p)
        self._dt, self._vmin = cfg.dt, cfg.v_min
        self._lr_l, self._inv_l, self._inv_rs = (
            p.lr / p.wheelbase,
            1.0 / p.wheelbase,
            (1.0 / p.steering_ratio),
        )
        self._ss_lr = p.lr
        self._ss_a = p.mass * p.lf / (p.wheelbase * p.cornering_stiffness_rear)
        self._paper = cfg.measurement == "paper"
        self._q, self._r, self._p0 = model.noise.q, model.noise.r, model.noise.p0
        self.reset()

    def reset(self) -> None:
        self.s1 = self.s2 = self.p11 = self.p12 = self.p22 = 0.0
        self.started = False

    def update(self, sample) -> tuple[float, float, float]:
        fl, fr, rl, rr = sample[_FL], sample[_FR], sample[_RL], sample[_RR]
        v = 0.25 * (fl + fr + rl + rr)
        yaw = sample[_YAW]
        theta = sample[_SW] * self._inv_rs
        fast = v >= self._vmin
        if self._paper:
            z1 = math.atan(0.5 * (fr - fl + rr - rl) / v) if v > _VX_MIN_PAPER else 0.0
        elif fast:
            z1 = self._ss_lr * yaw / v - self._ss_a * sample[_AY]
        else:
            z1 = math.atan(self._lr_l * math.tan(theta))
        if not self.started:
            self.started = True
            out = _kf_update(z1, yaw, *self._p0, z1, yaw, *self._r)
        else:
            if fast:
                f11, f12, f21, f22, g1, g2 = _zoh_scalar(v, self._k, self._dt)
                u1, u2 = g1 * theta, g2 * theta
            else:
                f11 = f12 = f21 = f22 = 0.0
                tan_a = math.tan(theta)
                u1, u2 = math.atan(self._lr_l * tan_a), v * tan_a * self._inv_l
            out = _kf_step(
                self.s1, self.s2, self.p11, self.p12, self.p22,
                f11, f12, f21, f22, u1, u2, z1, yaw, self._q, self._r,
            )  # fmt: skip
        self.s1, self.s2, self.p11, self.p12, self.p22 = out[:5]
        return self.s1, self.s2, self.p11
