"""A tiny independent linear single-track simulator for the physics tests.

Independent of :mod:`uahl.physics.vmm2` on purpose: it integrates the continuous model
with classical RK4 at 1 kHz (no matrix exponential) and writes onboard-like signals in
SI, in the channel order of uahl.signals, so that filters and identification can be
checked against data whose parameters are known.
"""

from __future__ import annotations

import numpy as np

from uahl.physics.params import VehicleParams
from uahl.signals import IDX

DT = 0.02


def _rhs(beta, r, v, delta, p: VehicleParams):
    m, iz, lf, lr = p.mass, p.yaw_inertia, p.lf, p.lr
    cf, cr = p.cornering_stiffness_front, p.cornering_stiffness_rear
    alpha_f = delta - beta - lf * r / v
    alpha_r = -beta + lr * r / v
    fy_f, fy_r = cf * alpha_f, cr * alpha_r
    beta_dot = (fy_f + fy_r) / (m * v) - r
    r_dot = (lf * fy_f - lr * fy_r) / iz
    return beta_dot, r_dot


def simulate(
    params: VehicleParams,
    speed: np.ndarray,
    road_wheel_angle: np.ndarray,
    *,
    seed: int = 0,
    yaw_noise: float = 0.002,
    ay_noise: float = 0.05,
    wheel_noise: float = 0.02,
    steer_offset: float = 0.0,
    substeps: int = 10,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inputs (N, 9), true β (N,) and true ψ̇ (N,); input held constant over each sample."""
    rng = np.random.default_rng(seed)
    n = len(speed)
    beta = np.zeros(n)
    yaw = np.zeros(n)
    ay = np.zeros(n)
    b, r = 0.0, 0.0
    h = DT / substeps
    for i in range(n):
        v, d = max(speed[i], 0.5), road_wheel_angle[i]
        if i > 0:
            for _ in range(substeps):
                k1 = _rhs(b, r, v, d, params)
                k2 = _rhs(b + h / 2 * k1[0], r + h / 2 * k1[1], v, d, params)
                k3 = _rhs(b + h / 2 * k2[0], r + h / 2 * k2[1], v, d, params)
                k4 = _rhs(b + h * k3[0], r + h * k3[1], v, d, params)
                b += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
                r += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        beta[i], yaw[i] = b, r
        ay[i] = v * (_rhs(b, r, v, d, params)[0] + r)
    x = np.zeros((n, 9))
    x[:, IDX["speedometer"]] = speed * 1.05 + 0.5
    x[:, IDX["steering_wheel_angle"]] = road_wheel_angle * params.steering_ratio + steer_offset
    x[:, IDX["yaw_rate"]] = yaw + rng.normal(0, yaw_noise, n)
    x[:, IDX["lateral_acceleration"]] = ay + rng.normal(0, ay_noise, n)
    vx = speed * np.cos(beta)
    vy = speed * np.sin(beta)
    tf, tr = params.track_front, params.track_rear
    for key, sign in (("fl", -1), ("fr", 1)):
        x[:, IDX[f"wheel_speed_{key}"]] = (vx + sign * yaw * tf / 2) * np.cos(road_wheel_angle) + (
            vy + params.lf * yaw
        ) * np.sin(road_wheel_angle)
    for key, sign in (("rl", -1), ("rr", 1)):
        x[:, IDX[f"wheel_speed_{key}"]] = vx + sign * yaw * tr / 2
    for key in ("fl", "fr", "rl", "rr"):
        x[:, IDX[f"wheel_speed_{key}"]] += rng.normal(0, wheel_noise, n)
    return x, beta, yaw


def random_drive(
    params: VehicleParams, n: int, *, seed: int, v_range=(3.0, 25.0), max_ay: float = 4.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random smooth drive: speed and steering from low-passed noise, |a_y| ≲ max_ay."""
    rng = np.random.default_rng(seed)

    def smooth(scale_s: float) -> np.ndarray:
        white = rng.normal(size=n)
        k = np.exp(-np.arange(int(5 * scale_s / DT)) * DT / scale_s)
        # twice: a smooth (differentiable) signal, like a driver's steering
        out = np.convolve(np.convolve(white, k, mode="same"), k, mode="same")
        return out / max(np.std(out), 1e-9)

    speed = np.interp(np.tanh(smooth(8.0) / 1.5), [-1, 1], v_range)
    curvature = smooth(1.5) * 0.5 * max_ay / np.maximum(speed, 1.0) ** 2
    curvature = np.clip(curvature, -0.05, 0.05)
    delta = np.arctan(params.wheelbase * curvature) + params.understeer_gradient() * (
        speed**2 * curvature
    )
    return simulate(params, speed, delta, seed=seed + 1)


def load_real_sample(path) -> tuple[np.ndarray, np.ndarray]:
    """The ReV-StED sample as (inputs (N, 9) SI, β (N,) rad), via uahl.data.io when it exists."""
    try:
        from uahl.data.io import read_recording
    except ImportError:
        read_recording = None
    if read_recording is not None:
        rec = read_recording(path)
        return rec.inputs, rec.target
    import pandas as pd

    from uahl import signals

    frame = pd.read_csv(path)

    def column(ch) -> np.ndarray:
        name = next(n for n in ch.revsted_names if n in frame.columns)
        return ch.file_to_si(frame[name].to_numpy(np.float64))

    inputs = np.column_stack([column(ch) for ch in signals.INPUT_CHANNELS])
    return inputs, column(signals.TARGET)
