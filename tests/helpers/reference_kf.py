"""Reference runs of VMM-2's filter, independent of its batched kernel and its stream.

* :func:`filterpy_run` — FilterPy's ``KalmanFilter`` (predict with F = Φ, B = I, u = Γθ_A;
  the Joseph-form update) on the same Φ, u, z, Q, R, P0 as the model.
* :func:`reference_run` — :mod:`uahl.physics.vmm2.filter` (``first``, ``step``) sample by
  sample on Python floats.

Used by tests/test_physics_vmm.py and bench/bench_vmm2.py.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from uahl.physics.vmm2 import Vmm2, Vmm2Noise
from uahl.physics.vmm2 import filter as kf
from uahl.signals import I_YAW_RATE


class ReferenceRun(NamedTuple):
    states: np.ndarray
    """(N, 2): β, ψ̇ after each update."""
    covs: np.ndarray
    """(N, 2, 2): P after each update."""
    nll: float
    """Mean innovation negative log-likelihood per sample (nats)."""
    nis: np.ndarray | None = None
    """(N,): normalised innovation squared yᵀS⁻¹y of each update (reference_run only)."""


def _per_sample(model: Vmm2, x: np.ndarray):
    z1 = model.measurement(x)
    return z1, x[:, I_YAW_RATE], model.transition(x)


def filterpy_run(model: Vmm2, x: np.ndarray) -> ReferenceRun:
    """FilterPy's KalmanFilter over one recording's inputs (N, 9)."""
    from filterpy.kalman import KalmanFilter

    z1, z2, (f11, f12, f21, f22, u1, u2) = _per_sample(model, x)
    kf_ = KalmanFilter(dim_x=2, dim_z=2, dim_u=2)
    kf_.H = np.eye(2)
    kf_.Q, kf_.R = Vmm2Noise.matrix(model.noise.q), Vmm2Noise.matrix(model.noise.r)
    kf_.x = np.array([[z1[0]], [z2[0]]])
    kf_.P = Vmm2Noise.matrix(model.noise.p0)
    states, covs, loglik = [], [], 0.0
    for t in range(len(x)):
        if t > 0:
            kf_.predict(
                u=np.array([[u1[t]], [u2[t]]]),
                B=np.eye(2),
                F=np.array([[f11[t], f12[t]], [f21[t], f22[t]]]),
            )
        kf_.update(np.array([[z1[t]], [z2[t]]]))
        states.append(kf_.x.ravel().copy())
        covs.append(kf_.P.copy())
        loglik += kf_.log_likelihood
    return ReferenceRun(np.array(states), np.array(covs), -loglik / len(x))


def reference_run(model: Vmm2, x: np.ndarray) -> ReferenceRun:
    """:func:`uahl.physics.vmm2.filter.step` sample by sample on floats."""
    z1, z2, phi_u = _per_sample(model, x)
    rows = [a.tolist() for a in (z1, z2, *phi_u)]
    q, r = model.noise.q, model.noise.r
    post = kf.first(rows[0][0], rows[1][0], model.noise.p0, r)
    out = [post]
    for t in range(1, len(x)):
        f11, f12, f21, f22, u1, u2 = (rows[i][t] for i in range(2, 8))
        post = kf.step(*post[:5], f11, f12, f21, f22, u1, u2, rows[0][t], rows[1][t], q, r)
        out.append(post)
    a = np.array(out)
    covs = np.stack([a[:, 2], a[:, 3], a[:, 3], a[:, 4]], axis=1).reshape(-1, 2, 2)
    nll = float(np.sum(0.5 * (np.log(a[:, 5]) + a[:, 6]) + np.log(2 * np.pi)) / len(x))
    return ReferenceRun(a[:, :2], covs, nll, a[:, 6])
