"""Flight controller of the emulated drone: geometric SE(3) tracking (eqs. 3.9-3.15) + L1 adaptive
augmentation (section 3.3.4, Algorithm 3.1), a setpoint smoother that turns offboard position steps
into feasible references, and the allocation from (T, M) to motor throttles (eq. 3.8 inverted, Table 3.3).

Pure: state in, commands out; no clock of its own (the caller steps it at T_s = 400 Hz). The classes own
the parameters and the state (in arrays); one compiled function, ``kernels.control_step``, does a whole
step's arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emulators.physics import kernels as k
from emulators.physics.params import VehicleConfig
from groundstation.core.frames import mixer_matrix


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
    Its state (p, v) lives in the flight controller's state array; the limits are read at every step
    (PX4's MPC_XY_VEL_MAX and the scenarios set them in flight)."""

    def __init__(self, state: np.ndarray, omega_n: float = 2.2, v_max_xy: float = 2.0, v_max_z: float = 1.0,
                 a_max: float = 3.0) -> None:  # fmt: skip
        self._state = state
        self.omega_n = omega_n
        self.v_max_xy = v_max_xy
        self.v_max_z = v_max_z
        self.a_max = a_max
        self._ref = np.zeros(9)  # p, v, a of the last reference it produced
        self.yaw = 0.0

    def reset(self, p: np.ndarray, yaw: float) -> None:
        self._state[k.SM_P : k.SM_P + 3] = p
        self._state[k.SM_V : k.SM_V + 3] = 0.0
        self._ref[:] = 0.0
        self._ref[:3] = p
        self.yaw = yaw

    @property
    def ref(self) -> Reference:
        r = self._ref
        return Reference(p=r[:3].copy(), v=r[3:6].copy(), a=r[6:].copy(), yaw=self.yaw)

    def limits(self) -> np.ndarray:
        return np.array([self.omega_n, self.v_max_xy, self.v_max_z, self.a_max])


class GeometricController:
    """Eqs. 3.9-3.15 (Lee et al.), NED, with Omega_d = dOmega_d/dt = 0 (references are smooth and slow)."""

    def __init__(self, config: VehicleConfig) -> None:
        g = config.gains
        self.mass = config.airframe.mass_kg  # nominal: the controller does not know the real mass
        self.j = tuple(float(x) for x in config.airframe.inertia_kgm2)
        self.k_p = tuple(g.k_p)
        self.k_v = tuple(g.k_v)
        self.k_r = tuple(g.k_r)
        self.k_omega = tuple(g.k_omega)
        self.max_tilt = math.radians(35.0)


class L1Adaptive:
    """Algorithm 3.1: state predictor on z = [v, Omega], piecewise-constant adaptation, two-stage LPFs.

    The seed's B(R) = [-R e3/m, 0; 0, J^-1] in NED with thrust along -b3, B_perp = [R e1/m, R e2/m; 0, 0].
    A_s = a I (Table 3.4), so (exp(A_s T_s) - I)^-1 A_s exp(A_s T_s) is a scalar gain, and Bbar^-1 has a
    closed form (the velocity block of Bbar is R with its columns reordered, over m; the rate block J^-1).
    Its state lives in the flight controller's state array.
    """

    def __init__(self, config: VehicleConfig, state: np.ndarray) -> None:
        g = config.gains
        self._state = state
        self.ts = g.ts_s
        a = g.a_s
        e = math.exp(a * self.ts)
        self.a_s = a
        self.gain = a * e / (e - 1.0)  # step 3
        self.alpha_t = math.exp(-g.beta_t * self.ts)
        self.alpha_m1 = math.exp(-g.beta_m[0] * self.ts)
        self.alpha_m2 = math.exp(-g.beta_m[1] * self.ts)
        self.reset()

    def reset(self) -> None:
        self._state[k.L1_ZH : k.L1_FRESH] = 0.0
        self._state[k.L1_FRESH] = 1.0  # z_hat starts at the next measurement

    @property
    def u_ad(self) -> np.ndarray:
        return self._state[k.L1_UAD : k.L1_UAD + 4].copy()


class Allocator:
    """(T, M) -> per-rotor thrust (eq. 3.8 inverted) -> throttle % (Table 3.3 inverted)."""

    def __init__(self, config: VehicleConfig) -> None:
        af = config.airframe
        prop = config.prop
        self.mix = np.ascontiguousarray(mixer_matrix(af.l_m, af.d_m, prop.c_mf))
        self.a_inv = np.ascontiguousarray(np.linalg.inv(self.mix))
        self.curve = prop.thrust
        self.f_max = prop.thrust.max_thrust_n
        c = self.curve
        self.t_split = c.low[0] * c.split_pct**2 + c.low[1] * c.split_pct

    def curve_params(self) -> list[float]:
        c = self.curve
        return [self.f_max, c.low[0], c.low[1], c.high[0], c.high[1], self.t_split]

    def throttle(self, thrust: float, moment: np.ndarray | tuple[float, ...]) -> tuple[list[float], list[float]]:
        pr = np.zeros(k.PARAMS_LEN)
        pr[k.P_FMAX :] = self.curve_params()
        throttle, f = np.zeros(4), np.zeros(4)
        k.allocate(np.array([thrust, *moment], dtype=float), self.a_inv, pr, throttle, f)
        return throttle.tolist(), f.tolist()


_NAN3 = np.full(3, np.nan)
_NO_ROT = np.eye(3)


class FlightController:
    """Everything PX4's multicopter stack would do for this emulator, at T_s."""

    def __init__(self, config: VehicleConfig) -> None:
        self.config = config
        self._state = np.zeros(k.STATE_LEN)
        self.geometric = GeometricController(config)
        self.l1 = L1Adaptive(config, self._state)
        self.allocator = Allocator(config)
        self.smoother = SetpointSmoother(self._state)
        self.l1_enabled = config.l1
        geo, l1 = self.geometric, self.l1
        pr = np.zeros(k.PARAMS_LEN)
        pr[k.P_M] = geo.mass
        pr[k.P_KP : k.P_KP + 3] = geo.k_p
        pr[k.P_KV : k.P_KV + 3] = geo.k_v
        pr[k.P_KR : k.P_KR + 3] = geo.k_r
        pr[k.P_KW : k.P_KW + 3] = geo.k_omega
        pr[k.P_J : k.P_J + 3] = geo.j
        pr[k.P_TILT] = geo.max_tilt
        pr[k.P_TS], pr[k.P_AS], pr[k.P_GAIN] = l1.ts, l1.a_s, l1.gain
        pr[k.P_AT], pr[k.P_A1], pr[k.P_A2] = l1.alpha_t, l1.alpha_m1, l1.alpha_m2
        pr[k.P_FMAX :] = self.allocator.curve_params()
        self._params = pr
        self._throttle = np.zeros(4)
        self._rotor_thrust = np.zeros(4)
        self._given_ref = np.zeros(9)

    @property
    def u_ad(self) -> np.ndarray:
        return self.l1.u_ad

    @property
    def u_c(self) -> np.ndarray:
        return self._state[k.U_C : k.U_C + 4].copy()

    def reset(self, p: np.ndarray, yaw: float) -> None:
        self.smoother.reset(p, yaw)
        self.l1.reset()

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
        sm = self.smoother
        if ref is None:
            mode, ref_arr, yaw_d = k.MODE_SMOOTHER, sm._ref, yaw
            sm.yaw = yaw
        else:
            mode, ref_arr, yaw_d = k.MODE_REFERENCE, self._given_ref, ref.yaw
            ref_arr[:3], ref_arr[3:6], ref_arr[6:] = ref.p, ref.v, ref.a
        tp = _NAN3 if target_p is None else np.asarray(target_p, dtype=float)
        tv = _NAN3 if target_v is None else np.asarray(target_v, dtype=float)
        return self._step(mode, p, v, r, omega, tp, tv, yaw_d, ref_arr, sm.limits(), _NO_ROT, 0.0)

    def attitude_step(
        self, v: np.ndarray, r: np.ndarray, omega: np.ndarray, r_d: np.ndarray, thrust_n: float
    ) -> np.ndarray:
        r_d = np.ascontiguousarray(r_d, dtype=float)
        return self._step(k.MODE_ATTITUDE, v, v, r, omega, _NAN3, _NAN3, 0.0, self._given_ref,
                          self.smoother.limits(), r_d, float(thrust_n))  # fmt: skip

    def _step(self, mode, p, v, r, omega, tp, tv, yaw, ref_arr, limits, r_d, thrust_n):
        k.control_step(self._state, self._params, self.allocator.a_inv, self.allocator.mix, mode, self.l1_enabled, p, v,
                       np.ascontiguousarray(r), omega, tp, tv, float(yaw), limits, ref_arr, r_d, thrust_n,
                       self._throttle, self._rotor_thrust)  # fmt: skip
        return self._throttle.copy()
