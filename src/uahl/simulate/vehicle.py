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
- Wheels: ``J ω̇ = T_drive − T_brake − R F_x − f_r F_z R``; rear- or front-wheel drive
  (``SimVehicle.driven_axle``) through an open differential (equal torque left/right).
  Integrated linearly-implicitly (the tyre's slip stiffness enters the denominator), so
  the stiff wheel mode (time constant
  ``J v / (K_x R²)``, a few ms at low speed) is stable at the 2 ms step.
- Body: ``m (v̇x − r vy) = ΣF_x − ½ρ c_d A vx|vx| + m g_x``, ``m (v̇y + r vx) = ΣF_y +
  m g_y``, ``I_z ṙ = Σ(x_i F_y,i − y_i F_x,i)``; semi-implicit (symplectic) Euler at 500 Hz.
- Variation per scenario (:class:`~uahl.simulate.config.VehicleVariation`): cornering
  stiffness factors per axle; a payload ``m_p`` at ``x_p`` gives ``m = m_0 + m_p``, the CoG
  moves forward by ``Δx = m_p x_p / m`` (``l_f − Δx``, ``l_r + Δx``), ``I_z = I_z0 + m_0 Δx² +
  m_p (x_p − Δx)²``; the springs (roll stiffness) and the tyres' rated load ``F_z0`` (load
  sensitivity) stay nominal. A rear steer offset (thrust angle, ply steer) turns both rear
  wheels' frames by a fixed angle. Road: a plane with gradient ``s`` downhill towards heading
  ``χ``: ``g_x = g s' cos(ψ − χ)``, ``g_y = g s' sin(χ − ψ)``, ``s' = sin(atan s)`` (bank
  ``= asin(−g_y/g)``, positive right side down like the roll angle). Roll and load
  transfer are driven by the specific force (tyre forces / m), which is also what an
  accelerometer reads; the normal load's ``cos`` of the slope (≥ 0.9998) is neglected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uahl.signals import G
from uahl.simulate.config import SimVehicle, VehicleVariation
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
    ax_specific: np.ndarray
    """Specific force (what an accelerometer at the CoG reads, before roll), x: ax − g_x."""
    ay_specific: np.ndarray
    """Specific force, y: ay − g_y = ay + g sin(bank)."""
    yaw_acc: np.ndarray
    roll_acc: np.ndarray
    fz: np.ndarray
    delta: np.ndarray
    """Mean road-wheel steer angle, rad."""


class TwoTrackModel:
    """The vehicle of :class:`SimVehicle` for ``n`` scenarios in parallel.

    ``variations``: one :class:`VehicleVariation` per scenario (``None``: all nominal, flat
    road; then every parameter is the scalar of :class:`SimVehicle`, as before).
    """

    def __init__(self, vehicle: SimVehicle, n: int,
                 variations: list[VehicleVariation] | None = None) -> None:
        self.vehicle = vehicle
        self.n = n
        p = vehicle.params
        self.l = p.wheelbase
        self.tf, self.tr = p.track_front, p.track_rear
        self.h = p.cog_height
        self.radius = p.wheel_radius
        col = np.ones((4, 1))
        self.yw = np.array([[self.tf / 2], [-self.tf / 2], [self.tr / 2], [-self.tr / 2]])
        fz0 = np.array([[p.mass * G * p.lr / (2 * self.l)]] * 2
                       + [[p.mass * G * p.lf / (2 * self.l)]] * 2)
        self.fz_rated = fz0
        """Tyres' nominal load F_z0 (the load-sensitivity reference), N."""
        c_alpha0 = np.array(
            [[p.cornering_stiffness_front / 2]] * 2 + [[p.cornering_stiffness_rear / 2]] * 2
        )
        self.slope_x = self.slope_y = None
        if variations is not None and len(variations) != n:
            raise ValueError(f"TwoTrackModel: {len(variations)} variations for n = {n}")
        if variations is None or all(v.is_nominal for v in variations):
            self.m, self.iz = p.mass, p.yaw_inertia
            self.lf, self.lr = p.lf, p.lr
            self.xw = np.array([[self.lf], [self.lf], [-self.lr], [-self.lr]])
            self.fz_static = fz0
            self.c_alpha0 = c_alpha0
        else:
            mp = np.array([v.payload_mass for v in variations])
            xp = np.array([v.payload_x for v in variations])
            self.m = p.mass + mp
            dx = mp * xp / self.m
            self.iz = p.yaw_inertia + p.mass * dx**2 + mp * (xp - dx) ** 2
            self.lf, self.lr = p.lf - dx, p.lr + dx
            self.xw = np.stack([self.lf, self.lf, -self.lr, -self.lr])
            self.fz_static = np.stack([self.m * G * self.lr / (2 * self.l)] * 2
                                      + [self.m * G * self.lf / (2 * self.l)] * 2)
            factors = np.array([[v.stiffness_factor_front] * 2 + [v.stiffness_factor_rear] * 2
                                for v in variations]).T
            self.c_alpha0 = c_alpha0 * factors
            slope = np.array([v.road_slope for v in variations])
            if np.any(slope > 0):
                s_eff = G * np.sin(np.arctan(slope))
                chi = np.array([v.road_slope_direction for v in variations])
                # g_x = g s' cos(ψ − χ) = A cos ψ + B sin ψ, g_y = B cos ψ − A sin ψ
                self.slope_x, self.slope_y = s_eff * np.cos(chi), s_eff * np.sin(chi)
        self.inertia = np.array(
            [[vehicle.wheel_inertia_front]] * 2 + [[vehicle.wheel_inertia_rear]] * 2
        )
        self.brake_gain = np.array(
            [[vehicle.brake_gain_front]] * 2 + [[vehicle.brake_gain_rear]] * 2
        )
        # Open differential on the driven axle: equal torque left and right.
        front = vehicle.driven_axle == "front"
        self.drive_share = np.array([[0.5 * front], [0.5 * front], [0.5 * (not front)],
                                     [0.5 * (not front)]])
        self._cos = np.ones((4, n)) * col
        self._sin = np.zeros((4, n))
        if variations is not None and any(v.rear_steer_offset != 0 for v in variations):
            # Rear wheels' fixed steer (thrust angle, ply steer): set once, never changes.
            toe = np.array([v.rear_steer_offset for v in variations])
            self._cos[2:] = np.cos(toe)
            self._sin[2:] = np.sin(toe)
        self.k_roll = vehicle.roll_stiffness
        self.d_roll = vehicle.roll_damping
        self.h_roll = vehicle.roll_lever
        self.h_rc = vehicle.roll_axis_height
        self.chi_f = vehicle.roll_stiffness_share_front
        self.drag = 0.5 * vehicle.air_density * vehicle.drag_area

    def gravity(self, psi: np.ndarray) -> tuple[np.ndarray | float, np.ndarray | float]:
        """Body-frame gravity components ``(g_x, g_y)`` on the sloped road at heading ψ, m/s²."""
        if self.slope_x is None:
            return 0.0, 0.0
        c, s = np.cos(psi), np.sin(psi)
        return self.slope_x * c + self.slope_y * s, self.slope_y * c - self.slope_x * s

    def bank(self, psi: np.ndarray) -> np.ndarray:
        """Road bank angle at heading ψ (positive: right side down, like the roll), rad."""
        _, gy = self.gravity(psi)
        return np.arcsin(np.clip(-np.asarray(gy) / G, -1.0, 1.0)) * np.ones(self.n)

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

        ``drive_torque``: total torque at the driven axle, N m (≥ 0); ``brake_pressure``: bar (≥ 0);
        ``mu``: road friction per scenario; ``wheel_brake_torque``: optional ``(4, n)``
        extra per-wheel brake torque, N m (the stability control's interventions).
        """
        tyre = self.vehicle.tyre
        delta = steering_wheel_angle / self.vehicle.params.steering_ratio
        v_long, v_lat, v_den = self.wheel_velocities(s, delta)
        alpha_ss = -np.arctan(v_lat / v_den)
        s.alpha = relax(s.alpha, alpha_ss, v_long, dt, tyre.relaxation_length)
        kappa = (s.omega * self.radius - v_long) / v_den
        fz = self.vertical_loads(s)
        fx, fy, _ = combined_forces(s.alpha, kappa, fz, mu, self.c_alpha0, self.fz_rated, tyre)
        torque = self.wheel_torques(fx, fz, drive_torque, brake_pressure, wheel_brake_torque)
        self.integrate_wheels(s, torque, fz, v_den, dt)
        acc = self.body_accelerations(s, fx, fy)
        self.integrate_body(s, acc, dt)
        return StepOutputs(**acc, fz=fz, delta=delta)

    # -- the physics: pure functions of the state and the inputs ---------------------------

    def wheel_velocities(self, s: VehicleState, delta: np.ndarray) -> tuple[np.ndarray, ...]:
        """Each wheel centre's velocity ``(vx − r y_i, vy + r x_i)`` in its own (steered)
        frame: longitudinal, lateral and the floored slip denominator. Sets the wheels'
        steer-angle cosines/sines used by :meth:`body_accelerations`."""
        d_fl, d_fr = self.wheel_steer(delta)
        cs, sn = self._cos, self._sin
        cs[0], cs[1] = np.cos(d_fl), np.cos(d_fr)
        sn[0], sn[1] = np.sin(d_fl), np.sin(d_fr)
        vxw = s.vx - s.r * self.yw
        vyw = s.vy + s.r * self.xw
        v_long = vxw * cs + vyw * sn
        v_lat = vyw * cs - vxw * sn
        return v_long, v_lat, np.maximum(np.abs(v_long), V_FLOOR)

    def vertical_loads(self, s: VehicleState) -> np.ndarray:
        """(4, n) F_z: static loads, roll-centre + elastic lateral transfer, quasi-static
        pitch ``m a_x h / (2 l)`` per wheel (a_x, a_y low-passed), floored at 1 N."""
        roll_moment = self.k_roll * s.roll + self.d_roll * s.roll_rate
        may = self.m * s.ay_filt * self.h_rc
        dfz_f = (may * (self.lr / self.l) + self.chi_f * roll_moment) / self.tf
        dfz_r = (may * (self.lf / self.l) + (1.0 - self.chi_f) * roll_moment) / self.tr
        dfz_x = self.m * s.ax_filt * self.h / (2.0 * self.l)
        fz = np.empty((4, self.n))
        fs = self.fz_static
        fz[0] = fs[0] - dfz_x - dfz_f
        fz[1] = fs[1] - dfz_x + dfz_f
        fz[2] = fs[2] + dfz_x - dfz_r
        fz[3] = fs[3] + dfz_x + dfz_r
        np.maximum(fz, 1.0, out=fz)
        return fz

    def wheel_torques(self, fx, fz, drive_torque, brake_pressure, wheel_brake_torque):
        """Net torque on each wheel: ``T_drive − T_brake − R F_x − f_r F_z R``, N m."""
        tyre = self.vehicle.tyre
        torque = (
            self.drive_share * drive_torque
            - self.brake_gain * brake_pressure
            - self.radius * (fx + tyre.rolling_resistance * fz)
        )
        if wheel_brake_torque is not None:
            torque = torque - wheel_brake_torque
        return torque

    def body_accelerations(self, s: VehicleState, fx: np.ndarray,
                           fy: np.ndarray) -> dict[str, np.ndarray]:
        """Tyre forces into the body frame; ``a = ΣF/m + g_road``, ``ṙ = M_z/I_z``, and
        ``I_φ φ̈ = m h' (a_y,spec cos φ + g sin φ) − K_φ φ − D_φ φ̇``."""
        cs, sn = self._cos, self._sin
        fxb = fx * cs - fy * sn
        fyb = fx * sn + fy * cs
        fx_tot = fxb.sum(axis=0) - self.drag * s.vx * np.abs(s.vx)
        fy_tot = fyb.sum(axis=0)
        mz = (self.xw * fyb - self.yw * fxb).sum(axis=0)
        ax_spec = fx_tot / self.m
        ay_spec = fy_tot / self.m
        gx, gy = self.gravity(s.psi)
        roll_moment = self.k_roll * s.roll + self.d_roll * s.roll_rate
        roll_acc = (
            self.m * self.h_roll * (ay_spec * np.cos(s.roll) + G * np.sin(s.roll)) - roll_moment
        ) / self.vehicle.roll_inertia
        return {"ax": ax_spec + gx, "ay": ay_spec + gy, "ax_specific": ax_spec,
                "ay_specific": ay_spec, "yaw_acc": mz / self.iz, "roll_acc": roll_acc}

    # -- the integration -------------------------------------------------------------------

    def integrate_wheels(self, s: VehicleState, torque: np.ndarray, fz: np.ndarray,
                         v_den: np.ndarray, dt: float) -> None:
        """``J ω̇ = T``, linearly implicit in the slip stiffness (stable stiff wheel mode)."""
        k_slip = self.vehicle.tyre.long_stiffness_per_load * fz
        denom = self.inertia + dt * self.radius**2 * k_slip / v_den
        s.omega = np.maximum(s.omega + dt * torque / denom, 0.0)

    @staticmethod
    def integrate_body(s: VehicleState, acc: dict[str, np.ndarray], dt: float) -> None:
        """Semi-implicit (symplectic) Euler: each update uses the states already advanced."""
        s.vx = s.vx + dt * (acc["ax"] + s.r * s.vy)
        s.vy = s.vy + dt * (acc["ay"] - s.r * s.vx)
        s.r = s.r + dt * acc["yaw_acc"]
        s.roll_rate = s.roll_rate + dt * acc["roll_acc"]
        s.roll = s.roll + dt * s.roll_rate
        s.psi = s.psi + dt * s.r
        c, si = np.cos(s.psi), np.sin(s.psi)
        s.x = s.x + dt * (s.vx * c - s.vy * si)
        s.y = s.y + dt * (s.vx * si + s.vy * c)
        k = dt / LOAD_TRANSFER_TIME_CONSTANT
        s.ax_filt = s.ax_filt + k * (acc["ax_specific"] - s.ax_filt)
        s.ay_filt = s.ay_filt + k * (acc["ay_specific"] - s.ay_filt)
