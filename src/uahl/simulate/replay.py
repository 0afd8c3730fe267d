"""Replay a real recording through the simulator: the evidence that it resembles the car.

The model is driven by the recording's measured steering-wheel angle (open loop, as a
steering robot would) and follows its measured speed (mean of the four wheel speeds) with
the PI speed controller plus the reference's acceleration as feed-forward. The simulated
yaw rate and β at the CoG are then compared with the measured yaw rate and the
Correvit β. A pre-roll holds the first steering angle and speed for a few seconds so that
the replay starts from the recording's (quasi-)steady state instead of straight driving.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uahl import signals
from uahl.data.recording import Recording
from uahl.simulate.config import BenchmarkConfig, SimVehicle
from uahl.simulate.plans import DS, ROBOT_STEER_RATE, ScenarioPlan, ScenarioSpec
from uahl.simulate.runner import simulate_batch
from uahl.simulate.sensors import can_message_timing


@dataclass
class ReplayResult:
    time: np.ndarray
    yaw_rate_sim: np.ndarray
    yaw_rate_real: np.ndarray
    beta_sim: np.ndarray
    beta_real: np.ndarray
    beta_kinematic: np.ndarray
    """VMM-1's kinematic β with the same parameters, for scale."""

    def metrics(self) -> dict[str, float]:
        """RMSE / MAE of yaw rate (deg/s) and β (deg), simulator and kinematic β."""
        def err(a, b):
            d = np.rad2deg(a - b)
            return float(np.sqrt(np.mean(d * d))), float(np.mean(np.abs(d)))

        yaw_rmse, yaw_mae = err(self.yaw_rate_sim, self.yaw_rate_real)
        beta_rmse, beta_mae = err(self.beta_sim, self.beta_real)
        kin_rmse, kin_mae = err(self.beta_kinematic, self.beta_real)
        return {
            "yaw_rate_rmse_deg_s": yaw_rmse,
            "yaw_rate_mae_deg_s": yaw_mae,
            "beta_rmse_deg": beta_rmse,
            "beta_mae_deg": beta_mae,
            "beta_kinematic_rmse_deg": kin_rmse,
            "beta_kinematic_mae_deg": kin_mae,
            "beta_real_range_deg": float(np.rad2deg(np.ptp(self.beta_real))),
        }


def estimate_steering_offset(recording: Recording, *, min_speed: float = 8.0,
                             max_yaw_rate: float = 0.5 * np.pi / 180) -> float:
    """Steering-wheel angle while driving straight (|ψ̇| < 0.5 °/s, v > 8 m/s): the sensor's
    zero offset (plus any road camber the driver holds against). NaN without such rows."""
    steer = recording.channel(signals.STEERING_WHEEL_ANGLE.key)
    yaw = recording.channel(signals.YAW_RATE.key)
    wheels = np.column_stack([recording.channel(k) for k in signals.WHEEL_SPEED_KEYS])
    straight = (np.abs(yaw) < max_yaw_rate) & (wheels.mean(axis=1) > min_speed)
    return float(np.median(steer[straight])) if straight.sum() >= 50 else float("nan")


def replay(recording: Recording, vehicle: SimVehicle | None = None, *,
           preroll: float = 3.0, steering_offset: float = 0.0) -> ReplayResult:
    """Drive ``vehicle`` (default: the simulator's Smart) with ``recording``'s inputs.

    ``steering_offset`` (rad) is subtracted from the measured steering-wheel angle, e.g.
    :func:`estimate_steering_offset`'s value; 0 replays the raw signal.
    """
    if recording.target is None:
        raise ValueError(f"{recording.name}: replay needs the reference β (target)")
    vehicle = vehicle or SimVehicle()
    config = BenchmarkConfig(vehicle=vehicle)
    rate = config.output_rate_hz
    steer = recording.channel(signals.STEERING_WHEEL_ANGLE.key) - steering_offset
    wheels = np.column_stack([recording.channel(k) for k in signals.WHEEL_SPEED_KEYS])
    speed = wheels.mean(axis=1)
    # The wheel speeds are quantised to 0.05 km/h: smooth over ±0.1 s before differentiating.
    kernel = np.ones(11) / 11
    speed = np.convolve(np.pad(speed, 5, mode="edge"), kernel, mode="valid")
    n_pre = int(round(preroll * rate))
    steer_prog = np.concatenate([np.full(n_pre, steer[0]), steer, np.full(4, steer[-1])])
    speed_prog = np.concatenate([np.full(n_pre, speed[0]), speed, np.full(4, speed[-1])])
    n_rows = n_pre + len(steer)
    spec = ScenarioSpec(scenario_id=f"replay_{recording.name}", maneuver="replay",
                        driver="driver_3_normal", friction=1.0, wet=False,
                        duration=n_rows / rate, seed=0)
    x = np.arange(0.0, float(np.sum(speed_prog)) / rate + 100.0, DS)
    plan = ScenarioPlan(
        initial_speed=float(speed[0]), closed_loop=False, path_x=x, path_y=np.zeros_like(x),
        path_speed=np.full_like(x, speed[0]), steer_program=steer_prog,
        speed_program=speed_prog, speed_from_path=False, steer_rate_limit=ROBOT_STEER_RATE,
        driver_noise=False,
    )
    rng = np.random.default_rng(0)
    timing = can_message_timing(n_rows, config.sensors, rng, config.dt, 1.0 / rate)
    run = simulate_batch([spec], [plan], [timing], [rng], config)[0]
    cut = slice(n_pre, n_rows)
    p = vehicle.params
    theta_a = steer / p.steering_ratio
    return ReplayResult(
        time=recording.time - recording.time[0],
        yaw_rate_sim=run.truth["yaw_rate"][cut],
        yaw_rate_real=recording.channel(signals.YAW_RATE.key),
        beta_sim=run.truth["beta"][cut],
        beta_real=recording.target,
        beta_kinematic=np.arctan(p.lr / p.wheelbase * np.tan(theta_a)),
    )
