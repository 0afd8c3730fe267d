"""The batch integrator: many scenarios advanced together at 500 Hz, sampled at 50 Hz.

One numpy array per state holds all scenarios of a batch (shape ``(n,)``), so the cost of
a step is nearly independent of ``n`` up to a few hundred scenarios; scenarios shorter
than the batch's longest are simulated on (padding) and cut afterwards. Per step:
driver (every 10th step, the CAN rate), steering-rate limit, actuator lags, the
two-track model, the sensors' bandwidth filters, and a short ring buffer of sensor values
from which each 50 Hz row takes the value of the CAN message it would have received
(message timing from :func:`uahl.simulate.sensors.can_message_timing`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from uahl.signals import G
from uahl.simulate.config import BenchmarkConfig
from uahl.simulate.drivers import DRIVERS, pure_pursuit, speed_control
from uahl.simulate.maneuvers import DS, ScenarioPlan, ScenarioSpec
from uahl.simulate.sensors import (
    CAN_GROUPS,
    RING_CHANNELS,
    ScenarioTiming,
    correvit_row_steps,
)
from uahl.simulate.vehicle import TwoTrackModel

RING = 32
"""Ring-buffer length in integration steps (64 ms ≥ the oldest CAN message a row uses)."""
DRIVE_TIME_CONSTANT = 0.15
BRAKE_TIME_CONSTANT = 0.08
STEER_NOISE_TIME_CONSTANT = 1.0


@dataclass
class ScenarioRun:
    """The clean (pre-noise) 50 Hz result of one scenario."""

    spec: ScenarioSpec
    plan: ScenarioPlan
    can: dict[str, np.ndarray]
    """Ring channel name -> value of the received CAN message at each row (clean)."""
    truth: dict[str, np.ndarray]
    """Exact states at the row times (SI)."""
    correvit: dict[str, np.ndarray]
    """Per row, clean: ``vx_poi``/``vy_poi`` of the Correvit sample the row picks (6 ms
    latency), ``imu_yaw_rate`` of the IMU sample it picks, and their indices ``step`` /
    ``imu_index`` (so that noise drawn per raw sample can be shared)."""
    raw: dict[str, np.ndarray] = field(default_factory=dict)
    """With raw streams: ``correvit_vx_poi``/``vy_poi`` at 500 Hz, IMU at 100 Hz (clean)."""

    @property
    def n_rows(self) -> int:
        return len(self.truth["beta"])


ESC_EVERY = 5
"""Integration steps per ESC cycle (100 Hz)."""
ESC_MIN_SPEED = 5.0
ESC_DEADBAND = 0.07
"""rad/s of yaw-rate excess the ESC tolerates, plus ESC_DEADBAND_SHARE of the reference."""
ESC_DEADBAND_SHARE = 0.15
ESC_GAIN = 6000.0
"""N m of brake torque per rad/s of excess yaw rate."""
ESC_MAX_TORQUE = 1500.0
ESC_REAR_SLIP = 6.0 * np.pi / 180.0
"""rad: rear-axle slip angle beyond which the ESC intervenes whatever the yaw rate (the
rear tyres' peak is at 6–9°; production ESCs watch the sideslip and its rate as well)."""
ESC_SLIP_GAIN = 30_000.0
"""N m of brake torque per rad of rear slip beyond ESC_REAR_SLIP (full torque at +3°)."""


def stability_control(s, theta: np.ndarray, mu: np.ndarray, model: TwoTrackModel,
                      torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A minimal ESC (the Smart has it as standard; ReV-StED has no spin-outs).

    Reference yaw rate of the linear single-track model, limited to 0.85 μ g / v; when the
    yaw rate exceeds it by more than 0.07 rad/s + 15 % (oversteer), the outer front wheel is
    braked in proportion (yaw moment against the excess) and the engine torque is cut.
    The yaw-rate criterion alone misses a slow drift-out (wet power oversteer at the yaw
    limit: the yaw rate stays near its reference while β grows), so the ESC also acts
    when the rear axle's slip angle ``atan((v_y − l_r r)/v_x)`` exceeds 6°, braking the
    front wheel that yaws the car against the slide. Understeer is left to the driver, as
    in most production ESC tunings of small cars.
    """
    p = model.vehicle.params
    v = np.maximum(s.vx, 1.0)
    delta = theta / p.steering_ratio
    r_ref = v * delta / (p.wheelbase + p.understeer_gradient() * v * v)
    limit = 0.85 * mu * G / v
    r_ref = np.clip(r_ref, -limit, limit)
    same = np.sign(s.r) == np.sign(r_ref)
    tolerated = ESC_DEADBAND + ESC_DEADBAND_SHARE * np.abs(r_ref)
    excess = np.abs(s.r) - np.where(same, np.abs(r_ref), 0.0) - tolerated
    fast = s.vx > ESC_MIN_SPEED
    active = (excess > 0) & fast
    amount = np.where(active, np.minimum(ESC_GAIN * excess, ESC_MAX_TORQUE), 0.0)
    rear_lateral = s.vy - p.lr * s.r
    slip_excess = np.abs(np.arctan(rear_lateral / v)) - ESC_REAR_SLIP
    sliding = (slip_excess > 0) & fast
    slip_amount = np.where(sliding, np.minimum(ESC_SLIP_GAIN * slip_excess, ESC_MAX_TORQUE),
                           0.0)
    # Yaw excess turning right (r < 0) or the rear sliding left: brake FL (moment +z).
    torque[0] = np.maximum(np.where(s.r < 0, amount, 0.0),
                           np.where(rear_lateral > 0, slip_amount, 0.0))
    torque[1] = np.maximum(np.where(s.r >= 0, amount, 0.0),
                           np.where(rear_lateral <= 0, slip_amount, 0.0))
    return torque, active | sliding


def _pad(rows: list[np.ndarray], width: int) -> np.ndarray:
    out = np.empty((len(rows), width))
    for i, r in enumerate(rows):
        out[i, : len(r)] = r[:width]
        out[i, len(r):] = r[-1]
    return out


def _steering_noise(n_rows: int, sigma: float, rng: np.random.Generator, dt: float) -> np.ndarray:
    """AR(1) wander with time constant 1 s and stationary σ (a human's slow corrections)."""
    a = np.exp(-dt / STEER_NOISE_TIME_CONSTANT)
    w = rng.standard_normal(n_rows) * sigma * np.sqrt(1 - a * a)
    from scipy.signal import lfilter

    return lfilter([1.0], [1.0, -a], w)


def simulate_batch(
    specs: list[ScenarioSpec],
    plans: list[ScenarioPlan],
    timings: list[ScenarioTiming],
    noise_rngs: list[np.random.Generator],
    config: BenchmarkConfig,
    on_progress: Callable[[float], None] | None = None,
) -> list[ScenarioRun]:
    """Integrate all scenarios of one batch together.

    ``on_progress(fraction)`` is called after every second of simulated data with the
    fraction of this batch just done.
    """
    vehicle, sensors = config.vehicle, config.sensors
    p = vehicle.params
    n = len(specs)
    dt, sub = config.dt, config.substeps
    row_dt = dt * sub
    n_rows_each = [int(round(s.duration * config.output_rate_hz)) for s in specs]
    n_rows = max(n_rows_each)
    drivers = [DRIVERS[s.driver] for s in specs]
    cols = np.arange(n)

    # Plans padded to common shapes.
    path_x = _pad([pl.path_x for pl in plans], max(len(pl.path_x) for pl in plans))
    path_y = _pad([pl.path_y for pl in plans], path_x.shape[1])
    path_v = _pad([pl.path_speed for pl in plans], path_x.shape[1])
    steer_prog = _pad([pl.steer_program for pl in plans], n_rows + 2)
    speed_prog = _pad([pl.speed_program for pl in plans], n_rows + 2)
    closed = np.array([pl.closed_loop for pl in plans])
    from_path = np.array([pl.speed_from_path for pl in plans])
    noise = np.stack([
        _steering_noise(n_rows + 2,
                        d.steering_noise * (1.0 if pl.closed_loop else 0.3) * pl.driver_noise,
                        g, row_dt)
        for d, pl, g in zip(drivers, plans, noise_rngs, strict=True)
    ])
    preview_scale = np.array([pl.preview_scale for pl in plans])
    preview_time = np.array([d.preview_time for d in drivers]) * preview_scale
    min_preview = np.array([d.min_preview for d in drivers]) * preview_scale
    delay_rows = np.array([
        int(round(d.reaction_delay / row_dt)) if pl.closed_loop else 0
        for d, pl in zip(drivers, plans, strict=True)
    ])
    rate = np.array([
        pl.steer_rate_limit if pl.steer_rate_limit > 0 else d.steer_rate_limit
        for d, pl in zip(drivers, plans, strict=True)
    ]) * dt
    gain = np.array([d.speed_gain for d in drivers])
    mu = np.array([s.friction for s in specs])
    max_decel = np.array([d.max_decel for d in drivers]) * mu * G
    k_us = p.understeer_gradient()
    lock = vehicle.max_steering_wheel_angle

    # CAN message ages per row and ring channel, (n_rows, n_channels, n).
    group_of = np.array([CAN_GROUPS.index(g) for g in RING_CHANNELS.values()])
    ages = np.zeros((n_rows, len(RING_CHANNELS), n), dtype=np.int64)
    for i, t in enumerate(timings):
        a = t.age_steps[:n_rows]
        ages[: len(a), :, i] = a[:, group_of]
        ages[len(a):, :, i] = a[-1, group_of]
    corr_step, imu_index, imu_every = correvit_row_steps(n_rows, sub, dt, sensors)
    row_steps = np.arange(n_rows) * sub
    corr_age = row_steps - corr_step
    imu_age = row_steps - imu_index * imu_every
    oldest = max(int(ages.max(initial=0)), int(corr_age.max(initial=0)),
                 int(imu_age.max(initial=0)))
    if oldest >= RING:  # the ring buffer would silently hand out a newer value
        raise ValueError(
            f"sensor messages up to {oldest * dt * 1e3:.0f} ms old exceed the {RING}-step "
            f"({RING * dt * 1e3:.0f} ms) ring buffer: shorten SensorParams.can_periods or "
            f"the latencies"
        )
    cx, cy, _ = sensors.correvit_position
    ref_phases = {int(a) % sub for a in np.concatenate([-corr_age[1:], -imu_age[1:]])}

    model = TwoTrackModel(vehicle, n, [sp.variation for sp in specs])
    v0 = np.array([pl.initial_speed for pl in plans])
    heading0 = np.arctan2(path_y[:, 1] - path_y[:, 0], path_x[:, 1] - path_x[:, 0])
    s = model.initial_state(v0, x=path_x[:, 0], y=path_y[:, 0], psi=heading0)

    theta = np.zeros(n)
    goal_prev = np.zeros(n)
    goal_next = np.zeros(n)
    delay_buf = np.zeros((n, 32))
    path_index = np.zeros(n, dtype=np.intp)
    integral = np.zeros(n)
    drive = np.zeros(n)
    brake = np.zeros(n)
    drive_cmd = np.zeros(n)
    brake_cmd = np.zeros(n)
    yaw_f = np.zeros(n)
    ay_f = np.zeros(n)
    ay_sensor = np.zeros(n)
    k_yaw = 1 - np.exp(-2 * np.pi * sensors.yaw_rate_bandwidth_hz * dt)
    k_ay = 1 - np.exp(-2 * np.pi * sensors.lat_acc_bandwidth_hz * dt)
    xs, ys, zs = sensors.acc_sensor_position
    last_ay = np.zeros(n)
    last_yaw_acc = np.zeros(n)

    ring = np.zeros((RING, len(RING_CHANNELS), n))
    ring_v = np.zeros((RING, 3, n))
    chan_rows = np.arange(len(RING_CHANNELS))[:, None]
    can_out = np.zeros((n_rows, len(RING_CHANNELS), n))
    truth_keys = ("beta", "vx", "vy", "yaw_rate", "lat_acc_cog", "long_acc", "roll", "x",
                  "y", "psi", "steering_wheel_angle", "speed", "bank")
    truth = {k: np.zeros((n_rows, n)) for k in truth_keys}
    corr = {k: np.zeros((n_rows, n)) for k in ("vx_poi", "vy_poi", "imu_yaw_rate")}
    raw = config.raw_streams
    if raw:
        ix, iy, _ = sensors.imu_position
        corr_vx = np.zeros((n_rows * sub, n), dtype=np.float64)
        corr_vy = np.zeros_like(corr_vx)
        n_imu = n_rows * sub // imu_every
        imu = {k: np.zeros((n_imu, n)) for k in ("acc_x", "acc_y", "acc_z", "roll_rate",
                                                    "yaw_rate")}
    last_ax = np.zeros(n)
    last_ax_spec = np.zeros(n)
    last_ay_spec = np.zeros(n)
    esc_torque = np.zeros((4, n))

    report_every = int(config.output_rate_hz)  # rows (1 s of data)

    for j in range(n_rows * sub):
        jm = j % RING
        ring[jm, 0] = yaw_f
        ring[jm, 1] = ay_f
        ring[jm, 2] = theta
        ring[jm, 3:7] = s.omega
        ring[jm, 7] = brake
        ring[jm, 8] = s.speed
        # Correvit / IMU values are needed only at the steps the rows pick (and for raw).
        if raw or (j % sub) in ref_phases or j < sub:
            vx_poi = s.vx - s.r * cy
            vy_poi = s.vy + s.r * cx
            ring_v[jm, 0] = vx_poi
            ring_v[jm, 1] = vy_poi
            ring_v[jm, 2] = s.r
        if raw:
            corr_vx[j] = vx_poi
            corr_vy[j] = vy_poi
            if j % imu_every == 0:
                q = j // imu_every
                # Specific force at the IMU in the (rolled) body frame.
                imu["acc_x"][q] = last_ax_spec - last_yaw_acc * iy - s.r**2 * ix
                imu["acc_y"][q] = (last_ay_spec + last_yaw_acc * ix - s.r**2 * iy
                                   + G * np.sin(s.roll))
                imu["acc_z"][q] = G * np.cos(s.roll)
                imu["roll_rate"][q] = s.roll_rate
                imu["yaw_rate"][q] = s.r
        if j % sub == 0:
            k = j // sub
            idx = (j - ages[k]) % RING
            can_out[k] = ring[idx, chan_rows, cols]
            jc = (j - corr_age[k]) % RING
            corr["vx_poi"][k] = ring_v[jc, 0]
            corr["vy_poi"][k] = ring_v[jc, 1]
            corr["imu_yaw_rate"][k] = ring_v[(j - imu_age[k]) % RING, 2]
            tr = truth
            tr["beta"][k] = s.beta
            tr["vx"][k] = s.vx
            tr["vy"][k] = s.vy
            tr["yaw_rate"][k] = s.r
            tr["lat_acc_cog"][k] = last_ay
            tr["long_acc"][k] = last_ax
            tr["roll"][k] = s.roll
            tr["x"][k] = s.x
            tr["y"][k] = s.y
            tr["psi"][k] = s.psi
            tr["steering_wheel_angle"][k] = theta
            tr["speed"][k] = s.speed
            if model.slope_x is not None:
                tr["bank"][k] = model.bank(s.psi)

            # Driver: steering.
            delta_pp, path_index = pure_pursuit(
                s.x, s.y, s.psi, s.vx, path_x, path_y, path_index, preview_time,
                min_preview, DS, p.wheelbase,
            )
            steer_closed = p.steering_ratio * delta_pp * (1 + k_us * s.vx**2 / p.wheelbase)
            command = np.clip(np.where(closed, steer_closed, steer_prog[:, k]) + noise[:, k],
                              -lock, lock)
            delay_buf[:, k % delay_buf.shape[1]] = command
            goal_prev = goal_next
            goal_next = delay_buf[cols, (k - delay_rows) % delay_buf.shape[1]]
            # Driver: speed, from the reference at the preview point.
            ahead = np.minimum(path_index + (preview_time * s.vx / DS).astype(np.intp),
                               path_x.shape[1] - 1)
            v_ref = np.where(from_path, path_v[cols, ahead], speed_prog[:, k])
            error = v_ref - s.vx
            integral = np.clip(integral + error * row_dt, -5.0, 5.0)
            ff = np.where(from_path, 0.0, (speed_prog[:, k + 1] - speed_prog[:, k]) / row_dt)
            cmd = speed_control(error, integral, s.vx, gain, max_decel, vehicle, ff)
            drive_cmd, brake_cmd = cmd.drive_torque, cmd.brake_pressure
            if on_progress is not None and k % report_every == report_every - 1:
                on_progress(report_every / n_rows)

        frac = (j % sub + 1) / sub
        goal = goal_prev + frac * (goal_next - goal_prev)
        theta = theta + np.clip(goal - theta, -rate, rate)
        drive = drive + dt / DRIVE_TIME_CONSTANT * (drive_cmd - drive)
        brake = brake + dt / BRAKE_TIME_CONSTANT * (brake_cmd - brake)
        r_before = s.r
        if j % ESC_EVERY == 0:  # the ESC controller runs at 100 Hz
            esc_torque, esc_active = stability_control(s, theta, mu, model, esc_torque)
        out = model.step(s, theta, np.where(esc_active, 0.0, drive), brake, mu, dt, esc_torque)
        last_ax, last_ay = out.ax, out.ay
        last_ax_spec, last_ay_spec = out.ax_specific, out.ay_specific
        last_yaw_acc = out.yaw_acc
        # Accelerometer at the ESC cluster: specific force (tyre forces / m, i.e. the CoG
        # a_y + g sin(bank)), lever arm, roll/gravity, roll acceleration.
        ay_sensor = (
            out.ay_specific + out.yaw_acc * xs - r_before**2 * ys + G * np.sin(s.roll)
            - zs * out.roll_acc
        )
        yaw_f = yaw_f + k_yaw * (s.r - yaw_f)
        ay_f = ay_f + k_ay * (ay_sensor - ay_f)


    names = list(RING_CHANNELS)
    runs = []
    for i, (spec, plan) in enumerate(zip(specs, plans, strict=True)):
        m = n_rows_each[i]
        run = ScenarioRun(
            spec=spec,
            plan=plan,
            can={name: can_out[:m, c, i].copy() for c, name in enumerate(names)},
            truth={key: v[:m, i].copy() for key, v in truth.items()},
            correvit={
                **{key: v[:m, i].copy() for key, v in corr.items()},
                "step": corr_step[:m],
                "imu_index": imu_index[:m],
            },
        )
        if raw:
            run.raw = {
                "correvit_vx_poi": corr_vx[: m * sub, i].copy(),
                "correvit_vy_poi": corr_vy[: m * sub, i].copy(),
                **{f"imu_{k}": v[: m * sub // imu_every, i].copy() for k, v in imu.items()},
                "imu_period": np.array(imu_every * dt),
            }
        runs.append(run)
    return runs
