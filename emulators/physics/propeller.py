"""Motorised propellers under collision (seed section 4.1): a BLDC motor driving a Tombo propeller
modelled as three links (hub + two wings on soft joints), or a rigid propeller that can break.

Equations. Generalised coordinates: motor current i and link angles θ1 (hub), θ2, θ3 (wings,
relative to the hub). Derived from the Lagrangian of eqs. 4.14-4.22 and checked against eqs.
4.24-4.37, with the printed typos corrected: the rotor equation has the motor's viscous term
-b_m θ̇1 (missing in eq. 4.35); the contact stiffness in eq. 4.10 is k_c, not the joint's k; the
damped frequency is ω0 sqrt(1 - ζ²); the back-EMF opposes the supply (L di/dt = V - K_b θ̇1 - R i).

    M(θ) [θ̈1 θ̈2 θ̈3]^T = Q,   M = [[a, b, c], [b, d, 0], [c, 0, d]]
    a = J1 + Jr + 2 J2 + 2 m2 (l1² + l2² + l1 l2 (cos θ2 + cos θ3))        (eq. 4.27)
    b = J2 + m2 l2² + m2 l1 l2 cos θ2,  c = ... cos θ3,  d = J2 + m2 l2²    (eqs. 4.28-4.33)
    Q1 = K_t i - b_m θ̇1 + m2 l1 l2 [sin θ2 (2 θ̇1 θ̇2 + θ̇2²) + sin θ3 (2 θ̇1 θ̇3 + θ̇3²)] + drag + contact
    Q2 = -k θ2 - b θ̇2 - m2 l1 l2 sin θ2 θ̇1² + drag + contact                (eq. 4.36)

M's structure gives a closed-form solve. Drag: F = κ v|v| per wing at l_d from its joint.
Contact: a Maxwell element (k_c in series with b_c) between the obstacle and the wing point it
touches; the force only pushes (it ends when it would pull, or when the point slides off the tip).

Hybrid integration: while nothing touches and the wings rest at their drag equilibrium (a 1-2
degree lag, held by the joint spring and the centrifugal stiffening), the propeller is one rigid
body with state (i, θ1, θ̇1), stepped with RK4 at up to 0.25 ms (in flight, ``free_step`` takes the
current as quasi-static and makes one step per physics step); during contact the full model runs
with RK4 at 50 µs (20 kHz), and during the shape recovery that follows at 0.5 ms. The hand-over
keeps (i, θ1, θ̇1) and puts the wings at that equilibrium at rest, and the full model hands back
only once they are within 2e-3 rad and 0.05 rad/s of it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from emulators.physics import kernels
from emulators.physics.params import (
    CONTACT,
    MOTOR,
    RIGID_BREAK_FORCE_N,
    TOMBO_LINKS,
    ContactParams,
    MotorParams,
    TomboLinks,
)

TWO_PI = 2.0 * math.pi


@dataclass
class PlanarObstacle:
    """A point obstacle in the rotor plane (hub at the origin, angles in the propeller's own spin sense).

    ``present(t)`` says whether it is in the plane at time t (the seed's falling force gauge crosses
    the rotor plane for a few tens of milliseconds).
    """

    radius_m: float
    angle_rad: float
    present: Callable[[float], bool] = lambda t: True
    contact: ContactParams | None = None  # the obstacle's own stiffness (foam is softer than carbon)
    width_m: float = math.inf  # how far a blade that crushes it must cut to be through (a bar's diameter)


@dataclass
class ContactState:
    """One impact on one wing: the Maxwell force pulse of eq. 4.8 while it lasts (half a damped period)."""

    active: bool = False
    t0: float = 0.0
    amplitude: float = 0.0  # (1 - ζ²)^-1/2 m_eff ω0 v0
    zeta_w0: float = 0.0
    w_d: float = 0.0
    force_n: float = 0.0
    prev_rel: float | None = None  # wing angle relative to the obstacle at the previous step
    lever: float = 0.071  # where on the wing it strikes, from the joint (l_c)
    crush_n: float = math.inf  # the obstacle's crush force: the pulse never exceeds it
    swept0_rad: float = 0.0  # the struck point's angle (unwrapped) at the impact
    through_rad: float = math.inf  # the angle it sweeps to cut across a crushable obstacle

    def pulse(self, tau: float) -> float:
        if tau < 0.0 or tau * self.w_d > math.pi:
            return 0.0
        return min(self.crush_n, self.amplitude * math.exp(-self.zeta_w0 * tau) * math.sin(self.w_d * tau))

    @property
    def duration_s(self) -> float:
        return math.pi / self.w_d if self.w_d > 0 else 0.0


@dataclass
class PropellerLog:
    t: list[float] = field(default_factory=list)
    w1: list[float] = field(default_factory=list)
    theta2: list[float] = field(default_factory=list)
    theta3: list[float] = field(default_factory=list)
    force: list[float] = field(default_factory=list)
    angle: list[float] = field(default_factory=list)  # unwrapped hub angle, what the encoder counts


def _state(index: int, doc: str) -> property:
    """A state variable kept in the propeller's state row (kernels.RY_*), which the compiled steps and a
    vehicle carrying four propellers read and write in place."""

    def get(self: TomboPropeller) -> float:
        return self._y.item(index)

    def put(self: TomboPropeller, value: float) -> None:
        self._y[index] = value

    return property(get, put, doc=doc)


class TomboPropeller:
    """One BLDC motor + Tombo propeller, stepped in time with a supply voltage and optional obstacle."""

    i = _state(kernels.RY_I, "motor current, A")
    w1 = _state(kernels.RY_W, "hub speed, rad/s")
    th1 = _state(kernels.RY_TH, "hub angle, rad, in [0, 2 pi)")
    angle_total = _state(kernels.RY_ANGLE, "unwrapped hub angle, rad: what an encoder counts")
    t = _state(kernels.RY_T, "the propeller's own clock, s")
    th2 = _state(kernels.RY_TH2, "wing 0's angle relative to the hub, rad")
    th3 = _state(kernels.RY_TH3, "wing 1's angle relative to the hub, rad")

    RIGID_DT = 0.00025
    FULL_DT = 0.00005
    #: The coarse step of shape recovery, at most: ``__init__`` shortens it for a rotor whose fastest pole
    #: needs it (``stable_step_s``); the nominal rotor's fastest pole is ~3 500 1/s, so it keeps this one.
    RECOVERY_DT = 0.0005
    #: |pole| x step kept by ``stable_step_s``: RK4's real-axis stability limit is 2.785.
    RK4_POLE_STEP = 2.0
    STRIKE_TOLERANCE_M = 0.004

    def __init__(
        self, motor: MotorParams = MOTOR, links: TomboLinks = TOMBO_LINKS, contact: ContactParams = CONTACT
    ) -> None:
        self.motor = motor
        self.links = links
        self.contact_params = contact
        lk = links
        self.d = lk.j2 + lk.m2 * lk.l2**2
        self.mll = lk.m2 * lk.l1 * lk.l2
        self.a0 = motor.j_r + lk.j1 + 2.0 * lk.j2 + 2.0 * lk.m2 * (lk.l1**2 + lk.l2**2)
        self.rigid_inertia = self.a0 + 4.0 * self.mll
        self.thrust_scale = 1.0  # the share of its thrust the blade still gives (a broken one: 0)
        self._pp = np.empty(kernels.PROP_PARAMS_LEN)
        self._pp[kernels.PP_ILIM], self._pp[kernels.PP_VBATT] = math.inf, 16.8
        self._set_params()
        self.RECOVERY_DT = min(type(self).RECOVERY_DT, self.stable_step_s())
        self._y = np.zeros(kernels.PROP_STATE_LEN)
        self._contact_rows = np.zeros((2, kernels.CONTACT_ROW_LEN))
        self.w2 = self.w3 = 0.0  # the wings' rates relative to the hub (the rest of the state is in _y)
        self.contacts = [ContactState(), ContactState()]
        self.rigid = True
        self.peak_force_n = 0.0
        #: the contact forces' impulse on the wings since ``step`` began, in this rotor's plane (along the
        #: struck point's direction, sin and cos parts; N s): the airframe takes it at the hub. A pulse on
        #: a crushing obstacle lasts 1-2 ms, under one physics step, so the force at the step's end misses
        #: most pulses and counts the others for the whole step.
        self.hub_impulse_ns = [0.0, 0.0]
        self.impacts = 0
        self.impact_times: list[float] = []
        #: truth for the bearing estimate: where each impact's obstacle stood, in this rotor's plane (angle
        #: in its spin sense from wing 0's angle at the index, i.e. th1 = 0) and its distance from the hub
        self.impact_obstacles: list[tuple[float, float]] = []
        self.log: PropellerLog | None = None
        #: (t, angle_total) after every internal step of the last ``step`` call, when the owner asks for it
        #: (a list, not None): an encoder sampling between the owner's steps reads the hub's real motion
        #: through an impact, not a straight line across 2.5 ms
        self.trace: list[tuple[float, float]] | None = None

    def _set_params(self) -> None:
        """The compiled steps' parameters (kernels.PP_*) from the motor, the links and the rigid inertia;
        rewritten in place (a vehicle may hold this array as a row of its own), keeping the ESC's entries."""
        m, lk = self.motor, self.links
        pp = self._pp
        pp[: kernels.PP_ILIM] = (m.k_t, m.k_b, m.r_eff, m.l_a, m.b_m, self.a0, self.d, self.mll, lk.l1, lk.l_d,
                                 lk.kappa, lk.k, lk.b)  # fmt: skip
        pp[kernels.PP_R3], pp[kernels.PP_JR] = (lk.l1 + lk.l_d) ** 3, self.rigid_inertia
        pp[kernels.PP_SCALE] = self.thrust_scale

    @property
    def current_limit_a(self) -> float:
        """The ESC's current limit (the airframe sets it), drawn from the pack: it lowers the motor voltage,
        which is what bounds the torque of a braked or stalled rotor."""
        return float(self._pp[kernels.PP_ILIM])

    @current_limit_a.setter
    def current_limit_a(self, amps: float) -> None:
        self._pp[kernels.PP_ILIM] = amps

    @property
    def supply_v(self) -> float:
        """The pack's voltage at the ESC, kept current by the vehicle."""
        return float(self._pp[kernels.PP_VBATT])

    @supply_v.setter
    def supply_v(self, volts: float) -> None:
        self._pp[kernels.PP_VBATT] = volts

    # --- steady state -----------------------------------------------------------------

    def drag_torque_rigid(self, w: float) -> float:
        return kernels.drag_rigid(self._pp, w)

    def free_run_speed(self, voltage: float) -> float:
        """Steady speed at a supply voltage: K_t (V - K_b w)/R = b_m w + drag(w)."""
        m = self.motor
        c = 2.0 * self.links.kappa * (self.links.l1 + self.links.l_d) ** 3
        a_lin = m.b_m + m.k_t * m.k_b / m.r_eff
        rhs = m.k_t * voltage / m.r_eff
        return (-a_lin + math.sqrt(a_lin * a_lin + 4.0 * c * rhs)) / (2.0 * c)

    def voltage_for_speed(self, w: float) -> float:
        return kernels.voltage_for_speed(self._pp, w)

    def esc_voltage(self, voltage: float, w: float) -> float:
        """The voltage the ESC applies for a demanded one at rotor speed w: the demand, unless the current
        it draws from the battery would pass the limit. That current is the winding's times the duty
        cycle, i V / V_batt (an ESC rated 20 A carries 20 A from the pack; BLHeli_32's current limit
        measures it there), so a slow, braked rotor may take more winding current than the rating, and
        a stalled one on full throttle no longer takes V_batt / R (93 A here)."""
        return kernels.esc_voltage(self._pp, voltage, w)

    def motor_torque(self) -> float:
        """Torque the motor puts on the rotor, and so, reversed, on the airframe: K_t i - b_m w."""
        return self.motor.k_t * self.i - self.motor.b_m * self.w1

    def spin_up(self, voltage: float) -> None:
        """Start in the free-running steady state at ``voltage``."""
        m = self.motor
        self.w1 = self.free_run_speed(voltage)
        self.i = (voltage - m.k_b * self.w1) / m.r_eff

    # --- dynamics ---------------------------------------------------------------------

    def _mass_matrix(self, th2: float, th3: float) -> tuple[float, float, float, float]:
        mll = self.mll
        return (self.a0 + 2.0 * mll * (math.cos(th2) + math.cos(th3)), self.d + mll * math.cos(th2),
                self.d + mll * math.cos(th3), self.d)  # fmt: skip

    def effective_mass(self, wing: int, lever: float | None = None) -> float:
        """Eq. 4.1: m_eff = 1 / (b^T M^-1 b), b from eq. 4.7 (the impact direction at l_c on that wing)."""
        a, b, c, d = self._mass_matrix(self.th2, self.th3)
        lk = self.links
        lc = self.contact_params.l_c if lever is None else lever
        th = self.th2 if wing == 0 else self.th3
        bv = [-(lk.l1 * math.cos(th) + lc), -lc if wing == 0 else 0.0, -lc if wing == 1 else 0.0]
        # M^-1 bv via the same closed form as the dynamics.
        x1 = (bv[0] - (b * bv[1] + c * bv[2]) / d) / (a - (b * b + c * c) / d)
        x2 = (bv[1] - b * x1) / d
        x3 = (bv[2] - c * x1) / d
        return 1.0 / (bv[0] * x1 + bv[1] * x2 + bv[2] * x3)

    def _strike_point(self, wing: int, lever: float | None = None) -> tuple[float, float]:
        """Polar (angle, radius) of the wing point ``lever`` from its joint: where an obstacle strikes it."""
        lk = self.links
        lc = self.contact_params.l_c if lever is None else lever
        sign = 1.0 if wing == 0 else -1.0
        a = self.th1 + (self.th2 if wing == 0 else self.th3)
        x = sign * (lk.l1 * math.cos(self.th1) + lc * math.cos(a))
        y = sign * (lk.l1 * math.sin(self.th1) + lc * math.sin(a))
        return math.atan2(y, x), math.hypot(x, y)

    def _contact_point_speed(self, wing: int, lever: float | None = None) -> float:
        lk = self.links
        lc = self.contact_params.l_c if lever is None else lever
        th, w = (self.th2, self.w2) if wing == 0 else (self.th3, self.w3)
        return lk.l1 * self.w1 * math.cos(th) + lc * (self.w1 + w)

    def _deriv_rigid(self, i: float, w1: float, voltage: float) -> tuple[float, float]:
        m = self.motor
        torque = m.k_t * i - m.b_m * w1 - self.drag_torque_rigid(w1)
        return (self.esc_voltage(voltage, w1) - m.k_b * w1 - m.r_eff * i) / m.l_a, torque / self.rigid_inertia

    def _start_contacts(self, obs: PlanarObstacle | None) -> None:
        """A wing that sweeps forward across the obstacle's angle while it is in the disc is struck."""
        for j, c in enumerate(self.contacts):
            if c.active and self._contact_over(j, c, obs):
                c.active = False
                c.force_n = 0.0
            if obs is None:
                c.prev_rel = None
                continue
            lever = self.lever_for(obs)
            angle, radius = self._strike_point(j, lever)
            rel = (angle - obs.angle_rad + math.pi) % TWO_PI - math.pi
            # A folded wing (strike point pulled inwards) passes under the obstacle: no contact.
            reaches = radius >= obs.radius_m - self.STRIKE_TOLERANCE_M
            # Crossed the obstacle's angle since the last step, or the obstacle just appeared right
            # where the wing had swept to (it entered the disc mid-step).
            swept = abs(self.w1) * self.RIGID_DT * 1.5
            crossed = c.prev_rel < 0.0 <= rel < 0.5 if c.prev_rel is not None else 0.0 <= rel < swept
            if crossed and reaches and not c.active:
                self._impact(j, lever, obs)
            c.prev_rel = rel

    def _contact_over(self, wing: int, c: ContactState, obs: PlanarObstacle | None) -> bool:
        """Eq. 4.8's pulse has run its half period; or, on an obstacle that crushes (which holds the wing at
        a bounded force, so the wing keeps moving and folds), the obstacle has left the disc, the struck point
        has cut across it, or the wing has folded back so far that not even its tip reaches it any more
        (it slips past, the Tombo's way)."""
        if self.t - c.t0 > c.duration_s:
            return True
        if math.isinf(c.through_rad):
            return False
        if obs is None or self._swept(wing, c.lever) - c.swept0_rad >= c.through_rad:
            return True
        return self._strike_point(wing, self.links.link_length)[1] < obs.radius_m - self.STRIKE_TOLERANCE_M

    def _swept(self, wing: int, lever: float) -> float:
        """How far the wing's point ``lever`` from its joint has turned (unwrapped): what a cut is measured by.
        A wing folding back under the load turns it less than the hub."""
        angle, _ = self._strike_point(wing, lever)
        base = self.th1 + (0.0 if wing == 0 else math.pi)
        return self.angle_total + (angle - base + math.pi) % TWO_PI - math.pi

    def lever_for(self, obs: PlanarObstacle) -> float:
        """The wing is struck where the obstacle stands: its radius minus the hub half-length."""
        return min(self.links.link_length, max(0.01, obs.radius_m - self.links.l1))

    def _impact(self, wing: int, lever: float, obs: PlanarObstacle) -> None:
        """Start eq. 4.8's pulse: m_eff from eq. 4.1, v0 the normal speed of the struck point."""
        cp = obs.contact or self.contact_params
        v0 = self._contact_point_speed(wing, lever)
        if v0 <= 0.0:
            return
        m_eff = self.effective_mass(wing, lever)
        w0 = math.sqrt(cp.k_c / m_eff)  # eq. 4.10 with the contact stiffness
        zeta = min(0.99, m_eff * w0 / (2.0 * cp.b_c))  # eq. 4.9
        c = self.contacts[wing]
        c.active = True
        c.lever = lever
        c.t0 = self.t
        c.amplitude = m_eff * w0 * v0 / math.sqrt(1.0 - zeta * zeta)
        c.zeta_w0 = zeta * w0
        c.w_d = w0 * math.sqrt(1.0 - zeta * zeta)
        c.crush_n = math.inf if cp.crush_n is None else cp.crush_n
        c.swept0_rad = self._swept(wing, lever)
        c.through_rad = math.inf if cp.crush_n is None else obs.width_m / max(obs.radius_m, 1e-3)
        self.impacts += 1
        self.impact_times.append(self.t)
        self.impact_obstacles.append((obs.angle_rad, obs.radius_m))

    def step(self, dt: float, voltage: float, obstacle: PlanarObstacle | None = None) -> None:
        """Advance by dt, choosing the integrator (rigid or full) as the state requires."""
        end = self.t + dt
        self.hub_impulse_ns = [0.0, 0.0]
        while self.t < end - 1e-12:
            obs = obstacle if obstacle is not None and obstacle.present(self.t) else None
            if self.rigid:
                if obs is not None and self._close_to_contact(obs):
                    self._to_full()
                    continue
                h = min(self.RIGID_DT, end - self.t)
                self._rk4_rigid(h, voltage)
                self._start_contacts(obs)
                if any(c.active for c in self.contacts):
                    self._to_full()
            else:
                # Fine steps while a force pulse acts or a wing is about to be struck; shape recovery
                # alone is a smooth, overdamped motion that RK4 follows at 0.25 ms.
                fine = any(c.active for c in self.contacts) or (obs is not None and self._close_to_contact(obs))
                h = min(self.FULL_DT if fine else self.RECOVERY_DT, end - self.t)
                self._rk4_full(h, voltage, obs)
                self._start_contacts(obs)
                if (
                    not any(c.active for c in self.contacts)
                    and self._shape_recovered()
                    and (obs is None or not self._close_to_contact(obs))
                ):
                    self.th2 = self.th3 = self.static_deflection(self.w1)
                    self.w2 = self.w3 = 0.0
                    self.rigid = True
            if self.trace is not None:
                self.trace.append((self.t, self.angle_total))
            if self.log is not None:
                self.log.t.append(self.t)
                self.log.w1.append(self.w1)
                self.log.theta2.append(self.th2)
                self.log.theta3.append(self.th3)
                self.log.force.append(self.contacts[0].force_n + self.contacts[1].force_n)
                self.log.angle.append(self.angle_total)

    def stable_step_s(self, speeds_rpm: tuple[float, ...] = (2000.0, 4500.0, 8000.0)) -> float:
        """The longest RK4 step the full model stays stable at, free-running at ``speeds_rpm``. A lighter
        rotor (``params.scaled_rotor``) keeps the joint's spring on less wing inertia: its fastest pole
        moves out (x0.5 inertia: ~7 400 1/s), and at the nominal 0.5 ms step the recovery then settles on a
        spurious fixed point, the hub's angle creeping at 3 % of its speed while its speed stands still."""
        fastest = max(
            float(np.max(np.abs(np.linalg.eigvals(self.full_jacobian(rpm * 2.0 * math.pi / 60.0)))))
            for rpm in speeds_rpm
        )
        return self.RK4_POLE_STEP / fastest

    def full_jacobian(self, w_rad_s: float) -> np.ndarray:
        """The full model's Jacobian free-running at ``w_rad_s`` (wings at their drag deflection), by finite
        differences of the compiled equations: its eigenvalues are the poles the integrator must follow."""
        th = self.static_deflection(w_rad_s)
        volts = kernels.voltage_for_speed(self._pp, w_rad_s)
        amps = (volts - self.motor.k_b * w_rad_s) / self.motor.r_eff
        y0 = np.array([amps, 0.0, w_rad_s, th, 0.0, th, 0.0])
        f0 = np.zeros(7)
        kernels._deriv_full(self._pp, y0, volts, 0.0, 0.0, 0.0, 0.0, f0)
        jac = np.empty((7, 7))
        for k in range(7):
            y, fk = y0.copy(), np.zeros(7)
            y[k] += 1e-6 * max(1.0, abs(y0[k]))
            kernels._deriv_full(self._pp, y, volts, 0.0, 0.0, 0.0, 0.0, fk)
            jac[:, k] = (fk - f0) / (y[k] - y0[k])
        return jac

    def static_deflection(self, w1: float) -> float:
        """Wing angle at which the joint spring (stiffened by the centrifugal term) holds the wing's drag."""
        lk = self.links
        v = (lk.l1 + lk.l_d) * w1
        return -lk.kappa * v * abs(v) * lk.l_d / (lk.k + self.mll * w1 * w1)

    def _shape_recovered(self) -> bool:
        ts = self.static_deflection(self.w1)
        return max(abs(self.th2 - ts), abs(self.th3 - ts)) < 2e-3 and max(abs(self.w2), abs(self.w3)) < 0.05

    def _to_full(self) -> None:
        """Rigid -> full: the wings start at their drag equilibrium, at rest relative to the hub."""
        self.rigid = False
        self.th2 = self.th3 = self.static_deflection(self.w1)
        self.w2 = self.w3 = 0.0

    def _close_to_contact(self, obs: PlanarObstacle) -> bool:
        """A wing will reach the obstacle within two rigid steps: switch to the fine integrator first."""
        reach = abs(self.w1) * self.RIGID_DT * 2.0 + 1e-3
        lever = self.lever_for(obs)
        for j in range(2):
            rel = (self._strike_point(j, lever)[0] - obs.angle_rad + math.pi) % TWO_PI - math.pi
            if -reach < rel < 0.0:
                return True
        return False

    def free_step(self, dt: float, voltage: float) -> None:
        """Rigid free run with the current taken as quasi-static (L/R = 0.5 ms is far below the rotor's
        ~0.1 s mechanical time constant): one implicit-in-speed step per call, so a flight emulator
        can carry four motors at 400 Hz for almost nothing. Same steady state as ``step``."""
        kernels.free_rotor(self._pp, dt, voltage, self._y)

    def _rk4_rigid(self, h: float, v: float) -> None:
        i, w = self.i, self.w1
        k1 = self._deriv_rigid(i, w, v)
        k2 = self._deriv_rigid(i + 0.5 * h * k1[0], w + 0.5 * h * k1[1], v)
        k3 = self._deriv_rigid(i + 0.5 * h * k2[0], w + 0.5 * h * k2[1], v)
        k4 = self._deriv_rigid(i + h * k3[0], w + h * k3[1], v)
        self.i = i + h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        w_new = w + h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        inc = 0.5 * h * (w + w_new)
        self.angle_total += inc
        self.th1 = (self.th1 + inc) % TWO_PI
        self.w1 = w_new
        self.t += h

    def _rk4_full(self, h: float, v: float, obs: PlanarObstacle | None) -> None:
        """One RK4 step of the full model, compiled (kernels.full_rk4 writes out the equations of this
        module's docstring)."""
        pp = self._pp
        cs = self._contact_rows
        for j, c in enumerate(self.contacts):
            cs[j, 0], cs[j, 1], cs[j, 2], cs[j, 3], cs[j, 4], cs[j, 5], cs[j, 6] = (
                1.0 if c.active else 0.0, c.t0, c.amplitude, c.zeta_w0, c.w_d, c.lever, c.crush_n
            )  # fmt: skip
        th1_0 = self.th1
        y0 = np.array([self.i, th1_0, self.w1, self.th2, self.w2, self.th3, self.w3])
        y, f0, f1 = kernels.full_rk4(pp, y0, h, v, self.t, cs)
        self.i, th1, self.w1, self.th2, self.w2, self.th3, self.w3 = y.tolist()
        self.angle_total += th1 - th1_0
        self.th1 = th1 % TWO_PI
        self.t += h
        for j, (c, f) in enumerate(zip(self.contacts, (f0, f1), strict=True)):
            c.force_n = f
            self.peak_force_n = max(self.peak_force_n, f)
            if f > 0.0:
                beta, _ = self._strike_point(j, c.lever)
                self.hub_impulse_ns[0] += f * h * math.sin(beta)
                self.hub_impulse_ns[1] += f * h * math.cos(beta)

    def spring_energy(self) -> float:
        return 0.5 * self.links.k * (self.th2**2 + self.th3**2)


class RigidPropeller(TomboPropeller):
    """The same motor with a stiff blade: it barely folds, and a contact above the break force fractures it.

    After a fracture the seed's rotor stopped within 0.04 s (5550 -> 1425 -> 0 rpm, section 4.3.2.2) and
    then spun up again without its blade: the broken blade jams against the obstacle for a moment. We
    model that as a hard brake for ``jam_s`` and then a bladeless rotor (little inertia, little drag,
    no thrust: ``thrust_scale`` = 0).
    """

    def __init__(
        self,
        motor: MotorParams = MOTOR,
        links: TomboLinks = TOMBO_LINKS,
        break_force_n: float = RIGID_BREAK_FORCE_N,
        jam_s: float = 0.06,
    ) -> None:
        stiff = TomboLinks(**{**links.__dict__, "k": 200.0, "b": 0.05})
        super().__init__(motor, stiff, ContactParams(b_c=2000.0, k_c=60000.0, l_c=CONTACT.l_c))
        self.break_force_n = break_force_n
        self.jam_s = jam_s
        self.RECOVERY_DT = self.FULL_DT  # the stiff blade has joint poles near 10^4 1/s: no coarse steps
        self.broken = False
        self.broken_t: float | None = None

    def step(self, dt: float, voltage: float, obstacle: PlanarObstacle | None = None) -> None:
        if self.broken_t is not None and self.t < self.broken_t + self.jam_s:
            self.w1 = self.w1 * math.exp(-dt / 0.006)  # jammed against the obstacle
            self.i = (self.esc_voltage(voltage, self.w1) - self.motor.k_b * self.w1) / self.motor.r_eff
            self.angle_total += self.w1 * dt
            self.t += dt
            return
        peak_before = self.peak_force_n
        super().step(dt, voltage, obstacle)
        if self.broken or self.peak_force_n <= peak_before:
            return
        # Below the break force the blade flies on unharmed: section 3.4.3's rigid propellers, struck by
        # the foam-wrapped carbon bar, recovered to within 0.02 m without L1 (3.00 s), which leaves no
        # room for a lasting loss of thrust (one rotor 3 % short is already 0.02 m of altitude error).
        if self.peak_force_n > self.break_force_n:
            self._fracture()

    def _fracture(self) -> None:
        self.broken = True
        self.broken_t = self.t
        self.thrust_scale = 0.0
        # What spins on is the hub and the stubs: a fifth of the inertia and of the drag.
        self.links = TomboLinks(**{**self.links.__dict__, "kappa": self.links.kappa * 0.2, "m2": self.links.m2 * 0.2})
        self.d = self.links.j2 + self.links.m2 * self.links.l2**2
        self.rigid_inertia *= 0.3
        self._set_params()
        for c in self.contacts:
            c.active = False
