"""6-DoF quadrotor: rigid body (eqs. 3.3-3.6), X mixer geometry (eq. 3.8), motors, thrust, battery, ground.

World NED, body FRD, like chapter 3 and PX4. The ESC turns a throttle command
into the speed that makes Table 3.3's thrust at nominal voltage; the motor
follows with a first-order lag; the real thrust is k_F,i(ω) ω² with the
per-rotor, speed-dependent coefficient errors of section 3.3.3, and the rotor
speed scales with the battery voltage, so thrust goes as (V/V_nom)². Rotor
angles are integrated for the encoder board. Everything is vectorised over
the four rotors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from groundstation.frames import SPIN, expm_so3, rotor_positions_frd
from groundstation.params import G, VehicleConfig

E3 = np.array([0.0, 0.0, 1.0])
RHO_AIR = 1.225
PROP_DISC_AREA_M2 = math.pi * (0.1143**2)  # 9-inch propellers (section 3.1.1)
PROP_EFFICIENCY = 0.55  # figure of merit x motor efficiency (estimate)


@dataclass
class VehicleState:
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))  # NED, m
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))  # NED, m/s
    r: np.ndarray = field(default_factory=lambda: np.eye(3))  # body FRD -> NED
    omega: np.ndarray = field(default_factory=lambda: np.zeros(3))  # body rates, rad/s
    rotor_w: np.ndarray = field(default_factory=lambda: np.zeros(4))  # rotor speeds, rad/s (magnitude)
    rotor_angle: np.ndarray = field(default_factory=lambda: np.zeros(4))  # signed, rad, as the encoders see them
    voltage: float = 16.8
    charge_used_ah: float = 0.0
    current_a: float = 0.0
    on_ground: bool = True
    accel_body: np.ndarray = field(default_factory=lambda: np.zeros(3))  # specific force (IMU), m/s^2
    t_s: float = 0.0

    @property
    def rotor_rpm(self) -> np.ndarray:
        return self.rotor_w * 60.0 / (2.0 * math.pi)


class Vehicle:
    """The physical quadrotor, stepped with explicit time steps (lock-step friendly)."""

    def __init__(self, config: VehicleConfig | None = None, ground_z: float = 0.0) -> None:
        self.config = config or VehicleConfig()
        af = self.config.airframe
        self.mass = af.mass_kg * self.config.mass_scale + 0.0
        self.inertia = np.diag(af.inertia_kgm2) * self.config.inertia_scale
        self.inertia_inv = np.linalg.inv(self.inertia)
        self.rotor_pos = rotor_positions_frd(af.l_m, af.d_m)
        prop = self.config.prop
        self.k_f_nominal = prop.k_f
        self.thrust_curve = prop.thrust
        self.c_mf = prop.c_mf
        self.k_f_bias = np.asarray(self.config.k_f_bias)
        self.k_f_slope = np.asarray(self.config.k_f_slope)
        self.w_hover = math.sqrt(af.mass_kg * G / 4.0 / self.k_f_nominal)
        self.ground_z = ground_z
        self.state = VehicleState(voltage=af.v_nom)
        self.external_force_ned = np.zeros(3)  # disturbance knob (N)
        self.external_torque_frd = np.zeros(3)  # disturbance knob (N m)
        self.rotor_brake_torque = np.zeros(4)  # collision torque opposing each rotor (N m), for chapter 4
        self.rotor_failed = np.zeros(4, dtype=bool)
        self.last_thrust = np.zeros(4)

    # --- models ------------------------------------------------------------------

    def k_f(self, w: np.ndarray) -> np.ndarray:
        """Speed-dependent, per-rotor thrust coefficient (eq. 3.20)."""
        return self.k_f_nominal * (1.0 + self.k_f_bias + self.k_f_slope * (w / self.w_hover - 1.0))

    def commanded_speed(self, throttle_pct: np.ndarray) -> np.ndarray:
        """What the ESC drives the motor to: the speed that makes the Table 3.3 thrust at V_nom, times V/V_nom."""
        t_nom = self.thrust_curve.thrust_n(throttle_pct)
        w_nom = np.sqrt(t_nom / self.k_f_nominal)
        if self.config.battery_sag:
            w_nom = w_nom * (self.state.voltage / self.config.airframe.v_nom)
        return np.where(self.rotor_failed, 0.0, w_nom)

    def _battery(self, thrust: np.ndarray, dt: float) -> None:
        af = self.config.airframe
        s = self.state
        # Ideal induced power per rotor T^1.5 / sqrt(2 rho A), over an overall efficiency.
        power_w = float(np.sum(np.maximum(thrust, 0.0) ** 1.5)) / math.sqrt(2.0 * RHO_AIR * PROP_DISC_AREA_M2)
        power_w /= PROP_EFFICIENCY
        if self.config.propeller == "tombo":
            power_w *= 1.35  # section 3.3.3: the Tombo blade's higher drag drains more current
        v_oc = af.v_nom - 2.0 * min(1.0, s.charge_used_ah / af.battery_capacity_ah)  # 16.8 V -> 14.8 V
        current = power_w / max(s.voltage, 1.0)
        s.current_a = current
        s.charge_used_ah += current * dt / 3600.0
        s.voltage = v_oc - current * af.battery_r_ohm if self.config.battery_sag else af.v_nom

    # --- step ------------------------------------------------------------------------

    def step(self, dt: float, throttle_pct: np.ndarray) -> VehicleState:
        s = self.state
        af = self.config.airframe
        # Motors: first-order lag to the ESC's target, minus collision braking.
        w_cmd = self.commanded_speed(np.asarray(throttle_pct, dtype=float))
        w = s.rotor_w + (w_cmd - s.rotor_w) * (dt / af.motor_tau_s)
        if np.any(self.rotor_brake_torque):
            j_rotor = 6e-5  # kg m^2, rotor + propeller (order of Table 4.1's)
            w = w - self.rotor_brake_torque / j_rotor * dt
        w = np.maximum(w, 0.0)
        s.rotor_w = w
        s.rotor_angle = s.rotor_angle + SPIN * w * dt
        thrust = self.k_f(w) * w * w
        self.last_thrust = thrust
        self._battery(thrust, dt)

        # Forces and moments (eq. 3.8 geometry: M = r x F with F = -T b3).
        t_total = float(thrust.sum())
        m_roll = float(-(self.rotor_pos[:, 1] * thrust).sum())
        m_pitch = float((self.rotor_pos[:, 0] * thrust).sum())
        m_yaw = float((self.c_mf * SPIN * thrust).sum())
        moment = np.array([m_roll, m_pitch, m_yaw]) + self.external_torque_frd
        force = -t_total * (s.r @ E3) + self.mass * G * E3 + self.external_force_ned
        if self.config.drag:
            force = force - af.drag_coeff * np.linalg.norm(s.v) * s.v

        # Translational (eqs. 3.3, 3.4) and rotational (eqs. 3.5, 3.6) dynamics, semi-implicit Euler.
        acc = force / self.mass
        s.accel_body = s.r.T @ (acc - G * E3)
        omega_dot = self.inertia_inv @ (moment - np.cross(s.omega, self.inertia @ s.omega))
        s.omega = s.omega + omega_dot * dt
        s.v = s.v + acc * dt
        s.p = s.p + s.v * dt
        s.r = s.r @ expm_so3(s.omega * dt)

        # Ground: no falling through the floor; resting on it holds the vehicle level.
        if s.p[2] >= self.ground_z:
            s.p[2] = self.ground_z
            pushing_down = t_total < self.mass * G
            if s.v[2] > 0.0 or pushing_down:
                s.v = np.zeros(3)
                s.omega = np.zeros(3)
                yaw = math.atan2(s.r[1, 0], s.r[0, 0])
                c, sn = math.cos(yaw), math.sin(yaw)
                s.r = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
                s.accel_body = np.array([0.0, 0.0, -G])
            s.on_ground = pushing_down
        else:
            s.on_ground = False
        s.t_s += dt
        return s
