"""Drivers: five profiles, pure-pursuit steering and PI speed control, vectorised.

The driver acts at the CAN rate (50 Hz); the steering wheel then follows its command at
the integration rate through the driver's steering-rate limit. Pure pursuit (facts file):
``δ = atan(2 l sin α / L_d)`` with look-ahead ``L_d = max(L_min, T_p v)``, multiplied by
``1 + K_us v² / l`` because a trained test driver knows that the car understeers. The
command reaches the wheel after the driver's reaction delay (a ring buffer of commands).

Speed control: ``F = m (k_p e + k_i ∫e)`` on the error to the reference speed read at
the preview point, split into driven-axle torque (power- and traction-limited by the
vehicle) and brake pressure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from uahl.config import Config, Constraints, Interval, positive
from uahl.signals import DEG, G
from uahl.simulate.config import SimVehicle


@dataclass(frozen=True)
class DriverProfile(Config):
    """One test driver. ``aggressiveness`` is the share of μ g the driver aims for."""

    name: str
    aggressiveness: float
    preview_time: float
    """T_p, s: look-ahead time of pure pursuit."""
    min_preview: float
    """L_min, m."""
    reaction_delay: float
    """s, from seeing to steering."""
    steer_rate_limit: float
    """rad/s at the steering wheel."""
    speed_gain: float
    """k_p, 1/s."""
    max_decel: float
    """The hardest braking the driver asks for, in units of μ g."""
    steering_noise: float
    """σ of the driver's slow steering wander, rad at the steering wheel."""

    _constraints: ClassVar[Constraints] = {
        "name": [str],
        **{name: [positive()] for name in ("aggressiveness", "preview_time", "min_preview",
                                            "steer_rate_limit", "speed_gain", "max_decel")},
        "reaction_delay": [Interval(float, 0.0, 0.5)],
        "steering_noise": [Interval(float, 0.0, None)],
    }  # fmt: skip


#: Five test drivers from calm to racer (facts file: rate limit 500–800 °/s, reaction
#: delay 0.1–0.3 s; aggressiveness spans everyday to at-the-limit test driving).
DRIVERS: dict[str, DriverProfile] = {
    d.name: d
    for d in (
        DriverProfile("driver_1_calm", 0.55, 1.3, 5.0, 0.28, 450 * DEG, 0.5, 0.45, 1.2 * DEG),
        DriverProfile("driver_2_smooth", 0.65, 1.1, 4.5, 0.22, 550 * DEG, 0.6, 0.6, 0.9 * DEG),
        DriverProfile("driver_3_normal", 0.75, 0.95, 4.0, 0.18, 650 * DEG, 0.7, 0.75, 0.8 * DEG),
        DriverProfile("driver_4_sporty", 0.85, 0.8, 4.0, 0.14, 750 * DEG, 0.8, 0.9, 0.6 * DEG),
        DriverProfile("driver_5_racer", 0.95, 0.7, 4.0, 0.11, 850 * DEG, 0.9, 1.0, 0.5 * DEG),
    )
}


def pure_pursuit(
    x: np.ndarray,
    y: np.ndarray,
    psi: np.ndarray,
    speed: np.ndarray,
    path_x: np.ndarray,
    path_y: np.ndarray,
    index: np.ndarray,
    preview_time: np.ndarray,
    min_preview: np.ndarray,
    ds: float,
    wheelbase: float,
    window: int = 12,
) -> tuple[np.ndarray, np.ndarray]:
    """Road-wheel angle of pure pursuit and the updated nearest path index.

    ``path_x``/``path_y``: ``(n, m)`` paths sampled every ``ds`` metres (padded by
    repeating their last point); ``index``: ``(n,)`` nearest point found last time. The
    search looks ``window`` points ahead only, so it never jumps to a later crossing of
    the same place (figure-eight).
    """
    n, m = path_x.shape
    rows = np.arange(n)[:, None]
    cand = np.minimum(index[:, None] + np.arange(window)[None, :], m - 1)
    d2 = (path_x[rows, cand] - x[:, None]) ** 2 + (path_y[rows, cand] - y[:, None]) ** 2
    index = cand[np.arange(n), np.argmin(d2, axis=1)]
    look_ahead = np.maximum(min_preview, preview_time * speed)
    target = np.minimum(index + look_ahead / ds, m - 1.0)
    i0 = np.floor(target).astype(np.intp)
    i1 = np.minimum(i0 + 1, m - 1)
    frac = target - i0
    r = np.arange(n)
    tx = path_x[r, i0] * (1 - frac) + path_x[r, i1] * frac
    ty = path_y[r, i0] * (1 - frac) + path_y[r, i1] * frac
    dx, dy = tx - x, ty - y
    c, s = np.cos(psi), np.sin(psi)
    lateral = -s * dx + c * dy
    dist = np.maximum(np.hypot(dx, dy), 0.5)
    delta = np.arctan(2.0 * wheelbase * lateral / (dist * dist))
    return delta, index


@dataclass
class SpeedCommand:
    drive_torque: np.ndarray
    brake_pressure: np.ndarray


def speed_control(
    error: np.ndarray,
    integral: np.ndarray,
    speed: np.ndarray,
    gain: np.ndarray,
    max_decel: np.ndarray,
    vehicle: SimVehicle,
    feedforward: np.ndarray | float = 0.0,
) -> SpeedCommand:
    """PI speed control split into drive torque (N m, driven axle) and brake pressure (bar).

    ``feedforward``: the reference's own acceleration, m/s² (known for time-based
    references, e.g. a replayed speed profile).
    """
    p = vehicle.params
    resist = (
        0.5 * vehicle.air_density * vehicle.drag_area * speed**2
        + vehicle.tyre.rolling_resistance * p.mass * G
    )
    force = p.mass * (gain * error + 0.1 * gain * integral + feedforward) + resist
    force = np.maximum(force, -p.mass * max_decel)
    drive_limit = np.minimum(vehicle.max_drive_force,
                             vehicle.max_drive_power / np.maximum(speed, 1.0))
    drive = np.clip(force, 0.0, drive_limit) * p.wheel_radius
    brake_torque_per_bar = 2 * (vehicle.brake_gain_front + vehicle.brake_gain_rear)
    brake = np.maximum(-force, 0.0) * p.wheel_radius / brake_torque_per_bar
    return SpeedCommand(drive_torque=drive, brake_pressure=brake)
