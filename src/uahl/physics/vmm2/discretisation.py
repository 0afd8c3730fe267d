"""Exact zero-order-hold discretisation of the linear single-track model (VMM-2's process).

State s = [β, ψ̇], input θ_A, the linear single-track model

    A(v) = [[−(C_f+C_r)/(m v),      (C_r l_r − C_f l_f)/(m v²) − 1],
            [(C_r l_r − C_f l_f)/I_z, −(C_f l_f² + C_r l_r²)/(I_z v)]],
    B(v) = [C_f/(m v), C_f l_f/I_z]ᵀ,

discretised exactly at every step: Φ = e^{A h}, Γ = ∫₀ʰ e^{Aτ} dτ B. For a 2×2 matrix both
have a closed form (Cayley-Hamilton, see :func:`zoh`), which is what makes the filter fast
enough to batch; the tests cross-check it against ``scipy.linalg.expm``. Kept apart from
the filter as FilterPy keeps ``common/discretization.py`` apart from its Kalman filter.
"""

from __future__ import annotations

import math

import numpy as np

from uahl.physics.params import VehicleParams

_Z_TAYLOR = 0.1  # |q h|² below which cosh/sinhc come from their Taylor polynomials
# Taylor coefficients in z, highest power first (Horner): cosh √z = Σ zᵏ/(2k)!,
# sinh √z/√z = Σ zᵏ/(2k+1)!; degree 7: truncation < 0.1⁸/16! ≈ 5e-22 for |z| ≤ 0.1.
_C_TAYLOR = tuple(1.0 / math.factorial(2 * k) for k in range(7, -1, -1))
_S_TAYLOR = tuple(1.0 / math.factorial(2 * k + 1) for k in range(7, -1, -1))
_DET_TOL = 1e-4  # |det(A)|·h² below which Γ's closed form loses digits → series


def model_constants(p: VehicleParams) -> tuple[float, ...]:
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
    c11, c12, a21, c22, cb1, b2 = model_constants(params)
    a = np.empty(v.shape + (2, 2))
    a[..., 0, 0], a[..., 0, 1] = c11 / v, c12 / v**2 - 1.0
    a[..., 1, 0], a[..., 1, 1] = a21, c22 / v
    b = np.empty(v.shape + (2,))
    b[..., 0], b[..., 1] = cb1 / v, b2
    return a, b


def psi_series(a11, a12, a21, a22, h, terms: int = 30):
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
    c11, c12, a21, c22, cb1, b2 = model_constants(params)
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
    ch, shc = _cosh_sinhc(q2 * (dt * dt))
    # Φ = e^{μh} [cosh(qh) I + h sinhc N]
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
    psi11, psi12, psi21, psi22 = _psi(mu, q2, n11, a11, a12, a21, a22, e, ch, shc, dt)
    # Γ = Ψ B
    g1 = psi11 * b1
    g1 += psi12 * b2
    g2 = psi21 * b1
    g2 += psi22 * b2
    return f11, f12, f21, f22, g1, g2


def _cosh_sinhc(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """C(z) = cosh √z and S(z) = sinh √z / √z, elementwise (cos/sinc of √−z for z < 0).

    Both are entire in z = q²h². |z| is small at 50 Hz (< 0.06 for the Smart above
    2 m/s), where a degree-7 Taylor polynomial is exact to rounding and cheaper than cos,
    sin, sqrt; larger |z| (other vehicles, low v_min, low rates) get the closed forms.
    """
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
    return ch, shc


def _psi(mu, q2, n11, a11, a12, a21, a22, e, ch, shc, dt: float):
    """Ψ = ∫₀ʰ e^{Aτ}dτ = E0 I + E1 N (closed form; the series where det A ≈ 0)."""
    # det A = μ² − q²
    det = mu * mu
    det -= q2
    bad = np.flatnonzero(np.abs(det) * (dt * dt) < _DET_TOL)
    if bad.size:
        det.flat[bad] = 1.0
    # E0 = [e^{μh}(μ cosh qh − q² h sinhc) − μ] / det A
    e0 = mu * ch
    e0 -= q2 * shc * dt
    e0 *= e
    e0 -= mu
    e0 /= det
    # E1 = [e^{μh}(μ h sinhc − cosh qh) + 1] / det A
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
        s11, s12, s21, s22 = psi_series(
            a11.flat[bad], a12.flat[bad], a21 + 0 * a11.flat[bad], a22.flat[bad], dt
        )
        psi11.flat[bad], psi12.flat[bad], psi21.flat[bad], psi22.flat[bad] = s11, s12, s21, s22
    return psi11, psi12, psi21, psi22


def zoh_scalar(v: float, k: tuple[float, ...], dt: float):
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
        psi11, psi12, psi21, psi22 = psi_series(a11, a12, a21, a22, dt)
    else:
        e0 = (e * (mu * ch - q2 * dt * shc) - mu) / det
        e1 = (e * (mu * dt * shc - ch) + 1.0) / det
        psi11, psi12, psi21, psi22 = e0 + e1 * n11, e1 * a12, e1 * a21, e0 - e1 * n11
    return f11, f12, f21, f22, psi11 * b1 + psi12 * b2, psi21 * b1 + psi22 * b2
