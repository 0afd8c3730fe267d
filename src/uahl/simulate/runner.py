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

from uahl.errors import ConfigError
from uahl.signals import G
from uahl.simulate.config import BenchmarkConfig
from uahl.simulate.drivers import DRIVERS, pure_pursuit, speed_control
from uahl.simulate.plans import DS, ScenarioPlan, ScenarioSpec
from uahl.simulate.sensors import (
    CAN_GROUPS,
    RING_CHANNELS,
    ScenarioTiming,
    correvit_row_steps,
)
from uahl.simulate.vehicle import StepOutputs, TwoTrackModel

RING = 32
"""Ring-buffer length in integration steps (64 ms ≥ the oldest CAN message a row uses)."""
DRIVE_TIME_CONSTANT = 0.15
BRAKE_TIME_CONSTANT = 0.08
STEER_NOISE_TIME_CONSTANT = 1.0
MIN_PREVIEW_TIME = 0.8
"""s, the shortest pure-pursuit preview time of a shortened look-ahead."""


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


@dataclass
class DriverTask:
    """A batch's driver tasks and profiles as arrays over its ``n`` scenarios."""

    path_x: np.ndarray
    """(n, m) paths every DS metres, padded with their last point."""
    path_y: np.ndarray
    path_v: np.ndarray
    """(n, m) reference speed along the path, m/s."""
    steer_prog: np.ndarray
    """(n, rows + 2) open-loop steering-wheel programs, rad."""
    speed_prog: np.ndarray
    """(n, rows + 2) time-based speed references, m/s."""
    closed: np.ndarray
    from_path: np.ndarray
    noise: np.ndarray
    """(n, rows + 2) the driver's slow steering wander, rad."""
    preview_time: np.ndarray
    min_preview: np.ndarray
    delay_rows: np.ndarray
    rate: np.ndarray
    """Steering-wheel rate limit per integration step, rad."""
    gain: np.ndarray
    mu: np.ndarray
    max_decel: np.ndarray
    """m/s²."""


def driver_task(specs: list[ScenarioSpec], plans: list[ScenarioPlan],
                noise_rngs: list[np.random.Generator], config: BenchmarkConfig,
                n_rows: int) -> DriverTask:
    """Pad the plans to common shapes and tabulate each scenario's driver profile."""
    dt, row_dt = config.dt, config.dt * config.substeps
    drivers = [DRIVERS[s.driver] for s in specs]
    path_x = _pad([pl.path_x for pl in plans], max(len(pl.path_x) for pl in plans))
    scale = np.array([pl.preview_scale for pl in plans])
    pairs = list(zip(drivers, plans, strict=True))
    mu = np.array([s.friction for s in specs])
    return DriverTask(
        path_x=path_x,
        path_y=_pad([pl.path_y for pl in plans], path_x.shape[1]),
        path_v=_pad([pl.path_speed for pl in plans], path_x.shape[1]),
        steer_prog=_pad([pl.steer_program for pl in plans], n_rows + 2),
        speed_prog=_pad([pl.speed_program for pl in plans], n_rows + 2),
        closed=np.array([pl.closed_loop for pl in plans]),
        from_path=np.array([pl.speed_from_path for pl in plans]),
        noise=np.stack([
            _steering_noise(n_rows + 2,
                            d.steering_noise * (1.0 if pl.closed_loop else 0.3) * pl.driver_noise,
                            g, row_dt)
            for (d, pl), g in zip(pairs, noise_rngs, strict=True)
        ]),
        # The tight paths' shorter look-ahead shortens the distance; the time stays at
        # least min(T_p, 0.8 s): shorter, the reaction delay and the steering-rate limit
        # make the driver weave on the lanes between U-turns (±75 °/s at 20 km/h).
        preview_time=np.maximum(np.array([d.preview_time for d in drivers]) * scale,
                                np.minimum([d.preview_time for d in drivers],
                                           MIN_PREVIEW_TIME)),
        min_preview=np.array([d.min_preview for d in drivers]) * scale,
        delay_rows=np.array([int(round(d.reaction_delay / row_dt)) if pl.closed_loop else 0
                             for d, pl in pairs]),
        rate=np.array([pl.steer_rate_limit if pl.steer_rate_limit > 0 else d.steer_rate_limit
                       for d, pl in pairs]) * dt,
        gain=np.array([d.speed_gain for d in drivers]),
        mu=mu,
        max_decel=np.array([d.max_decel for d in drivers]) * mu * G,
    )


@dataclass
class DriverState:
    """What the driver carries from one 50 Hz decision to the next."""

    goal_prev: np.ndarray
    goal_next: np.ndarray
    """Steering-wheel goals of the last two rows (interpolated between them per step)."""
    delay_buf: np.ndarray
    """(n, 32) ring of past steering commands: the reaction delay."""
    path_index: np.ndarray
    integral: np.ndarray
    drive_cmd: np.ndarray
    brake_cmd: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> DriverState:
        z = np.zeros(n)
        return cls(z, z.copy(), np.zeros((n, 32)), np.zeros(n, dtype=np.intp), z.copy(),
                   z.copy(), z.copy())


def driver_decision(k: int, s, task: DriverTask, st: DriverState, vehicle,
                    row_dt: float) -> None:
    """Row ``k``: pure-pursuit steering with understeer compensation (or the open-loop
    program), clipped to full lock, through the reaction delay; PI speed control on the
    lower of the references at the preview point and at the car, with the reference's
    braking as feed-forward."""
    p = vehicle.params
    n = len(task.mu)
    cols = np.arange(n)
    delta_pp, st.path_index = pure_pursuit(
        s.x, s.y, s.psi, s.vx, task.path_x, task.path_y, st.path_index, task.preview_time,
        task.min_preview, DS, p.wheelbase,
    )
    k_us = p.understeer_gradient()
    steer_closed = p.steering_ratio * delta_pp * (1 + k_us * s.vx**2 / p.wheelbase)
    lock = vehicle.max_steering_wheel_angle
    command = np.clip(np.where(task.closed, steer_closed, task.steer_prog[:, k])
                      + task.noise[:, k], -lock, lock)
    width = st.delay_buf.shape[1]
    st.delay_buf[:, k % width] = command
    st.goal_prev = st.goal_next
    st.goal_next = st.delay_buf[cols, (k - task.delay_rows) % width]
    ahead = np.minimum(st.path_index + (task.preview_time * s.vx / DS).astype(np.intp),
                       task.path_x.shape[1] - 1)
    # Brake for what lies ahead, but speed up only where the car is: a driver leaving a
    # tight turn does not accelerate before the wheel is straight (ahead of a turn's exit
    # the preview point already reads the straight's speed).
    v_path = np.minimum(task.path_v[cols, ahead], task.path_v[cols, st.path_index])
    v_ref = np.where(task.from_path, v_path, task.speed_prog[:, k])
    error = v_ref - s.vx
    st.integral = np.clip(st.integral + error * row_dt, -5.0, 5.0)
    # Feed-forward: a time-based reference's own acceleration; along a path, the braking
    # the profile asks for at the preview point, v dv/ds (the PI alone lags by seconds and
    # carries the car into a tight turn too fast).
    last = task.path_x.shape[1] - 1
    slope = (task.path_v[cols, np.minimum(ahead + 1, last)] - task.path_v[cols, ahead]) / DS
    ff = np.where(task.from_path, np.minimum(s.vx * slope, 0.0),
                  (task.speed_prog[:, k + 1] - task.speed_prog[:, k]) / row_dt)
    cmd = speed_control(error, st.integral, s.vx, task.gain, task.max_decel, vehicle, ff)
    st.drive_cmd, st.brake_cmd = cmd.drive_torque, cmd.brake_pressure


@dataclass
class SensorSchedule:
    """Which integration step each 50 Hz row reads, per sensor."""

    ages: np.ndarray
    """(rows, ring channels, n) age in steps of the CAN message each row holds."""
    corr_step: np.ndarray
    imu_index: np.ndarray
    imu_every: int
    corr_age: np.ndarray
    imu_age: np.ndarray
    ref_phases: set[int]
    """Step phases (mod substeps) at which the Correvit/IMU values are needed."""


def sensor_schedule(timings: list[ScenarioTiming], n_rows: int, config: BenchmarkConfig
                    ) -> SensorSchedule:
    """CAN message ages per row and channel; the Correvit/IMU samples the rows pick.
    Refuses timings older than the ring buffer (it would silently hand out newer values)."""
    dt, sub = config.dt, config.substeps
    group_of = np.array([CAN_GROUPS.index(g) for g in RING_CHANNELS.values()])
    ages = np.zeros((n_rows, len(RING_CHANNELS), len(timings)), dtype=np.int64)
    for i, t in enumerate(timings):
        a = t.age_steps[:n_rows]
        ages[: len(a), :, i] = a[:, group_of]
        ages[len(a):, :, i] = a[-1, group_of]
    corr_step, imu_index, imu_every = correvit_row_steps(n_rows, sub, dt, config.sensors)
    row_steps = np.arange(n_rows) * sub
    corr_age = row_steps - corr_step
    imu_age = row_steps - imu_index * imu_every
    oldest = max(int(ages.max(initial=0)), int(corr_age.max(initial=0)),
                 int(imu_age.max(initial=0)))
    if oldest >= RING:
        raise ConfigError(
            f"sensor messages up to {oldest * dt * 1e3:.0f} ms old exceed the {RING}-step "
            f"({RING * dt * 1e3:.0f} ms) ring buffer: shorten SensorParams.can_periods or "
            f"the latencies"
        )
    ref_phases = {int(a) % sub for a in np.concatenate([-corr_age[1:], -imu_age[1:]])}
    return SensorSchedule(ages, corr_step, imu_index, imu_every, corr_age, imu_age,
                          ref_phases)


@dataclass
class Actuators:
    """Steering wheel (rate-limited towards the driver's goal) and the drive/brake lags."""

    theta: np.ndarray
    drive: np.ndarray
    brake: np.ndarray

    def step(self, frac: float, st: DriverState, rate: np.ndarray, dt: float) -> None:
        goal = st.goal_prev + frac * (st.goal_next - st.goal_prev)
        self.theta = self.theta + np.clip(goal - self.theta, -rate, rate)
        self.drive = self.drive + dt / DRIVE_TIME_CONSTANT * (st.drive_cmd - self.drive)
        self.brake = self.brake + dt / BRAKE_TIME_CONSTANT * (st.brake_cmd - self.brake)


@dataclass
class SensorFilters:
    """First-order bandwidth of the yaw-rate and a_y sensors (the values CAN sends)."""

    k_yaw: float
    k_ay: float
    position: tuple[float, float, float]
    yaw: np.ndarray
    ay: np.ndarray

    @classmethod
    def create(cls, sensors, dt: float, n: int) -> SensorFilters:
        return cls(k_yaw=1 - np.exp(-2 * np.pi * sensors.yaw_rate_bandwidth_hz * dt),
                   k_ay=1 - np.exp(-2 * np.pi * sensors.lat_acc_bandwidth_hz * dt),
                   position=sensors.acc_sensor_position, yaw=np.zeros(n), ay=np.zeros(n))

    def update(self, s, out, r_before: np.ndarray) -> None:
        """Accelerometer at the ESC cluster: specific force (tyre forces / m, i.e. the CoG
        a_y + g sin(bank)), lever arm, roll/gravity, roll acceleration."""
        xs, ys, zs = self.position
        ay_sensor = (out.ay_specific + out.yaw_acc * xs - r_before**2 * ys
                     + G * np.sin(s.roll) - zs * out.roll_acc)
        self.yaw = self.yaw + self.k_yaw * (s.r - self.yaw)
        self.ay = self.ay + self.k_ay * (ay_sensor - self.ay)


TRUTH_KEYS = ("beta", "vx", "vy", "yaw_rate", "lat_acc_cog", "long_acc", "roll", "x", "y",
              "psi", "steering_wheel_angle", "speed", "bank")


class Recorder:
    """The 32-step ring buffer of sensor values and the 50 Hz rows taken from it."""

    def __init__(self, n: int, n_rows: int, sched: SensorSchedule, config: BenchmarkConfig):
        sensors, sub = config.sensors, config.substeps
        self.sched, self.sub, self.n = sched, sub, n
        self.cols = np.arange(n)
        self.ring = np.zeros((RING, len(RING_CHANNELS), n))
        self.ring_v = np.zeros((RING, 3, n))
        self.chan_rows = np.arange(len(RING_CHANNELS))[:, None]
        self.can = np.zeros((n_rows, len(RING_CHANNELS), n))
        self.truth = {k: np.zeros((n_rows, n)) for k in TRUTH_KEYS}
        self.corr = {k: np.zeros((n_rows, n)) for k in ("vx_poi", "vy_poi", "imu_yaw_rate")}
        self.correvit_position = sensors.correvit_position
        self.imu_position = sensors.imu_position
        self.raw = config.raw_streams
        if self.raw:
            self.corr_vx = np.zeros((n_rows * sub, n), dtype=np.float64)
            self.corr_vy = np.zeros_like(self.corr_vx)
            n_imu = n_rows * sub // sched.imu_every
            self.imu = {k: np.zeros((n_imu, n))
                        for k in ("acc_x", "acc_y", "acc_z", "roll_rate", "yaw_rate")}

    def push(self, j: int, s, filt: SensorFilters, act: Actuators, last) -> None:
        """Step ``j``'s sensor values into the ring (and the raw streams)."""
        jm = j % RING
        self.ring[jm, 0] = filt.yaw
        self.ring[jm, 1] = filt.ay
        self.ring[jm, 2] = act.theta
        self.ring[jm, 3:7] = s.omega
        self.ring[jm, 7] = act.brake
        self.ring[jm, 8] = s.speed
        # Correvit / IMU values are needed only at the steps the rows pick (and for raw).
        if self.raw or (j % self.sub) in self.sched.ref_phases or j < self.sub:
            cx, cy, _ = self.correvit_position
            vx_poi = s.vx - s.r * cy
            vy_poi = s.vy + s.r * cx
            self.ring_v[jm, 0] = vx_poi
            self.ring_v[jm, 1] = vy_poi
            self.ring_v[jm, 2] = s.r
            if self.raw:
                self.corr_vx[j] = vx_poi
                self.corr_vy[j] = vy_poi
                if j % self.sched.imu_every == 0:
                    self._imu_sample(j // self.sched.imu_every, s, last)

    def _imu_sample(self, q: int, s, last) -> None:
        """Specific force at the IMU in the (rolled) body frame."""
        ix, iy, _ = self.imu_position
        imu = self.imu
        imu["acc_x"][q] = last.ax_specific - last.yaw_acc * iy - s.r**2 * ix
        imu["acc_y"][q] = (last.ay_specific + last.yaw_acc * ix - s.r**2 * iy
                           + G * np.sin(s.roll))
        imu["acc_z"][q] = G * np.cos(s.roll)
        imu["roll_rate"][q] = s.roll_rate
        imu["yaw_rate"][q] = s.r

    def row(self, k: int, j: int, s, theta: np.ndarray, last, model: TwoTrackModel) -> None:
        """Row ``k`` (at step ``j``): the CAN messages it holds, the Correvit/IMU samples
        it picks and the exact states."""
        sched = self.sched
        self.can[k] = self.ring[(j - sched.ages[k]) % RING, self.chan_rows, self.cols]
        jc = (j - sched.corr_age[k]) % RING
        self.corr["vx_poi"][k] = self.ring_v[jc, 0]
        self.corr["vy_poi"][k] = self.ring_v[jc, 1]
        self.corr["imu_yaw_rate"][k] = self.ring_v[(j - sched.imu_age[k]) % RING, 2]
        tr = self.truth
        tr["beta"][k] = s.beta
        tr["vx"][k] = s.vx
        tr["vy"][k] = s.vy
        tr["yaw_rate"][k] = s.r
        tr["lat_acc_cog"][k] = last.ay
        tr["long_acc"][k] = last.ax
        tr["roll"][k] = s.roll
        tr["x"][k] = s.x
        tr["y"][k] = s.y
        tr["psi"][k] = s.psi
        tr["steering_wheel_angle"][k] = theta
        tr["speed"][k] = s.speed
        if model.slope_x is not None:
            tr["bank"][k] = model.bank(s.psi)

    def runs(self, specs, plans, n_rows_each: list[int], dt: float) -> list[ScenarioRun]:
        """Cut the padded batch into one :class:`ScenarioRun` per scenario."""
        names = list(RING_CHANNELS)
        sub, sched = self.sub, self.sched
        out = []
        for i, (spec, plan) in enumerate(zip(specs, plans, strict=True)):
            m = n_rows_each[i]
            run = ScenarioRun(
                spec=spec, plan=plan,
                can={name: self.can[:m, c, i].copy() for c, name in enumerate(names)},
                truth={key: v[:m, i].copy() for key, v in self.truth.items()},
                correvit={**{key: v[:m, i].copy() for key, v in self.corr.items()},
                          "step": sched.corr_step[:m], "imu_index": sched.imu_index[:m]},
            )
            if self.raw:
                run.raw = {
                    "correvit_vx_poi": self.corr_vx[: m * sub, i].copy(),
                    "correvit_vy_poi": self.corr_vy[: m * sub, i].copy(),
                    **{f"imu_{k}": v[: m * sub // sched.imu_every, i].copy()
                       for k, v in self.imu.items()},
                    "imu_period": np.array(sched.imu_every * dt),
                }
            out.append(run)
        return out


def _resting_outputs(n: int) -> StepOutputs:
    z = np.zeros(n)
    return StepOutputs(ax=z, ay=z, ax_specific=z, ay_specific=z, yaw_acc=z, roll_acc=z,
                       fz=np.zeros((4, n)), delta=z)


def simulate_batch(
    specs: list[ScenarioSpec],
    plans: list[ScenarioPlan],
    timings: list[ScenarioTiming],
    noise_rngs: list[np.random.Generator],
    config: BenchmarkConfig,
    on_progress: Callable[[float], None] | None = None,
) -> list[ScenarioRun]:
    """Integrate all scenarios of one batch together.

    Per integration step: sensor values into the ring; at each 50 Hz row the row's
    messages and states, then the driver's decision; actuators; the ESC (100 Hz); the
    vehicle model; the sensor filters. ``on_progress(fraction)`` is called after every
    second of simulated data with the fraction of this batch just done.
    """
    vehicle = config.vehicle
    n = len(specs)
    dt, sub = config.dt, config.substeps
    row_dt = dt * sub
    n_rows_each = [int(round(s.duration * config.output_rate_hz)) for s in specs]
    n_rows = max(n_rows_each)
    task = driver_task(specs, plans, noise_rngs, config, n_rows)
    sched = sensor_schedule(timings, n_rows, config)
    rec = Recorder(n, n_rows, sched, config)

    model = TwoTrackModel(vehicle, n, [sp.variation for sp in specs])
    v0 = np.array([pl.initial_speed for pl in plans])
    heading0 = np.arctan2(task.path_y[:, 1] - task.path_y[:, 0],
                          task.path_x[:, 1] - task.path_x[:, 0])
    s = model.initial_state(v0, x=task.path_x[:, 0], y=task.path_y[:, 0], psi=heading0)
    driver = DriverState.zeros(n)
    act = Actuators(np.zeros(n), np.zeros(n), np.zeros(n))
    filt = SensorFilters.create(config.sensors, dt, n)
    last = _resting_outputs(n)
    esc_torque = np.zeros((4, n))
    report_every = int(config.output_rate_hz)  # rows (1 s of data)

    for j in range(n_rows * sub):
        rec.push(j, s, filt, act, last)
        if j % sub == 0:
            k = j // sub
            rec.row(k, j, s, act.theta, last, model)
            driver_decision(k, s, task, driver, vehicle, row_dt)
            if on_progress is not None and k % report_every == report_every - 1:
                on_progress(report_every / n_rows)
        act.step((j % sub + 1) / sub, driver, task.rate, dt)
        r_before = s.r
        if j % ESC_EVERY == 0:  # the ESC controller runs at 100 Hz
            esc_torque, esc_active = stability_control(s, act.theta, task.mu, model,
                                                       esc_torque)
        last = model.step(s, act.theta, np.where(esc_active, 0.0, act.drive), act.brake,
                          task.mu, dt, esc_torque)
        filt.update(s, last, r_before)
    return rec.runs(specs, plans, n_rows_each, dt)
