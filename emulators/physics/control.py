"""Flight controller of the emulated drone: geometric SE(3) tracking (eqs. 3.9-3.15) + L1 adaptive
augmentation (section 3.3.4, Algorithm 3.1), a setpoint smoother that turns offboard position steps
into feasible references, and the allocation from (T, M) to motor throttles (eq. 3.8 inverted, Table 3.3).

Pure: state in, commands out; no clock of its own (the caller steps it at T_s = 400 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emulators.physics.params import G, VehicleConfig
from groundstation.core.frames import mixer_matrix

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
    acceleration limits, like PX4's trajectory generator: offboard steps become flyable references.

    The control-rate classes below are written in scalars: at 400 Hz, numpy's per-call overhead on
    3-vectors would cost more than all the arithmetic (the emulator must run 50x real time)."""

    def __init__(self, omega_n: float = 2.2, v_max_xy: float = 2.0, v_max_z: float = 1.0, a_max: float = 3.0) -> None:
        self.omega_n = omega_n
        self.v_max_xy = v_max_xy
        self.v_max_z = v_max_z
        self.a_max = a_max
        self.ref = Reference()
        self._p = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]

    def reset(self, p: np.ndarray, yaw: float) -> None:
        self._p = [float(x) for x in p]
        self._v = [0.0, 0.0, 0.0]
        self.ref = Reference(p=np.array(self._p), yaw=yaw)

    def step(self, dt: float, target_p: np.ndarray | None, target_v: np.ndarray | None, yaw: float) -> Reference:
        wn = self.omega_n
        p, v = self._p, self._v
        # p'' = 2 wn (wn/2 (target - p) - p'): critically damped, time constant 1/wn. Axes whose
        # position is NaN (or absent) follow the velocity setpoint instead, as PX4's type_mask allows.
        vel = [0.0, 0.0, 0.0] if target_v is None else [0.0 if math.isnan(x) else float(x) for x in target_v]
        v_des = list(vel)
        if target_p is not None:
            for i in range(3):
                tp = float(target_p[i])
                if not math.isnan(tp):
                    v_des[i] = 0.5 * wn * (tp - p[i]) + vel[i]
        xy = math.hypot(v_des[0], v_des[1])
        if xy > self.v_max_xy:
            k = self.v_max_xy / xy
            v_des[0] *= k
            v_des[1] *= k
        v_des[2] = min(self.v_max_z, max(-self.v_max_z, v_des[2]))
        a = [2.0 * wn * (v_des[i] - v[i]) for i in range(3)]
        na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        if na > self.a_max:
            k = self.a_max / na
            a = [a[0] * k, a[1] * k, a[2] * k]
        for i in range(3):
            v[i] += a[i] * dt
            p[i] += v[i] * dt
        # Lists, not arrays: the geometric controller reads them as scalars right away.
        self.ref = Reference(p=list(p), v=list(v), a=a, yaw=yaw)  # type: ignore[arg-type]
        return self.ref


def _as_list(x: np.ndarray | list[float]) -> list[float]:
    return x.tolist() if isinstance(x, np.ndarray) else x


def _mat(r: np.ndarray) -> tuple[float, ...]:
    return tuple(r.ravel().tolist())


class GeometricController:
    """Eqs. 3.9-3.15 (Lee et al.), NED, with Ω_d = Ω̇_d = 0 (references are smooth and slow)."""

    def __init__(self, config: VehicleConfig) -> None:
        g = config.gains
        self.mass = config.airframe.mass_kg  # nominal: the controller does not know the real mass
        self.inertia = np.diag(config.airframe.inertia_kgm2)
        self.j = tuple(float(x) for x in config.airframe.inertia_kgm2)
        self.k_p = tuple(g.k_p)
        self.k_v = tuple(g.k_v)
        self.k_r = tuple(g.k_r)
        self.k_omega = tuple(g.k_omega)
        self.max_tilt = math.radians(35.0)

    def desired_rotation(self, f_d: tuple[float, float, float], yaw: float) -> tuple[float, ...]:
        """R_d = [b1 b2 b3] with b3 = -F_d/|F_d| (tilt-limited) and b1 from the yaw (row-major 9-tuple)."""
        n = math.sqrt(f_d[0] ** 2 + f_d[1] ** 2 + f_d[2] ** 2) or 1e-6
        b3x, b3y, b3z = -f_d[0] / n, -f_d[1] / n, -f_d[2] / n
        if b3z < math.cos(self.max_tilt):  # limit tilt so that a large error does not flip the vehicle
            h = math.hypot(b3x, b3y) or 1e-9
            st = math.sin(self.max_tilt)
            b3x, b3y, b3z = st * b3x / h, st * b3y / h, math.cos(self.max_tilt)
        cx, cy = math.cos(yaw), math.sin(yaw)
        # b2 = b3 x b1c / |.| ; b1 = b2 x b3
        b2x, b2y, b2z = b3y * 0.0 - b3z * cy, b3z * cx - b3x * 0.0, b3x * cy - b3y * cx
        n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z) or 1e-9
        b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
        b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
        return (b1x, b2x, b3x, b1y, b2y, b3y, b1z, b2z, b3z)

    def update(
        self, p: np.ndarray, v: np.ndarray, r: np.ndarray, omega: np.ndarray, ref: Reference
    ) -> tuple[float, np.ndarray, tuple[float, ...]]:
        m = self.mass
        kp, kv = self.k_p, self.k_v
        pl, vl = p.tolist(), v.tolist()
        rp, rv, ra = _as_list(ref.p), _as_list(ref.v), _as_list(ref.a)
        # eqs. 3.10-3.12: F_d = m a_d - m g e3 - K_p e_p - K_v e_v
        f_d = (
            m * ra[0] - kp[0] * (pl[0] - rp[0]) - kv[0] * (vl[0] - rv[0]),
            m * ra[1] - kp[1] * (pl[1] - rp[1]) - kv[1] * (vl[1] - rv[1]),
            m * ra[2] - m * G - kp[2] * (pl[2] - rp[2]) - kv[2] * (vl[2] - rv[2]),
        )
        rm = _mat(r)
        r_d = self.desired_rotation(f_d, ref.yaw)
        thrust = -(f_d[0] * rm[2] + f_d[1] * rm[5] + f_d[2] * rm[8])  # eq. 3.9: -F_d . R e3
        moment = self._attitude(rm, omega.tolist(), r_d)
        return thrust, moment, r_d

    def attitude(self, r: np.ndarray, omega: np.ndarray, r_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._attitude(_mat(r), omega.tolist(), _mat(r_d)), r_d

    def _attitude(self, r: tuple[float, ...], w: list[float], d: tuple[float, ...]) -> np.ndarray:
        # E = R_d^T R (row-major 3x3); e_R = 1/2 vee(E - E^T)  (eq. 3.13)
        def e(i: int, j: int) -> float:
            return d[i] * r[j] + d[3 + i] * r[3 + j] + d[6 + i] * r[6 + j]

        e_r = (0.5 * (e(2, 1) - e(1, 2)), 0.5 * (e(0, 2) - e(2, 0)), 0.5 * (e(1, 0) - e(0, 1)))
        jx, jy, jz = self.j
        wx, wy, wz = w
        kr, kw = self.k_r, self.k_omega
        # eq. 3.15 with Ω_d = 0: M = Ω x JΩ - K_R e_R - K_Ω e_Ω (e_Ω = Ω, eq. 3.14)
        return np.array(
            [
                wy * jz * wz - wz * jy * wy - kr[0] * e_r[0] - kw[0] * wx,
                wz * jx * wx - wx * jz * wz - kr[1] * e_r[1] - kw[1] * wy,
                wx * jy * wy - wy * jx * wx - kr[2] * e_r[2] - kw[2] * wz,
            ]
        )


class L1Adaptive:
    """Algorithm 3.1: state predictor on z = [v, Ω], piecewise-constant adaptation, two-stage LPFs.

    The seed's B(R) = [-R e3/m, 0; 0, J^-1] in NED with thrust along -b3, B⊥ = [R e1/m, R e2/m; 0, 0].
    A_s = a I (Table 3.4), so (exp(A_s T_s) - I)^-1 A_s exp(A_s T_s) is a scalar gain, and B̄^-1 has a
    closed form (the velocity block of B̄ is R with its columns reordered, over m; the rate block J^-1).
    """

    def __init__(self, config: VehicleConfig) -> None:
        g = config.gains
        self.ts = g.ts_s
        self.mass = config.airframe.mass_kg
        self.j = tuple(float(x) for x in config.airframe.inertia_kgm2)
        a = g.a_s
        e = math.exp(a * self.ts)
        self.a_s = a
        self.gain = a * e / (e - 1.0)  # step 3
        self.alpha_t = math.exp(-g.beta_t * self.ts)
        self.alpha_m1 = math.exp(-g.beta_m[0] * self.ts)
        self.alpha_m2 = math.exp(-g.beta_m[1] * self.ts)
        self.reset()

    def reset(self) -> None:
        self.z_hat: list[float] | None = None
        self.z_hat_dot = [0.0] * 6
        self.u_t = 0.0
        self.u_m1 = [0.0, 0.0, 0.0]
        self.u_m = [0.0, 0.0, 0.0]
        self.sigma: tuple[float, ...] = (0.0,) * 6

    def update(
        self, v: np.ndarray, r: np.ndarray, omega: np.ndarray, u_c: np.ndarray, u_ad_prev: np.ndarray
    ) -> np.ndarray:
        z = v.tolist() + omega.tolist()
        if self.z_hat is None:
            self.z_hat = list(z)
        ts = self.ts
        zh = [self.z_hat[i] + ts * self.z_hat_dot[i] for i in range(6)]  # step 1: predictor (Euler)
        self.z_hat = zh
        zt = [zh[i] - z[i] for i in range(6)]  # step 2: prediction error
        g = self.gain
        h = [g * x for x in zt]  # step 3
        rm = _mat(r)
        m = self.mass
        jx, jy, jz = self.j
        # step 4: σ̂ = -B̄^-1 h in closed form
        rt0 = rm[0] * h[0] + rm[3] * h[1] + rm[6] * h[2]  # (R^T h_v)
        rt1 = rm[1] * h[0] + rm[4] * h[1] + rm[7] * h[2]
        rt2 = rm[2] * h[0] + rm[5] * h[1] + rm[8] * h[2]
        sig = (m * rt2, -jx * h[3], -jy * h[4], -jz * h[5], -m * rt0, -m * rt1)
        self.sigma = sig
        # Steps 5-6: low-pass filters on the matched part (thrust: one stage; moments: two).
        at, a1, a2 = self.alpha_t, self.alpha_m1, self.alpha_m2
        self.u_t = at * self.u_t + (1.0 - at) * sig[0]
        u_m1 = [a1 * self.u_m1[i] + (1.0 - a1) * sig[1 + i] for i in range(3)]
        u_m = [a2 * self.u_m[i] + (1.0 - a2) * u_m1[i] for i in range(3)]
        self.u_m1, self.u_m = u_m1, u_m
        u_ad = (-self.u_t, -u_m[0], -u_m[1], -u_m[2])  # step 7
        # Predictor derivative for the next step (eq. 3.26) with h = B̄ σ̂.
        uc = u_c
        t_all = uc[0] + u_ad[0] + sig[0]
        acc_v = [
            (-rm[2 + 3 * k] * t_all + rm[3 * k] * sig[4] + rm[1 + 3 * k] * sig[5]) / m + (G if k == 2 else 0.0)
            for k in range(3)
        ]
        wx, wy, wz = z[3], z[4], z[5]
        acc_w = [
            (uc[1] + u_ad[1] + sig[1] - (wy * jz * wz - wz * jy * wy)) / jx,
            (uc[2] + u_ad[2] + sig[2] - (wz * jx * wx - wx * jz * wz)) / jy,
            (uc[3] + u_ad[3] + sig[3] - (wx * jy * wy - wy * jx * wx)) / jz,
        ]
        a = self.a_s
        self.z_hat_dot = [acc_v[0] + a * zt[0], acc_v[1] + a * zt[1], acc_v[2] + a * zt[2]] + [
            acc_w[i] + a * zt[3 + i] for i in range(3)
        ]
        return u_ad


class Allocator:
    """(T, M) -> per-rotor thrust (eq. 3.8 inverted) -> throttle % (Table 3.3 inverted)."""

    def __init__(self, config: VehicleConfig) -> None:
        af = config.airframe
        prop = config.prop
        self.a_inv = np.linalg.inv(mixer_matrix(af.l_m, af.d_m, prop.c_mf))
        self._a_inv = [tuple(row) for row in self.a_inv.tolist()]
        self.curve = prop.thrust
        self.f_max = prop.thrust.max_thrust_n
        c = self.curve
        self._t_split = c.low[0] * c.split_pct**2 + c.low[1] * c.split_pct

    def throttle(self, thrust: float, moment: np.ndarray | tuple[float, ...]) -> tuple[list[float], list[float]]:
        u0, u1, u2, u3 = float(thrust), float(moment[0]), float(moment[1]), float(moment[2])
        fmax = self.f_max
        # Like PX4's mixer, yaw has the lowest priority: first mix thrust, roll and pitch, then add
        # only as much yaw as the motors' remaining headroom allows (a collision on one rotor must not
        # make the mixer starve the opposite rotor to hold the heading).
        base = [r[0] * u0 + r[1] * u1 + r[2] * u2 for r in self._a_inv]
        yaw = [r[3] * u3 for r in self._a_inv]
        scale = 1.0
        for i in range(4):
            b, y = base[i], yaw[i]
            if y > 0.0 and b + y > fmax:
                scale = min(scale, max(0.0, (fmax - b) / y))
            elif y < 0.0 and b + y < 0.0:
                scale = min(scale, max(0.0, -b / y))
        f = [base[i] + scale * yaw[i] for i in range(4)]
        lo, hi = min(f), max(f)
        if hi > fmax or lo < 0.0:
            # Keep attitude authority over thrust: shift, then clip (a simple desaturation).
            shift = max(0.0, -lo) - max(0.0, hi - fmax)
            f = [min(fmax, max(0.0, x + shift)) for x in f]
        c = self.curve
        (la, lb), (ha, hb) = c.low, c.high
        split = self._t_split
        out = []
        for t in f:
            a, b = (la, lb) if t < split else (ha, hb)
            x = (-b + math.sqrt(b * b + 4.0 * a * (t if t > 0.0 else 0.0))) / (2.0 * a)
            out.append(100.0 if x > 100.0 else (0.0 if x < 0.0 else x))
        return out, f


class FlightController:
    """Everything PX4's multicopter stack would do for this emulator, at T_s."""

    def __init__(self, config: VehicleConfig) -> None:
        self.config = config
        self.geometric = GeometricController(config)
        self.l1 = L1Adaptive(config)
        self.allocator = Allocator(config)
        self.smoother = SetpointSmoother()
        self.l1_enabled = config.l1
        self.u_ad: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self.u_c: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)

    def reset(self, p: np.ndarray, yaw: float) -> None:
        self.smoother.reset(p, yaw)
        self.l1.reset()
        self.u_ad = (0.0, 0.0, 0.0, 0.0)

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

    def _finish(
        self, thrust: float, moment: np.ndarray, v: np.ndarray, r: np.ndarray, omega: np.ndarray
    ) -> list[float]:
        u_c = np.array([thrust, moment[0], moment[1], moment[2]])
        if self.l1_enabled:
            self.u_ad = self.l1.update(v, r, omega, u_c, self.u_ad)
            u = u_c + self.u_ad
        else:
            self.u_ad = np.zeros(4)
            u = u_c
        self.u_c = u_c
        throttle, _ = self.allocator.throttle(float(u[0]), u[1:])
        return throttle
