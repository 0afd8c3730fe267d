"""The batched time loop of VMM-2: the reference filter (:mod:`.filter`) for many
recordings at once, vectorised across recordings and looping over time only.

Arrays are time-major (T, B), recordings sorted longest first so that the recordings
still running at step t are a prefix ``[:active[t]]``. Fewer than :data:`SMALL_BATCH`
recordings run :func:`.filter.step` on Python floats, one recording after the other
(numpy's dispatch costs more than it saves there). With a diagonal R, the vectorised loop
uses an equivalent rearrangement of the same update, written for few numpy calls
(:func:`_loop_diagonal_r`); it agrees with :func:`.filter.step` to rounding (tested).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from uahl.physics.vmm2 import filter as kf
from uahl.physics.vmm2.config import Vmm2Noise

SMALL_BATCH = 8  # below this many recordings the float loop beats numpy's dispatch cost
_BUFFERS = (
    "x1 x2 a11 a12 a22 s11 s22 det inv i11 j12 i22 c11 c22 k11 k12 k21 k22 "
    "y1 y2 t11 t12 t21 t22 tmp q11 q12 q22 r11 r22 one"
).split()


class LoopResult(NamedTuple):
    """Posterior means and covariances (T, B) in the sorted order, and Σ ½(log det S + yᵀS⁻¹y)."""

    s1: np.ndarray
    s2: np.ndarray
    p11: np.ndarray
    p12: np.ndarray
    p22: np.ndarray
    nll: np.ndarray


def phi_p_phi_coefficients(f11, f12, f21, f22):
    """Coefficients of Φ P Φᵀ in (p11, p12, p22), per entry (11, 12, 22)."""
    return (
        (f11 * f11, 2.0 * f11 * f12, f12 * f12),
        (f11 * f21, f11 * f22 + f12 * f21, f12 * f22),
        (f21 * f21, 2.0 * f21 * f22, f22 * f22),
    )


def run_loop(
    phi, u, z, active, noise: Vmm2Noise, with_nll: bool, lens_sorted: np.ndarray, w=None
) -> LoopResult:
    """Filter (T, B) arrays Φ (4), u (2), z (2); ``active[t]`` recordings run at step t."""
    n_rec = z[0].shape[1]
    if n_rec < SMALL_BATCH:
        return _loop_floats(phi, u, z, lens_sorted, noise, with_nll)
    if noise.r[1] != 0.0:  # correlated measurement noise: the reference step, vectorised
        return _loop_reference(phi, u, z, active, noise)
    return _loop_diagonal_r(phi, u, z, active, noise, with_nll, w)


def _loop_floats(phi, u, z, lens_sorted, noise: Vmm2Noise, with_nll: bool) -> LoopResult:
    """The time loop for a few recordings: :func:`.filter.step` on Python floats."""
    n_t, n_rec = z[0].shape
    out = np.full((5, n_t, n_rec), np.nan)
    nll = np.zeros(n_rec)
    q, r = noise.q, noise.r
    for b in range(n_rec):
        n = int(lens_sorted[b])
        f11, f12, f21, f22, u1, u2, z1, z2 = (a[:n, b].tolist() for a in (*phi, *u, *z))
        s1, s2, p11, p12, p22, det, quad = kf.first(z1[0], z2[0], noise.p0, r)
        acc = 0.5 * (math.log(det) + quad)
        rows = [(s1, s2, p11, p12, p22)]
        for t in range(1, n):
            s1, s2, p11, p12, p22, det, quad = kf.step(
                s1, s2, p11, p12, p22,
                f11[t], f12[t], f21[t], f22[t], u1[t], u2[t], z1[t], z2[t], q, r,
            )  # fmt: skip
            if with_nll:
                acc += 0.5 * (math.log(det) + quad)
            rows.append((s1, s2, p11, p12, p22))
        out[:, :n, b] = np.array(rows).T
        nll[b] = acc
    return LoopResult(*out, nll)


def _first_vectorised(z, noise: Vmm2Noise, out: np.ndarray):
    """Step t = 0 for every recording; writes out[:, 0] and returns (posterior, nll)."""
    n_rec = z[0].shape[1]
    p0 = tuple(np.full(n_rec, c) for c in noise.p0)
    first = kf.first(z[0][0], z[1][0], p0, noise.r)
    out[:, 0] = first[:5]
    return first, 0.5 * (np.log(first.det_s) + first.mahalanobis2)


def _loop_reference(phi, u, z, active, noise: Vmm2Noise) -> LoopResult:
    """:func:`.filter.step` on the active prefix of every step (any R)."""
    f11, f12, f21, f22 = phi
    u1, u2 = u
    z1, z2 = z
    n_t, n_rec = z1.shape
    out = np.full((5, n_t, n_rec), np.nan)
    first, nll = _first_vectorised(z, noise, out)
    s1, s2, p11, p12, p22 = first[:5]
    for t in range(1, n_t):
        k = active[t]
        s1, s2, p11, p12, p22, det, quad = kf.step(
            s1[:k], s2[:k], p11[:k], p12[:k], p22[:k],
            f11[t, :k], f12[t, :k], f21[t, :k], f22[t, :k], u1[t, :k], u2[t, :k],
            z1[t, :k], z2[t, :k], noise.q, noise.r,
        )  # fmt: skip
        nll[:k] += 0.5 * (np.log(det) + quad)
        out[:, t, :k] = s1, s2, p11, p12, p22
    return LoopResult(*out, nll)


def _buffers(noise: Vmm2Noise, n_rec: int) -> np.ndarray:
    """Preallocated work rows (one per name in :data:`_BUFFERS`), constants filled in."""
    buf = np.empty((len(_BUFFERS), n_rec))
    for name, val in (("q11", 0), ("q12", 1), ("q22", 2)):
        buf[_BUFFERS.index(name)] = noise.q[val]
    buf[_BUFFERS.index("r11")], buf[_BUFFERS.index("r22")] = noise.r[0], noise.r[2]
    buf[_BUFFERS.index("one")] = 1.0
    return buf


def _step_inputs(t: int, k: int, n_rec: int, phi, u, z, w) -> tuple:
    """Row t of Φ, u, z and the Φ P Φᵀ coefficients, for the first k recordings."""
    if k == n_rec:
        return tuple(a[t] for a in (*phi, *u, *z, *w[0], *w[1], *w[2]))
    return tuple(a[t, :k] for a in (*phi, *u, *z, *w[0], *w[1], *w[2]))


def _loop_diagonal_r(phi, u, z, active, noise: Vmm2Noise, with_nll: bool, w) -> LoopResult:
    """The vectorised time loop for a diagonal R, written for few numpy calls.

    Each numpy call on a few hundred values costs about 1 µs of dispatch, whatever the
    arithmetic, so every operation writes into a preallocated buffer (``out=``),
    constants are arrays (Python floats cost more), Φ P Φᵀ uses per-step coefficients
    computed for all steps at once, and with a diagonal R the gain comes as
    K = I − R S⁻¹ (= A S⁻¹ since S = A + R), which also gives the Joseph factor
    I − K = R S⁻¹ directly.
    """
    n_t, n_rec = z[0].shape
    out = np.full((5, n_t, n_rec), np.nan)
    first, nll = _first_vectorised(z, noise, out)
    w = phi_p_phi_coefficients(*phi) if w is None else w
    state_all = np.array(first[:5])  # rows s1, s2, p11, p12, p22
    buf_all = _buffers(noise, n_rec)
    k_prev = -1
    for t in range(1, n_t):
        k = active[t]
        if k != k_prev:  # (re)bind buffer views; shrinks when recordings end
            state, buf = tuple(state_all[:, :k]), tuple(buf_all[:, :k])
            k_prev = k
        row = _step_inputs(t, k, n_rec, phi, u, z, w)
        _predict_into(state, buf, row)
        _update_into(state, buf, row)
        if with_nll:  # 2·NLL increment − log 2π: log det S + yᵀ S⁻¹ y
            x1, x2, a11, a12, a22, s11, s22, det, inv, i11, j12, i22 = buf[:12]
            y1, y2 = buf[18:20]
            quad = y1 * (i11 * y1 - j12 * y2) + y2 * (i22 * y2 - j12 * y1)
            nll[:k] += 0.5 * (np.log(det) + quad)
        out[:, t, :k] = state_all[:, :k]
    return LoopResult(*out, nll)


def _predict_into(state, buf, row) -> None:
    """x = Φ s + u, A = Φ P Φᵀ + Q into the buffers x1, x2, a11, a12, a22."""
    mul, add = np.multiply, np.add
    s1, s2, p11, p12, p22 = state
    x1, x2, a11, a12, a22 = buf[:5]
    tmp, q11, q12, q22 = buf[24:28]
    g11, g12, g21, g22, v1, v2, _m1, _m2, wa1, wa2, wa3, wb1, wb2, wb3, wc1, wc2, wc3 = row
    # x = F x + u
    mul(g11, s1, out=x1), mul(g12, s2, out=tmp), add(x1, tmp, out=x1), add(x1, v1, out=x1)
    mul(g21, s1, out=x2), mul(g22, s2, out=tmp), add(x2, tmp, out=x2), add(x2, v2, out=x2)
    # P = F P F' + Q = W1·p11 + W2·p12 + W3·p22 + Q entrywise (P symmetric)
    mul(wa1, p11, out=a11), mul(wa2, p12, out=tmp), add(a11, tmp, out=a11)
    mul(wa3, p22, out=tmp), add(a11, tmp, out=a11), add(a11, q11, out=a11)
    mul(wb1, p11, out=a12), mul(wb2, p12, out=tmp), add(a12, tmp, out=a12)
    mul(wb3, p22, out=tmp), add(a12, tmp, out=a12), add(a12, q12, out=a12)
    mul(wc1, p11, out=a22), mul(wc2, p12, out=tmp), add(a22, tmp, out=a22)
    mul(wc3, p22, out=tmp), add(a22, tmp, out=a22), add(a22, q22, out=a22)


def _update_into(state, buf, row) -> None:
    """Joseph update with diagonal R of the prior in the buffers, written into ``state``."""
    mul, add, sub, rec = np.multiply, np.add, np.subtract, np.reciprocal
    s1, s2, p11, p12, p22 = state
    (x1, x2, a11, a12, a22, s11, s22, det, inv, i11, j12, i22, c11, c22, k11, k12,
     k21, k22, y1, y2, t11, t12, t21, t22, tmp, _q11, _q12, _q22, r11, r22, one) = buf  # fmt: skip
    m1, m2 = row[6:8]
    # S = A + R, S⁻¹ = [[i11, −j12], [−j12, i22]]
    add(a11, r11, out=s11), add(a22, r22, out=s22)
    mul(s11, s22, out=det), mul(a12, a12, out=tmp), sub(det, tmp, out=det), rec(det, out=inv)
    mul(s22, inv, out=i11), mul(a12, inv, out=j12), mul(s11, inv, out=i22)
    # I − K = R S⁻¹ = [[c11, −k12], [−k21, c22]];  K = [[1 − c11, k12], [k21, 1 − c22]]
    mul(r11, i11, out=c11), mul(r22, i22, out=c22)
    mul(r11, j12, out=k12), mul(r22, j12, out=k21)
    sub(one, c11, out=k11), sub(one, c22, out=k22)
    # y = z − x;  x = x + K y
    sub(m1, x1, out=y1), sub(m2, x2, out=y2)
    mul(k11, y1, out=s1), add(s1, x1, out=s1), mul(k12, y2, out=tmp), add(s1, tmp, out=s1)
    mul(k21, y1, out=s2), add(s2, x2, out=s2), mul(k22, y2, out=tmp), add(s2, tmp, out=s2)
    # P = (I − K) A (I − K)' + K R K'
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
