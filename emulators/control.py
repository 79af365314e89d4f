"""Flight controller of the emulated drone: geometric SE(3) tracking (eqs. 3.9-3.15) + L1 adaptive
augmentation (section 3.3.4, Algorithm 3.1), a setpoint smoother that turns offboard position steps
into feasible references, and the allocation from (T, M) to motor throttles (eq. 3.8 inverted, Table 3.3).

Pure: state in, commands out; no clock of its own (the caller steps it at T_s = 400 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from groundstation.frames import hat, mixer_matrix, vee
from groundstation.params import G, VehicleConfig

E3 = np.array([0.0, 0.0, 1.0])


@dataclass
class Reference:
    """Desired trajectory point in NED (eq. 3.10's p_d and its derivatives) and yaw."""

    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0


class SetpointSmoother:
    """Second-order, critically damped tracking of a (possibly jumping) position setpoint, with velocity and
    acceleration limits, like PX4's trajectory generator: offboard steps become flyable references."""

    def __init__(self, omega_n: float = 2.2, v_max_xy: float = 2.0, v_max_z: float = 1.0, a_max: float = 3.0) -> None:
        self.omega_n = omega_n
        self.v_max_xy = v_max_xy
        self.v_max_z = v_max_z
        self.a_max = a_max
        self.ref = Reference()

    def reset(self, p: np.ndarray, yaw: float) -> None:
        self.ref = Reference(p=np.array(p, dtype=float), yaw=yaw)

    def step(self, dt: float, target_p: np.ndarray | None, target_v: np.ndarray | None, yaw: float) -> Reference:
        r = self.ref
        wn = self.omega_n
        # p'' = 2 wn (wn/2 (target - p) - p'): critically damped, time constant 1/wn. Axes whose
        # position is NaN (or absent) follow the velocity setpoint instead, as PX4's type_mask allows.
        vel = np.zeros(3) if target_v is None else np.nan_to_num(np.asarray(target_v, dtype=float))
        if target_p is not None:
            tp = np.asarray(target_p, dtype=float)
            free = np.isnan(tp)
            v_des = np.where(free, vel, 0.5 * wn * (np.where(free, 0.0, tp) - r.p) + vel)
        else:
            v_des = vel.copy()
        xy = np.linalg.norm(v_des[:2])
        if xy > self.v_max_xy:
            v_des[:2] *= self.v_max_xy / xy
        v_des[2] = float(np.clip(v_des[2], -self.v_max_z, self.v_max_z))
        a = 2.0 * wn * (v_des - r.v)
        na = np.linalg.norm(a)
        if na > self.a_max:
            a *= self.a_max / na
        r.a = a
        r.v = r.v + a * dt
        r.p = r.p + r.v * dt
        r.yaw = yaw
        return r


class GeometricController:
    """Eqs. 3.9-3.15 (Lee et al.), NED, with Ω_d = Ω̇_d = 0 (references are smooth and slow)."""

    def __init__(self, config: VehicleConfig) -> None:
        g = config.gains
        self.mass = config.airframe.mass_kg  # nominal: the controller does not know the real mass
        self.inertia = np.diag(config.airframe.inertia_kgm2)
        self.k_p = np.diag(g.k_p)
        self.k_v = np.diag(g.k_v)
        self.k_r = np.diag(g.k_r)
        self.k_omega = np.diag(g.k_omega)
        self.max_tilt = math.radians(35.0)

    def desired_rotation(self, f_d: np.ndarray, yaw: float) -> np.ndarray:
        b3 = -f_d / max(np.linalg.norm(f_d), 1e-6)
        # Limit tilt so that a large error does not flip the vehicle.
        tilt = math.acos(max(-1.0, min(1.0, b3[2])))
        if tilt > self.max_tilt:
            horiz = b3[:2] / max(np.linalg.norm(b3[:2]), 1e-9)
            b3 = np.array([*(math.sin(self.max_tilt) * horiz), math.cos(self.max_tilt)])
        b1c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        b2 = np.cross(b3, b1c)
        b2 /= max(np.linalg.norm(b2), 1e-9)
        b1 = np.cross(b2, b3)
        return np.column_stack([b1, b2, b3])

    def update(
        self, p: np.ndarray, v: np.ndarray, r: np.ndarray, omega: np.ndarray, ref: Reference
    ) -> tuple[float, np.ndarray, np.ndarray]:
        e_p = p - ref.p  # eq. 3.11
        e_v = v - ref.v  # eq. 3.12
        f_d = self.mass * ref.a - self.mass * G * E3 - self.k_p @ e_p - self.k_v @ e_v  # eq. 3.10
        r_d = self.desired_rotation(f_d, ref.yaw)
        thrust = float(-f_d @ (r @ E3))  # eq. 3.9
        return (thrust, *self.attitude(r, omega, r_d))

    def attitude(self, r: np.ndarray, omega: np.ndarray, r_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e_r = 0.5 * vee(r_d.T @ r - r.T @ r_d)  # eq. 3.13
        e_omega = omega  # eq. 3.14 with Ω_d = 0
        moment = np.cross(omega, self.inertia @ omega) - self.k_r @ e_r - self.k_omega @ e_omega  # eq. 3.15
        return moment, r_d


class L1Adaptive:
    """Algorithm 3.1: state predictor on z = [v, Ω], piecewise-constant adaptation, two-stage LPFs.

    The seed's B(R) = [-R e3/m, 0; 0, J^-1] in NED with thrust along -b3, B⊥ = [R e1/m, R e2/m; 0, 0].
    """

    def __init__(self, config: VehicleConfig) -> None:
        g = config.gains
        self.ts = g.ts_s
        self.mass = config.airframe.mass_kg
        self.inertia = np.diag(config.airframe.inertia_kgm2)
        self.inertia_inv = np.linalg.inv(self.inertia)
        a_s = g.a_s * np.eye(6)
        e = expm(a_s * self.ts)
        # Step 3: h = (exp(A_s T_s) - I)^-1 A_s exp(A_s T_s) z~ ; A_s is diagonal so this is cheap.
        self.gain = np.linalg.solve(e - np.eye(6), a_s @ e)
        self.a_s = a_s
        self.alpha_t = math.exp(-g.beta_t * self.ts)
        self.alpha_m1 = math.exp(-g.beta_m[0] * self.ts)
        self.alpha_m2 = math.exp(-g.beta_m[1] * self.ts)
        self.reset()

    def reset(self) -> None:
        self.z_hat: np.ndarray | None = None
        self.z_hat_dot = np.zeros(6)
        self.u_t = 0.0
        self.u_m1 = np.zeros(3)
        self.u_m = np.zeros(3)
        self.sigma = np.zeros(6)

    def _b_bar(self, r: np.ndarray) -> np.ndarray:
        b = np.zeros((6, 6))
        b[0:3, 0] = -r[:, 2] / self.mass
        b[3:6, 1:4] = self.inertia_inv
        b[0:3, 4] = r[:, 0] / self.mass
        b[0:3, 5] = r[:, 1] / self.mass
        return b

    def update(
        self, v: np.ndarray, r: np.ndarray, omega: np.ndarray, u_c: np.ndarray, u_ad_prev: np.ndarray
    ) -> np.ndarray:
        z = np.concatenate([v, omega])
        if self.z_hat is None:
            self.z_hat = z.copy()
        # Step 1: predictor (Euler); step 2: prediction error.
        self.z_hat = self.z_hat + self.ts * self.z_hat_dot
        z_err = self.z_hat - z
        # Step 3-4: piecewise-constant adaptation.
        h = self.gain @ z_err
        b_bar = self._b_bar(r)
        self.sigma = -np.linalg.solve(b_bar, h)
        # Steps 5-6: low-pass filters on the matched part (thrust: one stage; moments: two).
        self.u_t = self.alpha_t * self.u_t + (1.0 - self.alpha_t) * self.sigma[0]
        self.u_m1 = self.alpha_m1 * self.u_m1 + (1.0 - self.alpha_m1) * self.sigma[1:4]
        self.u_m = self.alpha_m2 * self.u_m + (1.0 - self.alpha_m2) * self.u_m1
        u_ad = np.concatenate([[-self.u_t], -self.u_m])  # step 7
        # Predictor derivative for the next step (eq. 3.26) with h = B̄ σ̂.
        f = np.concatenate([G * E3, -self.inertia_inv @ np.cross(omega, self.inertia @ omega)])
        b = b_bar[:, 0:4]
        self.z_hat_dot = f + b @ (u_c + u_ad) + b_bar @ self.sigma + self.a_s @ z_err
        return u_ad


class Allocator:
    """(T, M) -> per-rotor thrust (eq. 3.8 inverted) -> throttle % (Table 3.3 inverted)."""

    def __init__(self, config: VehicleConfig) -> None:
        af = config.airframe
        prop = config.prop
        self.a_inv = np.linalg.inv(mixer_matrix(af.l_m, af.d_m, prop.c_mf))
        self.curve = prop.thrust
        self.f_max = prop.thrust.max_thrust_n

    def throttle(self, thrust: float, moment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = self.a_inv @ np.concatenate([[thrust], moment])
        if f.max() > self.f_max or f.min() < 0.0:
            # Keep attitude authority first: shift, then clip (a simple desaturation).
            f = f + max(0.0, -f.min()) - max(0.0, f.max() - self.f_max)
            f = np.clip(f, 0.0, self.f_max)
        return self.curve.throttle_pct(f), f


class FlightController:
    """Everything PX4's multicopter stack would do for this emulator, at T_s."""

    def __init__(self, config: VehicleConfig) -> None:
        self.config = config
        self.geometric = GeometricController(config)
        self.l1 = L1Adaptive(config)
        self.allocator = Allocator(config)
        self.smoother = SetpointSmoother()
        self.l1_enabled = config.l1
        self.u_ad = np.zeros(4)
        self.u_c = np.zeros(4)

    def reset(self, p: np.ndarray, yaw: float) -> None:
        self.smoother.reset(p, yaw)
        self.l1.reset()
        self.u_ad = np.zeros(4)

    def position_step(
        self,
        p: np.ndarray,
        v: np.ndarray,
        r: np.ndarray,
        omega: np.ndarray,
        target_p: np.ndarray | None,
        target_v: np.ndarray | None,
        yaw: float,
        ref: Reference | None = None,
    ) -> np.ndarray:
        """Throttles for tracking a position (and/or velocity) setpoint, or a full reference if given."""
        if ref is None:
            ref = self.smoother.step(self.config.gains.ts_s, target_p, target_v, yaw)
        thrust, moment, _ = self.geometric.update(p, v, r, omega, ref)
        return self._finish(thrust, moment, v, r, omega)

    def attitude_step(
        self, v: np.ndarray, r: np.ndarray, omega: np.ndarray, r_d: np.ndarray, thrust_n: float
    ) -> np.ndarray:
        moment, _ = self.geometric.attitude(r, omega, r_d)
        return self._finish(thrust_n, moment, v, r, omega)

    def _finish(self, thrust: float, moment: np.ndarray, v: np.ndarray, r: np.ndarray, omega: np.ndarray) -> np.ndarray:
        u_c = np.concatenate([[thrust], moment])
        if self.l1_enabled:
            self.u_ad = self.l1.update(v, r, omega, u_c, self.u_ad)
        else:
            self.u_ad = np.zeros(4)
        self.u_c = u_c
        u = u_c + self.u_ad
        throttle, _ = self.allocator.throttle(float(u[0]), u[1:])
        return throttle

    @staticmethod
    def hat(v: np.ndarray) -> np.ndarray:
        return hat(v)
