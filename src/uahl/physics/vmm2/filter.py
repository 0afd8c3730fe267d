"""The reference Kalman filter of VMM-2: predict and update for a 2-state, 2-measurement
linear model with H = I, written out entry by entry (FilterPy's ``kalman_filter.py``
notation in the comments: x state, P covariance, F = Φ, u = Γθ_A, z, R, Q).

Only + − × ÷, so the same functions run on Python floats (the streaming sensor, one
sample at a time) and on numpy arrays (many recordings at once). The fast batched
kernel (:mod:`uahl.physics.vmm2.kernel`) and :class:`~uahl.physics.vmm2.Vmm2Stream` are
tested against these two functions, and these against FilterPy's ``KalmanFilter``.

Symmetric 2×2 matrices are passed as their entries (11, 12, 22). The update is the Joseph
form P⁺ = (I−K)P⁻(I−K)ᵀ + K R Kᵀ (numerically safe, as FilterPy's ``update``).
"""

from __future__ import annotations

from typing import NamedTuple


class Prior(NamedTuple):
    """Predicted state x⁻ and covariance P⁻."""

    x1: float
    x2: float
    p11: float
    p12: float
    p22: float


class Posterior(NamedTuple):
    """Updated state x⁺, covariance P⁺, and the innovation's det S and yᵀS⁻¹y (for the NLL)."""

    x1: float
    x2: float
    p11: float
    p12: float
    p22: float
    det_s: float
    mahalanobis2: float


def predict(x1, x2, p11, p12, p22, f11, f12, f21, f22, u1, u2, q) -> Prior:
    """Prediction through Φ = [[f11, f12], [f21, f22]] with input term u and noise Q."""
    q11, q12, q22 = q
    # x = F x + u
    n1 = f11 * x1 + f12 * x2 + u1
    n2 = f21 * x1 + f22 * x2 + u2
    # P = F P F' + Q   (M = F P first)
    m11 = f11 * p11 + f12 * p12
    m12 = f11 * p12 + f12 * p22
    m21 = f21 * p11 + f22 * p12
    m22 = f21 * p12 + f22 * p22
    a11 = m11 * f11 + m12 * f12 + q11
    a12 = m11 * f21 + m12 * f22 + q12
    a22 = m21 * f21 + m22 * f22 + q22
    return Prior(n1, n2, a11, a12, a22)


def update(x1, x2, a11, a12, a22, z1, z2, r) -> Posterior:
    """Joseph-form update of the prior (x, A = P⁻) with the measurement z (H = I)."""
    r11, r12, r22 = r
    # S = H P H' + R
    s11, s12, s22 = a11 + r11, a12 + r12, a22 + r22
    # S⁻¹ = adj(S) / det S
    det = s11 * s22 - s12 * s12
    i11, i12, i22 = s22 / det, -s12 / det, s11 / det
    # K = P H' S⁻¹
    k11 = a11 * i11 + a12 * i12
    k12 = a11 * i12 + a12 * i22
    k21 = a12 * i11 + a22 * i12
    k22 = a12 * i12 + a22 * i22
    # y = z − H x
    y1, y2 = z1 - x1, z2 - x2
    # yᵀ S⁻¹ y, the innovation's squared Mahalanobis length
    quad = y1 * (i11 * y1 + i12 * y2) + y2 * (i12 * y1 + i22 * y2)
    # x = x + K y
    n1 = x1 + k11 * y1 + k12 * y2
    n2 = x2 + k21 * y1 + k22 * y2
    # P = (I − K H) P (I − K H)' + K R K'   (C = I − K, T = C P, W = K R)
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
    return Posterior(n1, n2, p11, p12, p22, det, quad)


def step(x1, x2, p11, p12, p22, f11, f12, f21, f22, u1, u2, z1, z2, q, r) -> Posterior:
    """One predict + update: the filter's step from sample t−1 to sample t."""
    return update(*predict(x1, x2, p11, p12, p22, f11, f12, f21, f22, u1, u2, q), z1, z2, r)


def first(z1, z2, p0, r) -> Posterior:
    """The first sample: the prior is its own measurement with covariance P0, then update."""
    return update(z1, z2, *p0, z1, z2, r)
