"""Vehicle parameters, each with the seed table (or section) it comes from. The one place for these facts.

Two airframes appear in the seed: chapter 3's 1.18 kg QAV-RXL quadrotor (Tables
3.1-3.4), flown by the emulator, and chapter 4's 1.28 kg S5 quadrotor with the
encoders (section 4.2.1), whose arm length l_a is what the reactions of 4.3 use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from emulators.physics.fitted import read_fitted
from groundstation.core.frames import ARM_LENGTH_M  # noqa: F401  (one place: the frames module)

#: The fitted parameters (fitted.json, written by ``tombo-gs bench fidelity``): each says what it was fitted to.
FITTED = read_fitted()

G = 9.81  # m/s^2, Table 3.4


@dataclass(frozen=True)
class ThrustCurve:
    """Steady thrust f(x) = a x^2 + b x of throttle x in % (eq. 3.2), two fits split at 22.5 % (Table 3.3)."""

    low: tuple[float, float]  # (a, b) for 0-22.5 %
    high: tuple[float, float]  # (a, b) for 22.5-100 %
    split_pct: float = 22.5

    def thrust_n(self, throttle_pct: np.ndarray | float) -> np.ndarray:
        x = np.clip(np.asarray(throttle_pct, dtype=float), 0.0, 100.0)
        a = np.where(x < self.split_pct, self.low[0], self.high[0])
        b = np.where(x < self.split_pct, self.low[1], self.high[1])
        return a * x * x + b * x

    def throttle_pct(self, thrust_n: np.ndarray | float) -> np.ndarray:
        """Inverse of thrust_n (positive root of each quadratic), clamped to 0..100 %."""
        t = np.maximum(np.asarray(thrust_n, dtype=float), 0.0)
        t_split = self.low[0] * self.split_pct**2 + self.low[1] * self.split_pct
        a = np.where(t < t_split, self.low[0], self.high[0])
        b = np.where(t < t_split, self.low[1], self.high[1])
        return np.clip((-b + np.sqrt(b * b + 4.0 * a * t)) / (2.0 * a), 0.0, 100.0)

    @property
    def max_thrust_n(self) -> float:
        return float(self.thrust_n(100.0))


#: Table 3.3, fitted from the 4-cell LiPo measurements of Table 3.2.
THRUST_RIGID = ThrustCurve(low=(0.003969, 0.01729), high=(0.0006009, 0.09529))
THRUST_TOMBO = ThrustCurve(low=(0.00206, 0.02944), high=(0.0007729, 0.05808))


@dataclass(frozen=True)
class PropellerType:
    name: str
    thrust: ThrustCurve
    c_mf: float  # reaction torque / thrust, m (section 3.2.1, below eq. 3.8)
    #: thrust per squared speed, N/(rad/s)^2. Section 4.2.5.1: a Tombo propeller makes
    #: 2.56 N at 3800 rpm, so k_F = 2.56 / (3800 * 2π/60)^2; the rigid APC 9x3.8 is taken
    #: as making the same thrust at 10 % lower speed (it is the more efficient blade).
    k_f: float
    mass_kg: float  # section 3.1.1: rigid 9 g, Tombo 18 g


K_F_TOMBO = 2.56 / (3800.0 * 2.0 * np.pi / 60.0) ** 2
TOMBO = PropellerType("tombo", THRUST_TOMBO, c_mf=0.035923, k_f=K_F_TOMBO, mass_kg=0.018)
RIGID = PropellerType("rigid", THRUST_RIGID, c_mf=0.015711, k_f=K_F_TOMBO / 0.9**2, mass_kg=0.009)
PROPELLERS = {"tombo": TOMBO, "rigid": RIGID}


@dataclass(frozen=True)
class Airframe:
    mass_kg: float = 1.18  # Table 3.4
    inertia_kgm2: tuple[float, float, float] = (0.0126, 0.0081, 0.0181)  # Table 3.1 / 3.4
    #: section 3.1.1: l between the two front motors, d between front and rear motors (eq. 3.8)
    l_m: float = 0.345
    d_m: float = 0.26
    v_nom: float = 16.8  # 4S LiPo fully charged, as for the Table 3.2 measurements
    battery_r_ohm: float = 0.025  # internal resistance of the 1500 mAh 95C pack (estimate)
    battery_capacity_ah: float = 1.5  # section 3.1.1
    motor_tau_s: float = 0.03  # first-order motor time constant (2216 1120 KV, 9-inch prop: estimate)
    drag_coeff: float = 0.08  # N/(m/s)^2, body drag (estimate), optional in the model
    #: ESC current limit drawn from the pack, A (inf: none). The seed's ESCs are rated 30 A (section
    #: 3.1.1) and 20 A (Swift 20A, section 4.2.2): ratings, not limits; BLHeli-class ESCs like these do
    #: not limit current (BLHeli_32 can, off by default), so a braked rotor takes what its 0.18 ohm winding
    #: and the pack give it. Chosen: none. Measured with the limit at the rating (bench reaction --flights
    #: pass, 20 trials): 20 A crashes 17 of 20 struck S5 flights, 30 A 12, 45 A 1, none 0 -- the emulated
    #: Tombo rotor hovers on 17-19 A of winding current, so the rating leaves it no room to fight a bar.
    esc_current_limit_a: float = math.inf

    @property
    def arm_m(self) -> float:
        return float(np.hypot(self.l_m / 2.0, self.d_m / 2.0))


AIRFRAME = Airframe()
#: Chapter 4's encoder-equipped S5 quadrotor (section 4.2.1): 1.28 kg, 233 mm arms in an X. Its inertia
#: is not given; Table 3.1's is scaled by the mass ratio. The HIL scenarios fly this airframe, since its
#: hover speed (~4200 rpm) is what Algorithm 4.1's 3800 rpm gate was chosen for.
S5_AIRFRAME = Airframe(
    mass_kg=1.28,
    inertia_kgm2=(0.0126 * 1.28 / 1.18, 0.0081 * 1.28 / 1.18, 0.0181 * 1.28 / 1.18),
    l_m=0.233 * 2**0.5,
    d_m=0.233 * 2**0.5,
)

#: Section 4.2.1: mass of the encoder-equipped quadrotor (n_QuadrotorWeight, eq. 4.40).
ENCODER_QUAD_MASS_KG = 1.28


@dataclass(frozen=True)
class ControlGains:
    """Geometric SE(3) controller gains (eqs. 3.10, 3.15) and L1 parameters (Table 3.4).

    K_p and every L1 parameter are Table 3.4's, and so is K_v on z (3.2). K_v on x and y is not: Table
    3.4's 2.5 and 1.3 with its K_p and m = 1.18 kg give damping ratios 0.27 and 0.15, and without the
    autopilot's own rate loops underneath (which the seed's ArduPilot had) the y axis of our model rings
    and diverges on the 1 m/s circle; ours is K_v = 1.4 sqrt(K_p m) there (damping 0.7), which leaves the
    steady-state errors that L1 removes (set by K_p alone) as they were. (z once had the same 0.7; Table
    3.4's lighter z damping, 0.37, is what makes the chapter-3 recovery after a bar strike take seconds
    without L1, as in the seed, rather than under one.) The rotational gains are not Table 3.4's either:
    read in SI units, Table 3.4's K_R = 0.1 diag(8.8, 1.6, 10) and K_Ω = 0.01 diag(45, 39, 3.28) leave
    the pitch axis with a 0.41 rad/s pole (J_yy = 0.0081), which cannot hold a hover; they were tuned
    for the L1Quad ArduPilot firmware, whose moment scaling the seed does not print. Ours place the
    attitude poles at 16 rad/s (yaw ~3 rad/s, damping ~1: yaw is the axis a multicopter gives up first),
    which is what a tuned 10-inch quad has.
    """

    k_p: tuple[float, float, float] = (18.5, 15.0, 16.0)  # Table 3.4
    k_v: tuple[float, float, float] = (6.5, 5.9, 3.2)  # Table 3.4 has (2.5, 1.3, 3.2): see above
    k_r: tuple[float, float, float] = (3.2, 2.1, 0.16)
    k_omega: tuple[float, float, float] = (0.32, 0.21, 0.1)
    ts_s: float = 0.0025  # Table 3.4: 400 Hz
    a_s: float = -20.0  # Table 3.4: A_s = -diag(20, ..., 20)
    beta_t: float = 30.0  # rad/s, Table 3.4
    beta_m: tuple[float, float] = (2.0, 4.0)  # rad/s, Table 3.4: two first-order stages on the moments


GAINS = ControlGains()

#: The chapter-4 S5 quadrotor flew PX4 1.15 (offboard), not chapter 3's L1Quad firmware, so its attitude
#: loop is a different, stiffer tuning. With the chapter-3 rotational gains its 60 ms rotors (Table 4.1
#: motor, Table 4.2 propeller inertia) leave the roll and pitch loops lightly damped: a 2 rad/s roll kick
#: rings for over a second and a bar strike in flight tilted it 64 deg, where the seed's 4.3.2.2 drone
#: tilted 22 deg and lost 0.11 m. Doubling K_R and tripling K_Omega on roll and pitch (measured with
#: a hover kick and a bar strike in the emulator: kick mean |roll| 2.07 -> 0.44 deg, step response
#: unchanged, bar strike at 0.5 m/s: 0.06 m lost, 34 deg tilt) is what a PX4 rate-loop tune gives.
#: PX4 1.15's yaw angle gain (MC_YAW_P, its default: the yaw rate setpoint per rad of yaw error).
PX4_MC_YAW_P = 2.8
#: The S5 rotor's speed time constant about hover, s: the chapter-4.1 motor (Table 4.1) turning the Tombo
#: propeller (Table 4.2 inertia), as ``TomboPropeller`` answers a small voltage step (tests/test_flight.py).
S5_ROTOR_TAU_S = 0.06
#: Yaw: a rate loop at half the rotors' bandwidth, K_Omega = J_zz / (2 tau), and PX4's angle gain on top,
#: K_R = MC_YAW_P K_Omega. Chapter 3's chosen yaw loop (0.16, 0.1, a 3 rad/s pole for the L1Quad
#: ArduPilot drone) had been kept, and it let a strike's push at the struck hub turn the S5 twice as far
#: (section 4.3.2.2 in bench fidelity). PX4 1.15's default rate gain (MC_YAWRATE_P 0.2: 0.39 N m s/rad on
#: this airframe through PX4's allocator, whose unit yaw torque moves every rotor through its full
#: command, 4 f_max c_mf = 1.94 N m) is 2.4 times this one and rings with 60 ms rotors: the default
#: lock-step scenario's goto start swung the rotors between 2400 and 6800 rpm. This one is MC_YAWRATE_P
#: 0.084 in PX4's units, the kind of value a lab tuning heavy rotors would set.
_S5_K_OMEGA_YAW = S5_AIRFRAME.inertia_kgm2[2] / (2.0 * S5_ROTOR_TAU_S)
S5_GAINS = ControlGains(k_r=(6.4, 4.2, PX4_MC_YAW_P * _S5_K_OMEGA_YAW), k_omega=(0.96, 0.63, _S5_K_OMEGA_YAW))


@dataclass(frozen=True)
class VehicleConfig:
    """One emulated vehicle: airframe, propellers, controller, and the chapter-3 uncertainty knobs."""

    propeller: str = "tombo"
    l1: bool = True
    airframe: Airframe = field(default_factory=Airframe)
    gains: ControlGains = field(default_factory=ControlGains)
    #: true mass / nominal (the controller believes Table 3.4's value)
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    #: per-rotor thrust coefficient error: k_F,i = k_F (1 + bias_i + slope_i (ω/ω_hover - 1)), eq. 3.20
    k_f_bias: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    k_f_slope: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    #: model the battery sag (V/V_nom)^2 of section 3.3.3
    battery_sag: bool = True
    drag: bool = True
    #: "first-order": motor speed follows the ESC with a time constant (fast, no collisions);
    #: "bldc": each rotor is the chapter-4.1 motor + propeller model, which obstacles can strike.
    rotor_model: str = "first-order"
    #: Slow random disturbances, off by default (see ARENA_AIR and TOMBO_K_F_WANDER): sigma of a force
    #: on the airframe [N] in each NED axis, sigma of each rotor's relative thrust-coefficient error,
    #: their correlation times [s], and the seed of their random draws.
    air_force_n: float = 0.0
    air_tau_s: float = 1.0
    k_f_wander: float = 0.0
    k_f_wander_tau_s: float = 1.0
    noise_seed: int = 0
    #: A vehicle other than the seed's (the detector's held-out variants): the rotor's inertia (motor rotor
    #: and propeller together) and the motor's KV, as multiples of Tables 4.1-4.2. The ESCs still map a
    #: command as for the nominal rotor, so the command-to-speed map and the lag change as on a real
    #: vehicle with other motors. The first-order rotor model scales its time constant by the inertia.
    rotor_inertia_scale: float = 1.0
    motor_kv_scale: float = 1.0

    @property
    def prop(self) -> PropellerType:
        return PROPELLERS[self.propeller]


#: The flight arena's air (chapter 3's Vicon room): the vehicle's own wash recirculating off floor,
#: walls and safety net pushes it around slowly, every configuration alike. Not measured in the seed: the
#: force sigma per NED axis is fitted by ``tombo-gs bench fidelity`` to the foam bar's rigid L1-off mean
#: recovery (section 3.4.2; 30 trials per candidate, interpolated), and the carbon bar is predicted with it
#: (docs/fidelity.md). A PD position loop leaves a force F as an error F / K_p (16 N/m on z), so a slow
#: push of this size is ~1 cm of altitude wander, half of section 3.4.2's 0.02 m recovery band. L1 removes
#: it (a matched uncertainty inside its 30 rad/s bandwidth). The correlation time is chosen.
ARENA_AIR_FORCE_N = FITTED["arena_air_force_n"].value
ARENA_AIR_TAU_S = 1.0
#: Section 3.3.3, eqs. 3.19-3.21: each hand-made Tombo propeller's thrust coefficient has a variable part
#: Delta k_F,i that the seed treats as an unknown mapping; rigid propellers have none. Here it is a slow
#: random wander: relative sigma fitted as ARENA_AIR's, to the foam bar's Tombo L1-off mean recovery with
#: that air; correlation time chosen.
TOMBO_K_F_WANDER = FITTED["tombo_k_f_wander"].value
TOMBO_K_F_WANDER_TAU_S = 2.0


def arena_noise(
    propeller: str, seed: int, air_force_n: float = ARENA_AIR_FORCE_N, k_f_wander: float = TOMBO_K_F_WANDER
) -> dict[str, float | int]:
    """The VehicleConfig fields that put a vehicle in the chapter-3 arena's air, with the Tombo set's
    thrust wander when it flies Tombo propellers (rigid blades are uniform: section 3.3.3 puts the
    variable coefficient on the hand-made Tombo set only). The levels can be overridden for the
    calibration fit of ``tombo-gs bench fidelity``."""
    return {
        "air_force_n": air_force_n,
        "air_tau_s": ARENA_AIR_TAU_S,
        "k_f_wander": k_f_wander if propeller == "tombo" else 0.0,
        "k_f_wander_tau_s": TOMBO_K_F_WANDER_TAU_S,
        "noise_seed": seed,
    }


def uncertain_tombo(l1: bool) -> VehicleConfig:
    """The chapter-3 uncertainties of a hand-made Tombo set (section 3.3.3): weaker, uneven, speed-dependent.
    The slow wander (TOMBO_K_F_WANDER) is added by the chapter-3 experiment only."""
    return VehicleConfig(
        propeller="tombo",
        l1=l1,
        mass_scale=1.06,
        inertia_scale=1.1,
        k_f_bias=(-0.10, -0.04, -0.12, -0.06),
        k_f_slope=(0.25, 0.15, 0.3, 0.2),
    )


# --- chapter 4.1: motor and Tombo propeller --------------------------------------------------


@dataclass(frozen=True)
class MotorParams:
    """SURPASS C2216-1120 KV, Table 4.1."""

    k_t: float = 0.00853  # N m / A
    k_b: float = 0.00853  # V s / rad
    r_a: float = 0.18  # ohm (Table 4.1; see r_eff)
    l_a: float = 0.000085  # H
    b_m: float = 0.000049  # N m s / rad
    j_r: float = 0.00000395108  # kg m^2
    m_r: float = 0.03213  # kg
    #: Circuit resistance used in the simulation. Table 4.1's 0.18 ohm is the only value that, with a
    #: quadratic wing drag, puts the free-running speed at both of the seed's operating points (157 rad/s
    #: at 1.83 V and 313 rad/s at 4.3 V): fitting R and kappa to those two points gives R = 0.180 ohm.
    #: The price: speed recovers from an impact in 0.3-0.4 s, against the seed's 0.6-0.7 s (a higher
    #: 0.38 ohm matches that, but then 4.3 V free-runs at 338 rad/s, 8 % high). We keep Table 4.1.
    r_eff: float = 0.18


@dataclass(frozen=True)
class TomboLinks:
    """Tombo propeller as three links (Table 4.2)."""

    m_hub: float = 0.00449  # kg, link 1 (the table's first "m_1" row)
    j1: float = 0.00000112684  # kg m^2, link 1
    l1: float = 0.029  # m, half-length of link 1
    m2: float = 0.00644  # kg, links 2 and 3
    j2: float = 0.00000275997  # kg m^2, links 2 and 3 about their CoM
    l2: float = 0.03537  # m, joint to CoM of links 2, 3
    b: float = 0.005  # N m s / rad, joint damping
    k: float = 0.1  # N m / rad, joint stiffness
    link_length: float = 0.086  # m, joint to wing tip (230 mm overall, section 4.1.1.2)
    #: Quadratic drag per wing F = kappa v|v| at l_d from the wing joint. Fitted (fitted.json, by hand) so
    #: that the free-running speed matches the seed's voltages: 157 rad/s at 1.83 V and ~313 rad/s at 4.3 V.
    kappa: float = FITTED["wing_drag_kappa"].value  # N s^2 / m^2
    l_d: float = 0.05  # m


@dataclass(frozen=True)
class ContactParams:
    """Maxwell contact (section 4.1.1.4): spring k_c in series with dashpot b_c, at l_c on the wing."""

    b_c: float = 200.0  # N s / m (seed)
    #: Fitted (fitted.json), not the seed's 18 000 N/m (which gives peak forces 1.5-1.8x Table 4.3's): the
    #: value whose peak forces, read through the bench's 2 kHz gauge, best match Table 4.3's cases 1-3;
    #: cases 4-5 are predicted with it. ``tombo-gs bench fidelity`` does the fit and writes it.
    k_c: float = FITTED["contact_k_c_n_per_m"].value  # N / m
    l_c: float = 0.071  # m from the wing joint (seed)
    #: A crushable obstacle (a free foam bar) holds the wing with at most this force: eq. 4.8's pulse is
    #: capped at it, and the contact ends once the blade has cut across the obstacle's width or folded past
    #: it. None: the obstacle does not crush (the seed's force gauge, a rod, a padded rigid core).
    crush_n: float | None = None


#: The bench of section 4.1.2 read the propeller's speed with its AMT10E3 encoder at 250 Hz (section
#: 4.1.2.3: "the encoder operates at 250 Hz"), so Table 4.3's minimum speeds are 4 ms window means, and
#: its times to the minimum (20, 20, 16, 16, 12 ms) are all whole windows.
BENCH_ENCODER_WINDOW_S = 0.004

MOTOR = MotorParams()
TOMBO_LINKS = TomboLinks()
CONTACT = ContactParams()


def scaled_rotor(
    motor: MotorParams, links: TomboLinks, inertia_scale: float = 1.0, kv_scale: float = 1.0
) -> tuple[MotorParams, TomboLinks]:
    """A motor and propeller whose inertia about the shaft is ``inertia_scale`` times theirs (every mass
    and inertia scaled, the geometry, the joint's spring and the wings' drag kept) and whose KV is
    ``kv_scale`` times the motor's (torque and back-EMF constants divided by it)."""
    if not (inertia_scale > 0.0 and kv_scale > 0.0):
        raise ValueError(f"rotor inertia scale {inertia_scale} and KV scale {kv_scale} must be positive")
    if inertia_scale == 1.0 and kv_scale == 1.0:
        return motor, links
    m = replace(motor, j_r=motor.j_r * inertia_scale, k_t=motor.k_t / kv_scale, k_b=motor.k_b / kv_scale)
    lk = replace(
        links, m_hub=links.m_hub * inertia_scale, j1=links.j1 * inertia_scale, m2=links.m2 * inertia_scale,
        j2=links.j2 * inertia_scale,
    )  # fmt: skip
    return m, lk


#: A rigid APC 9x3.8 blade breaks above this contact force. Chosen between two seed facts, midway: it broke
#: outright on a bare obstacle in flight (section 4.3.2.2), where our rod strike (tests/test_world.py) peaks
#: at 379 N; and it survived the foam-wrapped carbon bar of section 3.4.3 in every trial, where ours peak at
#: 208-304 N (16 chapter-3 rigid trials). Re-chosen when the airframe's yaw reaction became the motors'
#: torque (the rod strike had peaked at 550 N, and the choice was 400 N).
RIGID_BREAK_FORCE_N = 340.0
