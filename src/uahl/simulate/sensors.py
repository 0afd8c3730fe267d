"""Sensor models: onboard CAN signals, the Correvit reference and the raw multi-rate streams.

CAN timing: each signal group is a periodic CAN message (period from
:class:`SensorParams`, random phase, 0.2 ms send jitter, a few ms transport latency).
A 50 Hz row holds the latest message received at or before the row time — the
closest-preceding resampling ReV-StED applies — so a row's value is 0…period+latency
old, and slow messages (the 40 ms speedometer) repeat over rows, as in the real sample.
Noise is drawn per *message*, so rows repeating a message repeat its value exactly.

Per signal (SI inside): bandwidth (first-order, applied in the integration loop), then
bias, white noise and quantisation; resolutions are the real sample's.

- yaw rate: per-scenario bias (thermal drift) + noise, 1.28 °/s steps.
- lateral acceleration at the ESC cluster's position, including ``ṙ x_s − r² y_s`` and the
  roll/gravity term ``g sin φ``; bias + noise; 0.075 m/s² steps. ISO sign here; the
  ReV-StED writer turns it into the dataset's sign.
- steering wheel angle: offset + noise, ≈ 0.5° steps.
- wheel speeds: the wheels' spin ω (real longitudinal slip) times the ECU's nominal
  radius, which is wrong by a per-vehicle axle error and a small per-wheel error
  (±1–3 %); noise; 0.05 km/h steps.
- speedometer: ``v (1 + g) + o`` low-passed, then held inside EU 75/443/EEC:
  ``0 ≤ v_shown − v ≤ 0.1 v + 4 km/h`` for every row showing the message.
- brake pressure (bar, passed through as the dataset does): resting offset + noise,
  1/11 bar steps, never negative.
- Correvit (reference β): velocities at its point of installation (PoI) at 500 Hz with
  6 ms latency and 0.01 m/s noise per component; β at the CoG follows from Eq. 16
  (``v_CoG = v_PoI + ω × r``, ω from the ADMA-like IMU at 100 Hz, 1 ms latency), exactly
  as :mod:`uahl.data.sync` recovers it from the raw streams.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from uahl import signals
from uahl.data.sync import correvit_to_cog, lever_arm, sideslip_from_velocity
from uahl.simulate.config import KMH, SensorParams, SimVehicle

CAN_GROUPS: tuple[str, ...] = (
    "speedometer",
    "steering_wheel_angle",
    "yaw_rate",
    "lateral_acceleration",
    "brake_pressure",
    "wheel_speeds",
)
#: Ring-buffer channels of :mod:`uahl.simulate.runner` (in its write order) -> CAN group.
RING_CHANNELS: dict[str, str] = {
    "yaw_rate": "yaw_rate",
    "lat_acc": "lateral_acceleration",
    "steering_wheel_angle": "steering_wheel_angle",
    "omega_fl": "wheel_speeds",
    "omega_fr": "wheel_speeds",
    "omega_rl": "wheel_speeds",
    "omega_rr": "wheel_speeds",
    "brake_pressure": "brake_pressure",
    "speed": "speedometer",
}
SEND_JITTER = 0.0002
IMU_LATENCY = 0.001
IMU_PERIOD = 0.01
STAMP_MARGIN = 1e-5
"""Raw sensor stamps sit this much before the exact step time, so closest-preceding sync
never meets a floating-point tie with the 50 Hz grid."""


@dataclass
class ScenarioTiming:
    """CAN message timing of one scenario (times relative to the scenario start)."""

    age_steps: np.ndarray
    """(n_rows, n_groups) age of each row's message in integration steps."""
    message_index: np.ndarray
    """(n_rows, n_groups) index of each row's message within its group."""
    receive_time: list[np.ndarray]
    """Per group: receive time of every message, s."""


def can_message_timing(n_rows: int, sensors: SensorParams, rng: np.random.Generator,
                       dt: float, row_dt: float) -> ScenarioTiming:
    """Draw message phases/jitter and find, for every row, the latest received message."""
    t_rows = np.arange(n_rows) * row_dt
    ages = np.zeros((n_rows, len(CAN_GROUPS)), dtype=np.int64)
    index = np.zeros_like(ages)
    receive = []
    horizon = n_rows * row_dt
    for g, name in enumerate(CAN_GROUPS):
        period = sensors.can_periods[name]
        n_msgs = int(horizon / period) + 3
        sent = rng.uniform(0, period) + period * np.arange(n_msgs) - period
        sent = sent + rng.normal(0, SEND_JITTER, n_msgs)
        sent = np.maximum(np.sort(sent), 0.0)
        step = np.floor(sent / dt + 1e-9).astype(np.int64)
        recv = step * dt + sensors.can_latency + rng.uniform(0, 0.5 * dt, n_msgs)
        # Keep every receive time clear of the row grid (no floating-point ties).
        off = recv / row_dt - np.round(recv / row_dt)
        recv = np.where(np.abs(off) * row_dt < 2 * STAMP_MARGIN,
                        recv + 4 * STAMP_MARGIN, recv)
        recv = np.maximum.accumulate(recv + np.arange(n_msgs) * 1e-9)
        m = np.searchsorted(recv, t_rows, side="right") - 1
        m = np.maximum(m, 0)
        index[:, g] = m
        ages[:, g] = np.maximum(np.round(t_rows / dt).astype(np.int64) - step[m], 0)
        receive.append(recv)
    return ScenarioTiming(age_steps=ages, message_index=index, receive_time=receive)


@dataclass(frozen=True)
class VehicleCalibration:
    """Per-vehicle sensor errors (one car, the same over the whole benchmark)."""

    radius_error: tuple[float, float, float, float]
    """Relative error of the ECU's nominal rolling radius, FL, FR, RL, RR."""
    speedometer_gain: float
    speedometer_offset: float

    @classmethod
    def draw(cls, sensors: SensorParams, rng: np.random.Generator) -> VehicleCalibration:
        e = sensors.wheel_radius_error_max
        front, rear = rng.uniform(-0.7 * e, 0.7 * e, 2)
        per_wheel = rng.uniform(-0.3 * e, 0.3 * e, 4)
        errors = np.array([front, front, rear, rear]) + per_wheel
        return cls(
            radius_error=tuple(float(x) for x in errors),
            speedometer_gain=float(rng.uniform(*sensors.speedometer_gain_range)),
            speedometer_offset=float(rng.uniform(*sensors.speedometer_offset_range)),
        )


def _quantise(x: np.ndarray, resolution: float) -> np.ndarray:
    return np.round(x / resolution) * resolution + 0.0  # + 0.0 turns -0.0 into 0.0


def _per_message(values_at_rows: np.ndarray, index: np.ndarray, noise: np.ndarray) -> np.ndarray:
    return values_at_rows + noise[index]


def apply_can_sensors(
    can: dict[str, np.ndarray],
    true_speed: np.ndarray,
    timing: ScenarioTiming,
    vehicle: SimVehicle,
    sensors: SensorParams,
    calibration: VehicleCalibration,
    rng: np.random.Generator,
    row_dt: float,
) -> np.ndarray:
    """The 9 onboard inputs (Eq. 15 order, SI) from the clean per-row message values."""
    n = len(true_speed)
    g = {name: i for i, name in enumerate(CAN_GROUPS)}
    idx = timing.message_index
    n_msgs = [len(r) for r in timing.receive_time]

    def noise(group: str, sigma: float, k: int = 1) -> np.ndarray:
        return rng.normal(0.0, sigma, (n_msgs[g[group]], k)).squeeze(-1) if k == 1 else \
            rng.normal(0.0, sigma, (n_msgs[g[group]], k))

    out = np.zeros((n, signals.N_INPUTS))

    yaw_bias = rng.uniform(-1, 1) * sensors.yaw_rate_bias_max
    yaw = _per_message(can["yaw_rate"] + yaw_bias, idx[:, g["yaw_rate"]],
                       noise("yaw_rate", sensors.yaw_rate_noise))
    out[:, signals.I_YAW_RATE] = _quantise(yaw, sensors.yaw_rate_resolution)

    ay_bias = rng.uniform(-1, 1) * sensors.lat_acc_bias_max
    ay = _per_message(can["lat_acc"] + ay_bias, idx[:, g["lateral_acceleration"]],
                      noise("lateral_acceleration", sensors.lat_acc_noise))
    out[:, signals.I_LAT_ACC] = _quantise(ay, sensors.lat_acc_resolution)

    sw_offset = rng.uniform(-1, 1) * sensors.steering_offset_max
    sw = _per_message(can["steering_wheel_angle"] + sw_offset,
                      idx[:, g["steering_wheel_angle"]],
                      noise("steering_wheel_angle", sensors.steering_noise))
    out[:, signals.I_STEERING] = _quantise(sw, sensors.steering_resolution)

    radius = vehicle.params.wheel_radius
    wheel_noise = noise("wheel_speeds", sensors.wheel_speed_noise, 4)
    wi = idx[:, g["wheel_speeds"]]
    for w, (column, corner) in enumerate(zip(signals.I_WHEELS, ("fl", "fr", "rl", "rr"),
                                            strict=True)):
        v = can[f"omega_{corner}"] * radius * (1 + calibration.radius_error[w])
        v = v + wheel_noise[wi, w]
        out[:, column] = np.maximum(_quantise(v, sensors.wheel_speed_resolution), 0.0)

    offset = rng.uniform(*sensors.brake_pressure_offset_range)
    bp = _per_message(can["brake_pressure"] + offset, idx[:, g["brake_pressure"]],
                      noise("brake_pressure", sensors.brake_pressure_noise))
    out[:, signals.I_BRAKE] = np.maximum(_quantise(bp, sensors.brake_pressure_resolution),
                                               0.0)

    out[:, signals.I_SPEEDOMETER] = speedometer(
        can["speed"], true_speed, idx[:, g["speedometer"]], n_msgs[g["speedometer"]],
        sensors, calibration,
    )
    return out


def speedometer(speed_at_message: np.ndarray, true_speed: np.ndarray, index: np.ndarray,
                n_messages: int, sensors: SensorParams,
                calibration: VehicleCalibration) -> np.ndarray:
    """Over-reading speedometer, kept within EU 75/443/EEC for every row.

    Built in the message domain (each message low-passed over the message sequence), then
    bounded by the rows that show it: ``v_true ≤ v_shown ≤ 1.1 v_true + 4 km/h``.
    """
    value = np.full(n_messages, np.nan)
    value[index] = speed_at_message * (1 + calibration.speedometer_gain) + \
        calibration.speedometer_offset
    seen = np.flatnonzero(np.isfinite(value))
    period = sensors.can_periods["speedometer"]
    a = np.exp(-period / sensors.speedometer_time_constant)
    filtered = lfilter([1 - a], [1, -a], value[seen], zi=[a * value[seen[0]]])[0]
    value[seen] = filtered
    res = sensors.speedometer_resolution
    lower = np.full(n_messages, -np.inf)
    upper = np.full(n_messages, np.inf)
    np.maximum.at(lower, index, true_speed)
    np.minimum.at(upper, index, 1.1 * true_speed + 4 * KMH)
    q = _quantise(value, res)
    q = np.maximum(q, np.ceil(lower / res - 1e-9) * res)
    q = np.minimum(q, np.floor(upper / res + 1e-9) * res)
    return q[index]


def correvit_streams(
    vx: np.ndarray,
    vy: np.ndarray,
    yaw_rate_imu: np.ndarray,
    sensors: SensorParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noisy Correvit PoI velocities at 500 Hz and the IMU yaw rate at 100 Hz.

    ``vx``, ``vy`` are the clean PoI velocities at every integration step, ``yaw_rate_imu``
    the clean yaw rate at every IMU sample. Noise is drawn for every sample so that the
    50 Hz reference and the raw streams share it.
    """
    sv = sensors.correvit_velocity_noise
    return (vx + rng.normal(0, sv, vx.shape), vy + rng.normal(0, sv, vy.shape),
            yaw_rate_imu + rng.normal(0, sensors.imu_rate_noise, yaw_rate_imu.shape))


def correvit_row_steps(n_rows: int, sub: int, dt: float, sensors: SensorParams) -> tuple:
    """Correvit step and IMU sample index each 50 Hz row picks (closest preceding)."""
    t = np.arange(n_rows) * sub * dt
    j_c = np.floor((t - sensors.correvit_latency + STAMP_MARGIN) / dt + 1e-9).astype(np.int64)
    imu_every = int(round(IMU_PERIOD / dt))
    q = np.floor((t - IMU_LATENCY + STAMP_MARGIN) / (imu_every * dt) + 1e-9).astype(np.int64)
    return np.maximum(j_c, 0), np.maximum(q, 0), imu_every


def reference_sideslip(vx_poi: np.ndarray, vy_poi: np.ndarray, yaw_rate: np.ndarray,
                       sensors: SensorParams) -> np.ndarray:
    """Eq. 16 at the rows: ``v_CoG = v_PoI + ω × (p_CoG − p_PoI)``, β = atan2(v_y, v_x),
    by the dataset builder's own functions (:mod:`uahl.data.sync`)."""
    r = lever_arm(position_poi=sensors.correvit_position, position_cog=(0.0, 0.0, 0.0))
    v_cog = correvit_to_cog(np.column_stack([vx_poi, vy_poi]), yaw_rate, r)
    return sideslip_from_velocity(v_cog)
