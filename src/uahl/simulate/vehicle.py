"""Nonlinear two-track vehicle model, vectorised over many scenarios at once.

States per scenario (numpy arrays of shape ``(n,)``, wheels ``(4, n)`` in the order
FL, FR, RL, RR): planar position ``x, y``, yaw ``psi``, body velocities ``vx, vy``, yaw
rate ``r``, roll angle and rate, four wheel spin rates ``omega`` and four relaxed slip
angles ``alpha``. ISO 8855: x forward, y left, z up; roll positive right side down (the
body rolls to the right, i.e. positive, in a left turn).

Physics (facts file, ``../shared/docs/vehicle-facts.md``):

- Wheel kinematics: velocity of each wheel centre ``(vx − r y_i, vy + r x_i)`` rotated into
  the wheel frame by its steer angle (partial Ackermann on the front axle).
- Slip: ``α_ss = −atan(v_lat / |v_long|)``, relaxed to ``α`` (first order, length σ);
  ``κ = (ω R − v_long) / |v_long|``. Denominators are floored at 1 m/s (the benchmark
  never drives slower than ≈ 2.5 m/s).
- Tyres: :mod:`uahl.simulate.tyres` (Magic Formula, combined slip, friction circle).
- Vertical loads: static axle loads, quasi-static longitudinal transfer ``m a_x h / l``
  with a low-passed ``a_x``, and lateral transfer through the roll degree of freedom:
  per axle ``(m a_y (l_other/l) h_rc + χ (K_φ φ + D_φ φ̇)) / T`` (roll-centre part plus
  the elastic part carried by the springs/anti-roll bars with front share χ_f).
  At steady state the total equals ``m a_y h + m h' g φ`` (the facts file's formula plus
  the small roll-displacement term).
- Roll: ``I_φ φ̈ = m h' (a_y cos φ + g sin φ) − K_φ φ − D_φ φ̇`` with ``K_φ`` set from the
  roll gradient (≈ 5 °/g).
- Wheels: ``J ω̇ = T_drive − T_brake − R F_x − f_r F_z R``; rear-wheel drive through an
  open differential (equal torque left/right). Integrated linearly-implicitly (the
  tyre's slip stiffness enters the denominator), so the stiff wheel mode (time constant
  ``J v / (K_x R²)``, a few ms at low speed) is stable at the 2 ms step.
- Body: ``m (v̇x − r vy) = ΣF_x − ½ρ c_d A vx|vx|``, ``m (v̇y + r vx) = ΣF_y``,
  ``I_z ṙ = Σ(x_i F_y,i − y_i F_x,i)``; semi-implicit (symplectic) Euler at 500 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uahl.simulate.config import G, SimVehicle
from uahl.simulate.tyres import combined_forces, relax

V_FLOOR = 1.0
"""m/s: floor of the slip denominators (keeps the slip definitions finite at standstill)."""
LOAD_TRANSFER_TIME_CONSTANT = 0.03
"""s: low-pass on a_x / a_y for the load transfer (breaks the algebraic loop, like the
pitch/roll dynamics the quasi-static model leaves out)."""


@dataclass
class VehicleState:
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    r: np.ndarray
    roll: np.ndarray
    roll_rate: np.ndarray
    omega: np.ndarray
    """(4, n) wheel spin rates, rad/s."""
    alpha: np.ndarray
    """(4, n) relaxed slip angles, rad."""
    ax_filt: np.ndarray
    ay_filt: np.ndarray

    @property
    def beta(self) -> np.ndarray:
        """Sideslip angle at the CoG, rad."""
        return np.arctan2(self.vy, self.vx)

    @property
    def speed(self) -> np.ndarray:
        return np.hypot(self.vx, self.vy)


@dataclass
class StepOutputs:
    """Quantities of the last step that sensors need (all ``(n,)`` except ``fz``)."""

    ax: np.ndarray
    """Longitudinal acceleration of the CoG in the body frame (v̇x − r vy), m/s²."""
    ay: np.ndarray
    """Lateral acceleration of the CoG in the body frame (v̇y + r vx), m/s²."""
    yaw_acc: np.ndarray
    roll_acc: np.ndarray
    fz: np.ndarray
    delta: np.ndarray
    """Mean road-wheel steer angle, rad."""


class TwoTrackModel:
    """The vehicle of :class:`SimVehicle` for ``n`` scenarios in parallel."""

    def __init__(self, vehicle: SimVehicle, n: int) -> None:
        self.vehicle = vehicle
        self.n = n
        p = vehicle.params
        self.m, self.iz = p.mass, p.yaw_inertia
        self.l, self.lf, self.lr = p.wheelbase, p.lf, p.lr
        self.tf, self.tr = p.track_front, p.track_rear
        self.h = p.cog_height
        self.radius = p.wheel_radius
        col = np.ones((4, 1))
        self.xw = np.array([[self.lf], [self.lf], [-self.lr], [-self.lr]])
        self.yw = np.array([[self.tf / 2], [-self.tf / 2], [self.tr / 2], [-self.tr / 2]])
        fz_front = self.m * G * self.lr / (2 * self.l)
        fz_rear = self.m * G * self.lf / (2 * self.l)
        self.fz_static = np.array([[fz_front]] * 2 + [[fz_rear]] * 2)
        self.c_alpha0 = np.array(
            [[p.cornering_stiffness_front / 2]] * 2 + [[p.cornering_stiffness_rear / 2]] * 2
        )
        self.inertia = np.array(
            [[vehicle.wheel_inertia_front]] * 2 + [[vehicle.wheel_inertia_rear]] * 2
        )
        self.brake_gain = np.array(
            [[vehicle.brake_gain_front]] * 2 + [[vehicle.brake_gain_rear]] * 2
        )
        self.drive_share = np.array([[0.0], [0.0], [0.5], [0.5]])
        self._cos = np.ones((4, n)) * col
        self._sin = np.zeros((4, n))
        self.k_roll = vehicle.roll_stiffness
        self.d_roll = vehicle.roll_damping
        self.h_roll = vehicle.roll_lever
        self.h_rc = vehicle.roll_axis_height
        self.chi_f = vehicle.roll_stiffness_share_front
        self.drag = 0.5 * vehicle.air_density * vehicle.drag_area

    def initial_state(self, speed: np.ndarray, x: np.ndarray | None = None,
                      y: np.ndarray | None = None, psi: np.ndarray | None = None) -> VehicleState:
        """Straight-line driving at ``speed`` (m/s), wheels rolling freely."""
        n = self.n
        speed = np.broadcast_to(np.asarray(speed, dtype=float), (n,)).copy()
        zeros = np.zeros(n)
        return VehicleState(
            x=zeros.copy() if x is None else np.asarray(x, float).copy(),
            y=zeros.copy() if y is None else np.asarray(y, float).copy(),
            psi=zeros.copy() if psi is None else np.asarray(psi, float).copy(),
            vx=speed,
            vy=zeros.copy(),
            r=zeros.copy(),
            roll=zeros.copy(),
            roll_rate=zeros.copy(),
            omega=np.tile(speed / self.radius, (4, 1)),
            alpha=np.zeros((4, n)),
            ax_filt=zeros.copy(),
            ay_filt=zeros.copy(),
        )

    def wheel_steer(self, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Front left / right road-wheel angles with partial Ackermann geometry."""
        t = np.tan(delta)
        half = 0.5 * self.tf * t
        left = np.arctan(self.l * t / (self.l - half))
        right = np.arctan(self.l * t / (self.l + half))
        a = self.vehicle.ackermann
        return delta + a * (left - delta), delta + a * (right - delta)

    def step(
        self,
        s: VehicleState,
        steering_wheel_angle: np.ndarray,
        drive_torque: np.ndarray,
        brake_pressure: np.ndarray,
        mu: np.ndarray,
        dt: float,
        wheel_brake_torque: np.ndarray | None = None,
    ) -> StepOutputs:
        """Advance ``s`` in place by ``dt``.

        ``drive_torque``: total rear-axle torque, N m (≥ 0); ``brake_pressure``: bar (≥ 0);
        ``mu``: road friction per scenario; ``wheel_brake_torque``: optional ``(4, n)``
        extra per-wheel brake torque, N m (the stability control's interventions).
        """
        veh = self.vehicle
        tyre = veh.tyre
        delta = steering_wheel_angle / veh.params.steering_ratio
        d_fl, d_fr = self.wheel_steer(delta)
        cs, sn = self._cos, self._sin
        cs[0], cs[1] = np.cos(d_fl), np.cos(d_fr)
        sn[0], sn[1] = np.sin(d_fl), np.sin(d_fr)

        vxw = s.vx - s.r * self.yw
        vyw = s.vy + s.r * self.xw
        v_long = vxw * cs + vyw * sn
        v_lat = vyw * cs - vxw * sn
        v_den = np.maximum(np.abs(v_long), V_FLOOR)
        alpha_ss = -np.arctan(v_lat / v_den)
        s.alpha = relax(s.alpha, alpha_ss, v_long, dt, tyre.relaxation_length)
        kappa = (s.omega * self.radius - v_long) / v_den

        # Vertical loads (roll-centre + elastic lateral transfer, quasi-static pitch).
        roll_moment = self.k_roll * s.roll + self.d_roll * s.roll_rate
        may = self.m * s.ay_filt * self.h_rc
        dfz_f = (may * (self.lr / self.l) + self.chi_f * roll_moment) / self.tf
        dfz_r = (may * (self.lf / self.l) + (1.0 - self.chi_f) * roll_moment) / self.tr
        dfz_x = self.m * s.ax_filt * self.h / (2.0 * self.l)
        fz = np.empty((4, self.n))
        fz[0] = self.fz_static[0, 0] - dfz_x - dfz_f
        fz[1] = self.fz_static[1, 0] - dfz_x + dfz_f
        fz[2] = self.fz_static[2, 0] + dfz_x - dfz_r
        fz[3] = self.fz_static[3, 0] + dfz_x + dfz_r
        np.maximum(fz, 1.0, out=fz)

        fx, fy, _ = combined_forces(s.alpha, kappa, fz, mu, self.c_alpha0, self.fz_static, tyre)

        # Wheel spin, linearly implicit in the slip stiffness.
        torque = (
            self.drive_share * drive_torque
            - self.brake_gain * brake_pressure
            - self.radius * (fx + tyre.rolling_resistance * fz)
        )
        if wheel_brake_torque is not None:
            torque = torque - wheel_brake_torque
        k_slip = tyre.long_stiffness_per_load * fz
        denom = self.inertia + dt * self.radius**2 * k_slip / v_den
        s.omega = np.maximum(s.omega + dt * torque / denom, 0.0)

        fxb = fx * cs - fy * sn
        fyb = fx * sn + fy * cs
        fx_tot = fxb.sum(axis=0) - self.drag * s.vx * np.abs(s.vx)
        fy_tot = fyb.sum(axis=0)
        mz = (self.xw * fyb - self.yw * fxb).sum(axis=0)
        ax = fx_tot / self.m
        ay = fy_tot / self.m
        yaw_acc = mz / self.iz
        roll_acc = (
            self.m * self.h_roll * (ay * np.cos(s.roll) + G * np.sin(s.roll)) - roll_moment
        ) / veh.roll_inertia

        s.vx = s.vx + dt * (ax + s.r * s.vy)
        s.vy = s.vy + dt * (ay - s.r * s.vx)
        s.r = s.r + dt * yaw_acc
        s.roll_rate = s.roll_rate + dt * roll_acc
        s.roll = s.roll + dt * s.roll_rate
        s.psi = s.psi + dt * s.r
        c, si = np.cos(s.psi), np.sin(s.psi)
        s.x = s.x + dt * (s.vx * c - s.vy * si)
        s.y = s.y + dt * (s.vx * si + s.vy * c)
        k = dt / LOAD_TRANSFER_TIME_CONSTANT
        s.ax_filt = s.ax_filt + k * (ax - s.ax_filt)
        s.ay_filt = s.ay_filt + k * (ay - s.ay_filt)
        return StepOutputs(ax=ax, ay=ay, yaw_acc=yaw_acc, roll_acc=roll_acc, fz=fz,
                           delta=delta)
