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
  (±1–3 %); noise (the rear, driven wheels twice the front's); 0.05 km/h steps.
- speedometer: ``v (1 + g) + o`` low-passed, plus noise, then held inside EU 75/443/EEC:
  ``0 ≤ v_shown − v ≤ 0.1 v + 4 km/h`` for every row showing the message.
- brake pressure (bar, passed through as the dataset does): resting offset + noise,
  2/11 bar steps, never negative.
- Correvit (reference β), as a signal chain: velocities at its point of installation
  (PoI) at 500 Hz with 6 ms latency and an error per component of a white floor plus a
  band-limited part (the head's motion on its mount; both sized on the real sample, see
  :class:`SensorParams`); the ADMA records the latest Correvit sample and its IMU's yaw
  rate at 100 Hz (1 ms latency); β at the CoG follows from Eq. 16 (``v_CoG = v_PoI + ω ×
  r``); the 50 Hz row takes the closest preceding ADMA sample, exactly as
  :mod:`uahl.data.sync` recovers it from the raw streams.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, lfilter, sosfilt

from uahl import signals
from uahl.data.sync import correvit_to_cog, lever_arm, sideslip_from_velocity
from uahl.errors import ConfigError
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
    # Unit noise scaled per corner: front wheels, then the (driven) rear wheels.
    wheel_noise = noise("wheel_speeds", 1.0, 4) * np.array(
        [sensors.wheel_speed_noise] * 2 + [sensors.rear_wheel_speed_noise] * 2)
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
        sensors, calibration, noise("speedometer", sensors.speedometer_noise),
    )
    return out


def speedometer(speed_at_message: np.ndarray, true_speed: np.ndarray, index: np.ndarray,
                n_messages: int, sensors: SensorParams,
                calibration: VehicleCalibration, noise: np.ndarray) -> np.ndarray:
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
    value[seen] = filtered + noise[seen]
    res = sensors.speedometer_resolution
    lower = np.full(n_messages, -np.inf)
    upper = np.full(n_messages, np.inf)
    np.maximum.at(lower, index, true_speed)
    np.minimum.at(upper, index, 1.1 * true_speed + 4 * KMH)
    q = _quantise(value, res)
    q = np.maximum(q, np.ceil(lower / res - 1e-9) * res)
    q = np.minimum(q, np.floor(upper / res + 1e-9) * res)
    return q[index]


def correvit_velocity_error(n: int, sensors: SensorParams, rng: np.random.Generator,
                            dt: float) -> np.ndarray:
    """The Correvit's error on one velocity component at each of its ``n`` samples (rate
    1/dt): a white floor plus a band-limited part (SensorParams, "Correvit").

    The band-limited part is white noise through a Butterworth band-pass (scipy), run
    from a second of warm-up so that the first samples already have the stationary level,
    then scaled to ``correvit_band_noise``: the filter's noise gain is the sum of its
    squared impulse response.
    """
    white = rng.normal(0.0, sensors.correvit_velocity_noise, n)
    if sensors.correvit_band_noise == 0.0:
        return white
    sos = _band_filter(sensors, dt)
    warm = int(round(1.0 / dt))
    band = sosfilt(sos, rng.normal(0.0, 1.0, n + warm))[warm:]
    return white + band * (sensors.correvit_band_noise / _noise_gain(sos, warm))


def _band_filter(sensors: SensorParams, dt: float) -> np.ndarray:
    lo, hi = sensors.correvit_band_hz
    nyquist = 0.5 / dt
    if not 0.0 < lo < hi < nyquist:
        raise ConfigError(
            f"SensorParams.correvit_band_hz must satisfy 0 < low < high < {nyquist:g} Hz "
            f"(half the Correvit's rate), got {sensors.correvit_band_hz}")
    return butter(sensors.correvit_band_order, [lo, hi], btype="bandpass", fs=1.0 / dt,
                  output="sos")


def _noise_gain(sos: np.ndarray, n: int) -> float:
    impulse = np.zeros(n)
    impulse[0] = 1.0
    return float(np.sqrt(np.sum(sosfilt(sos, impulse) ** 2)))


def correvit_streams(n_steps: int, n_imu: int, sensors: SensorParams,
                     rng: np.random.Generator, dt: float,
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Correvit's errors on v_x and v_y at each of its ``n_steps`` samples (500 Hz, one
    per integration step) and the IMU yaw rate's at each of the ADMA's ``n_imu`` samples.

    Drawn for every sample so that the 50 Hz reference and the raw streams share them.
    """
    return (correvit_velocity_error(n_steps, sensors, rng, dt),
            correvit_velocity_error(n_steps, sensors, rng, dt),
            rng.normal(0, sensors.imu_rate_noise, n_imu))


def adma_every(sensors: SensorParams, dt: float) -> int:
    """Integration steps per ADMA sample; the ADMA period must be a whole number of them."""
    every = int(round(sensors.adma_period / dt))
    if every < 1 or abs(every * dt - sensors.adma_period) > 1e-9:
        raise ConfigError(f"SensorParams.adma_period must be a whole number of integration "
                          f"steps ({dt:g} s), got {sensors.adma_period:g}")
    return every


def correvit_row_steps(n_rows: int, sub: int, dt: float, sensors: SensorParams) -> tuple:
    """The signal chain's timing: the Correvit step and ADMA sample each 50 Hz row holds.

    The Correvit (500 Hz, ``correvit_latency``) feeds the ADMA; each ADMA sample (every
    ``adma_period``) holds the Correvit's latest arrived sample and the IMU's, and is
    stamped ``adma_latency`` later; the dataset's 50 Hz row takes the closest preceding
    ADMA sample (shared/docs/vehicle-facts.md). Returns the Correvit step per row, the
    ADMA sample per row, and the steps per ADMA sample.
    """
    every = adma_every(sensors, dt)
    t = np.arange(n_rows) * sub * dt
    q = np.floor((t - sensors.adma_latency + STAMP_MARGIN) / (every * dt) + 1e-9)
    q = np.maximum(q.astype(np.int64), 0)
    t_adma = q * every * dt
    j_c = np.floor((t_adma - sensors.correvit_latency + STAMP_MARGIN) / dt + 1e-9)
    return np.maximum(j_c.astype(np.int64), 0), q, every


def adma_correvit_steps(n_adma: int, dt: float, sensors: SensorParams) -> np.ndarray:
    """The Correvit step each ADMA sample holds (its latest arrived sample)."""
    every = adma_every(sensors, dt)
    t_adma = np.arange(n_adma) * every * dt
    j_c = np.floor((t_adma - sensors.correvit_latency + STAMP_MARGIN) / dt + 1e-9)
    return np.maximum(j_c.astype(np.int64), 0)


def reference_sideslip(vx_poi: np.ndarray, vy_poi: np.ndarray, yaw_rate: np.ndarray,
                       sensors: SensorParams) -> np.ndarray:
    """Eq. 16 at the rows: ``v_CoG = v_PoI + ω × (p_CoG − p_PoI)``, β = atan2(v_y, v_x),
    by the dataset builder's own functions (:mod:`uahl.data.sync`)."""
    r = lever_arm(position_poi=sensors.correvit_position, position_cog=(0.0, 0.0, 0.0))
    v_cog = correvit_to_cog(np.column_stack([vx_poi, vy_poi]), yaw_rate, r)
    return sideslip_from_velocity(v_cog)
