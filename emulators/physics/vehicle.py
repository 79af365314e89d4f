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

from emulators.physics import kernels
from emulators.physics.kernels import body_step, simple_rotors
from emulators.physics.params import MOTOR, TOMBO_LINKS, G, VehicleConfig, scaled_rotor
from emulators.physics.propeller import RigidPropeller, TomboPropeller
from emulators.physics.world import DiscHit
from groundstation.core.frames import SPIN, rotor_positions_frd

RHO_AIR = 1.225
PROP_DISC_AREA_M2 = math.pi * (0.1143**2)  # 9-inch propellers (section 3.1.1)
PROP_EFFICIENCY = 0.55  # figure of merit x motor efficiency (estimate)
ROTOR_INERTIA_KGM2 = 6e-5  # rotor + propeller, the order of Table 4.1's
SPIN_F = tuple(float(x) for x in SPIN)


class SlowNoise:
    """Independent Ornstein-Uhlenbeck processes (stationary sigma, correlation time tau), stepped with
    exact discretisation; normals are drawn in blocks because one numpy call per step would cost more
    than the whole scalar physics step."""

    def __init__(self, n: int, sigma: float, tau_s: float, seed: int) -> None:
        self.n, self.sigma, self.tau_s = n, sigma, tau_s
        self.value = [0.0] * n
        self._rng = np.random.default_rng(seed)
        self._block: list[float] = []
        self._dt = -1.0
        self._a = self._b = 0.0

    def step(self, dt: float) -> list[float]:
        if dt != self._dt:
            self._dt = dt
            self._a = math.exp(-dt / self.tau_s)
            self._b = self.sigma * math.sqrt(1.0 - self._a * self._a)
        if len(self._block) < self.n:
            self._block = self._rng.standard_normal(4096 * self.n).tolist()
        a, b, v, blk = self._a, self._b, self.value, self._block
        for k in range(self.n):
            v[k] = a * v[k] + b * blk.pop()
        return v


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
    on_ground: bool = True  # resting on the ground (contact and not lifting off)
    in_contact: bool = True  # touching the ground at all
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
        self.hull_force_ned = np.zeros(3)  # obstacles pressing on the airframe (set by the world each step)
        self.hull_torque_frd = np.zeros(3)
        self.rotor_brake_torque = np.zeros(4)  # collision torque opposing each rotor (N m), for chapter 4
        self.rotor_failed = np.zeros(4, dtype=bool)
        self.last_thrust = np.zeros(4)
        # Chapter-4.1 rotors (rotor_model = "bldc"): obstacles set per step by the world.
        self.props: list[TomboPropeller] = []
        if self.config.rotor_model == "bldc":
            cls = RigidPropeller if self.config.propeller == "rigid" else TomboPropeller
            motor, links = scaled_rotor(MOTOR, TOMBO_LINKS, self.config.rotor_inertia_scale, self.config.motor_kv_scale)
            self.props = [cls(motor, links) for _ in range(4)]
            for prop_model in self.props:
                prop_model.current_limit_a = self.config.airframe.esc_current_limit_a
        self.disc_hits: list[DiscHit | None] = [None] * 4
        # The four propellers' parameters and states as rows of two arrays the compiled steps take whole
        # (each propeller keeps working on its own row: they are views).
        self._pp4 = np.zeros((4, kernels.PROP_PARAMS_LEN))
        self._y4 = np.zeros((4, kernels.PROP_STATE_LEN))
        for i, prop_model in enumerate(self.props):
            self._pp4[i], self._y4[i] = prop_model._pp, prop_model._y
            prop_model._pp, prop_model._y = self._pp4[i], self._y4[i]
        # The ESCs map a command to a voltage for the nominal rotor (what PX4's thrust curve was tuned on): a
        # heavier, lighter or faster rotor answers that voltage its own way.
        self._esc_pp4 = self._pp4
        if self.props and (self.config.rotor_inertia_scale != 1.0 or self.config.motor_kv_scale != 1.0):
            cls = type(self.props[0])
            self._esc_pp4 = np.array([cls()._pp for _ in range(4)])
        self._free = np.zeros(4)
        self._v_motor = np.zeros(4)
        self._spin_arr = np.array(SPIN_F, dtype=float)
        #: per rotor, (flight time, signed angle) inside the last step where the propeller model stepped
        #: finer than it (an impact, a wing recovering); None: the angle moved evenly across the step
        self.rotor_trace: list[list[tuple[float, float]] | None] = [None] * 4
        self.contact_impulses: list[tuple[DiscHit, np.ndarray]] = []  # (hit, impulse on the obstacle, NED)
        self._bias_fixed = tuple(float(b) for b in self.k_f_bias)
        self._bias = self._bias_fixed
        cfg = self.config
        self._air = SlowNoise(3, cfg.air_force_n, cfg.air_tau_s, cfg.noise_seed) if cfg.air_force_n > 0 else None
        self._k_f_wander = (
            SlowNoise(4, cfg.k_f_wander, cfg.k_f_wander_tau_s, cfg.noise_seed + 7919) if cfg.k_f_wander > 0 else None
        )
        self._slope = tuple(float(x) for x in self.k_f_slope)
        self._bias_fixed_arr = np.array(self._bias_fixed)
        self._bias_arr = self._bias_fixed_arr
        self._slope_arr = np.array(self._slope)
        c = self.thrust_curve
        self._curve = np.array([*c.low, *c.high, c.split_pct])
        self._rotor_params = np.array(
            [
                *c.low,
                *c.high,
                c.split_pct,
                self.k_f_nominal,
                af.motor_tau_s * self.config.rotor_inertia_scale,
                self.w_hover,
                ROTOR_INERTIA_KGM2 * self.config.rotor_inertia_scale,
                *SPIN_F,
            ]
        )
        self._rx = tuple(float(x) for x in self.rotor_pos[:, 0])
        self._ry = tuple(float(y) for y in self.rotor_pos[:, 1])
        self._j = tuple(float(j) for j in np.diag(self.inertia))
        self._j_arr = np.array(self._j)
        self._rx_arr, self._ry_arr = np.array(self._rx), np.array(self._ry)
        # Ideal induced power T^1.5 / sqrt(2 rho A), over an overall efficiency; the Tombo blade's
        # higher drag drains more current (section 3.3.3).
        self._power_scale = (1.35 if self.config.propeller == "tombo" else 1.0) / (
            math.sqrt(2.0 * RHO_AIR * PROP_DISC_AREA_M2) * PROP_EFFICIENCY
        )

    # --- step ------------------------------------------------------------------------

    def step(self, dt: float, throttle_pct: np.ndarray | list[float] | tuple[float, ...]) -> VehicleState:
        """One explicit step. Written out in scalars: numpy's per-call cost on 3-vectors would make
        the emulator slower than real time by itself (this runs 400-800 times per emulated second)."""
        s = self.state
        af = self.config.airframe
        sag = s.voltage / af.v_nom if self.config.battery_sag else 1.0
        if self._k_f_wander is not None:
            self._bias_arr = self._bias_fixed_arr + np.array(self._k_f_wander.step(dt))
            self._bias = tuple(self._bias_arr.tolist())
        contact_force = [0.0, 0.0, 0.0]
        contact_torque = [0.0, 0.0, 0.0]
        yaw_reaction = [0.0]  # chapter-4.1 rotors: the motors' reaction about z, from their torque
        self.contact_impulses = []
        if not self.props:
            s.rotor_w, s.rotor_angle, self.last_thrust = simple_rotors(
                dt, np.asarray(throttle_pct, dtype=float), s.rotor_w, s.rotor_angle, self.rotor_failed,
                self.rotor_brake_torque, self._bias_arr, self._slope_arr, sag, self._rotor_params,
            )  # fmt: skip
            thrust = self.last_thrust.tolist()
        else:
            self._step_bldc(dt, np.asarray(throttle_pct, dtype=float), sag, contact_force, contact_torque, yaw_reaction)
            thrust = self.last_thrust.tolist()
        self._battery_scalar(thrust, dt)

        # Forces and moments (eq. 3.8 geometry: M = r x F with F = -T b3), eq. 3.6, compiled.
        torque_extra = self.external_torque_frd + self.hull_torque_frd
        if self.props:
            torque_extra = torque_extra + np.array(contact_torque)
            motors_z = yaw_reaction[0]
        else:
            t0, t1, t2, t3 = thrust
            motors_z = self.c_mf * (t0 + t1 - t2 - t3)
        force = self.external_force_ned + self.hull_force_ned
        if self._air is not None:
            force = force + self._air.step(dt)
        s.r, s.v, s.p, s.omega, s.accel_body = body_step(
            dt, self.mass, self._j_arr, self.last_thrust, self._rx_arr, self._ry_arr, torque_extra, motors_z,
            force, np.array(contact_force), s.r, s.v, s.p, s.omega, af.drag_coeff if self.config.drag else 0.0,
        )  # fmt: skip
        rot = s.r
        vz = float(s.v[2])
        pz = float(s.p[2])
        t_total = thrust[0] + thrust[1] + thrust[2] + thrust[3]
        m = self.mass

        # Ground: no falling through the floor; resting on it holds the vehicle level.
        s.in_contact = pz >= self.ground_z
        if s.in_contact:
            s.p[2] = self.ground_z
            pushing_down = t_total < m * G
            if vz > 0.0 or pushing_down:
                s.v = np.zeros(3)
                s.omega = np.zeros(3)
                yaw = math.atan2(rot[1, 0], rot[0, 0])
                c, sn = math.cos(yaw), math.sin(yaw)
                s.r = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
                s.accel_body = np.array([0.0, 0.0, -G])
            s.on_ground = pushing_down
        else:
            s.on_ground = False
        s.t_s += dt
        return s

    def _step_bldc(
        self,
        dt: float,
        throttle: np.ndarray,
        sag: float,
        force: list[float],
        torque: list[float],
        yaw_reaction: list[float],
    ) -> None:
        """Chapter-4.1 rotors: the ESC sets the voltage that gives the commanded speed at V_nom, scaled by
        the battery and held within its current limit; a rotor whose disc an obstacle crosses runs the
        full model and may be struck. The free-running rotors (all four, nearly always) and the loads
        are compiled (kernels.rotor_drive, rotor_loads), on the propellers' own state rows.

        The airframe's yaw reaction is each motor's torque, reversed: Table 3.3's c_mf T (the steady
        reaction the seed measured) plus the motor torque beyond the free-air drag at that speed, which
        is what spins the rotor up or down and what fights an obstacle braking it. A braked rotor's
        thrust falls but its reaction rises (to the current limit), where c_mf T alone would fall."""
        s = self.state
        v_batt = s.voltage
        free = self._free
        for i, prop in enumerate(self.props):
            jammed = isinstance(prop, RigidPropeller) and prop.broken_t is not None
            free[i] = 1.0 if prop.rigid and self.disc_hits[i] is None and not jammed else 0.0
        self._pp4[:, kernels.PP_VBATT] = v_batt
        v_motor = self._v_motor
        kernels.rotor_drive(
            dt, throttle, sag, v_batt, self._curve, self.k_f_nominal, self._pp4, self._esc_pp4, free, self._y4, v_motor
        )  # fmt: skip
        for i, prop in enumerate(self.props):
            if free[i] != 0.0:
                self.rotor_trace[i] = None
                continue
            hit = self.disc_hits[i]
            t_prop, t_flight, spin = prop.t, s.t_s, SPIN_F[i]
            prop.trace = []
            prop.step(dt, float(v_motor[i]), hit.obstacle if hit is not None else None)
            self.rotor_trace[i] = [(t_flight + (t - t_prop), spin * a) for t, a in prop.trace]
            prop.trace = None
        s.rotor_w, s.rotor_angle, self.last_thrust = np.empty(4), np.empty(4), np.empty(4)
        yaw_reaction[0] = kernels.rotor_loads(
            self._pp4, self._y4, self._bias_arr, self._slope_arr, self.k_f_nominal, self.w_hover, self.c_mf,
            self._spin_arr, s.rotor_w, s.rotor_angle, self.last_thrust,
        )  # fmt: skip
        for i, hit in enumerate(self.disc_hits):
            if hit is None:
                continue
            ix, iy = self.props[i].hub_impulse_ns
            if ix == 0.0 and iy == 0.0:
                continue
            # Each wing is pushed back along its motion. The moment of that force about the rotor axis is
            # what brakes the rotor (the propeller model has it); the airframe feels the force itself through
            # the motor bearing, at the hub: the impulse over the step, as a mean force.
            spin = SPIN_F[i]
            px, py = self._rx[i], self._ry[i]
            fx, fy = ix / dt, spin * iy / dt
            force[0] += fx
            force[1] += fy
            # In the rotor plane at the hub (z = 0): no roll or pitch moment, only yaw.
            torque[2] += px * fy - py * fx
            self.contact_impulses.append((hit, -(s.r @ np.array([fx, fy, 0.0])) * dt))

    def esc_currents_a(self) -> list[float]:
        """Each ESC's current as its telemetry reports it (A, drawn from the pack: the ESC's shunt is on
        the supply side). Chapter-4.1 rotors: the winding current times the duty cycle V_motor / V_batt,
        at least 0 (a rotor braking back to a lower speed feeds the pack; telemetry reports 0); a braked
        rotor's current rises towards the ESC's limit while its speed falls, which is what a strike looks
        like to PX4's motor failure check. Chapter-3 rotors: each rotor's share of the induced-power model
        the battery uses."""
        s = self.state
        if not self.props:
            return [t**1.5 * self._power_scale / max(s.voltage, 1.0) if t > 0.0 else 0.0 for t in self.last_thrust]
        out = []
        for i, prop in enumerate(self.props):
            applied = kernels.esc_voltage(prop._pp, float(self._v_motor[i]), prop.w1)
            out.append(max(0.0, prop.i * applied / max(prop.supply_v, 1.0)))
        return out

    def _battery_scalar(self, thrust: list[float], dt: float) -> None:
        af = self.config.airframe
        s = self.state
        power_w = sum(t**1.5 for t in thrust if t > 0.0) * self._power_scale
        v_oc = af.v_nom - 2.0 * min(1.0, s.charge_used_ah / af.battery_capacity_ah)  # 16.8 V -> 14.8 V
        current = power_w / max(s.voltage, 1.0)
        s.current_a = current
        s.charge_used_ah += current * dt / 3600.0
        s.voltage = v_oc - current * af.battery_r_ohm if self.config.battery_sag else af.v_nom
