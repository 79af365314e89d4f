"""Compiled inner loops of the emulated drone: controller, rigid body, rotors, propeller impacts (the world's
queries are ``world_kernels``).

Why compiled: the emulator steps 400-800 times per emulated second, and in Python every one of those
steps costs ~75 us of interpreter work for ~2 us of arithmetic (#13 profile: no function above 8 % of
the time; with obstacles, the per-rotor and per-bar Python was two thirds of it). numba compiles these
functions once per machine (``cache=True`` keeps the machine code beside the source, so later processes
load it in milliseconds) and they are then called with plain arrays. With ``NUMBA_DISABLE_JIT=1`` the
same functions run as ordinary Python, to the same bit (tests/test_flight.py flies a bar strike both
ways); `tombo-gs bench drone --against REV` prints the speed beside an older revision's.

The equations are the ones control.py, vehicle.py, propeller.py and world.py document (eqs. 3.6,
3.8-3.15, Algorithm 3.1, section 4.1); those classes own the parameters and the state arrays and call these.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from emulators.physics.params import G

#: Layout of the controller's state array (float64): the smoother's p, v; L1's z_hat, z_hat_dot, u_t,
#: u_m1, u_m, u_ad; the last u_c; a flag (1.0: z_hat must be initialised from the next measurement).
SM_P, SM_V = 0, 3
L1_ZH, L1_ZHD, L1_UT, L1_UM1, L1_UM, L1_UAD, U_C, L1_FRESH = 6, 12, 18, 19, 22, 25, 29, 33
STATE_LEN = 34
#: Layout of the controller's parameter array: mass, K_p, K_v, K_R, K_Omega, J, max tilt, L1's T_s, a_s,
#: gain, alpha_T, alpha_M1, alpha_M2, f_max, the thrust curve (low a, b, high a, b, thrust at the split).
P_M, P_KP, P_KV, P_KR, P_KW, P_J, P_TILT = 0, 1, 4, 7, 10, 13, 16
P_TS, P_AS, P_GAIN, P_AT, P_A1, P_A2, P_FMAX, P_CURVE = 17, 18, 19, 20, 21, 22, 23, 24
PARAMS_LEN = 29
#: Layout of the reference array the controller flew (p, v, a) and of the mode argument.
MODE_SMOOTHER, MODE_REFERENCE, MODE_ATTITUDE = 0, 1, 2


@njit(cache=True)
def _smoother(st, dt, wn, v_max_xy, v_max_z, a_max, tp, tv, ref):
    # p'' = 2 wn (wn/2 (target - p) - p'): critically damped; NaN position axes follow the velocity.
    vd = np.empty(3)
    for i in range(3):
        vel = 0.0 if math.isnan(tv[i]) else tv[i]
        vd[i] = vel if math.isnan(tp[i]) else 0.5 * wn * (tp[i] - st[SM_P + i]) + vel
    xy = math.hypot(vd[0], vd[1])
    if xy > v_max_xy:
        k = v_max_xy / xy
        vd[0] *= k
        vd[1] *= k
    vd[2] = min(v_max_z, max(-v_max_z, vd[2]))
    a = np.empty(3)
    for i in range(3):
        a[i] = 2.0 * wn * (vd[i] - st[SM_V + i])
    na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    if na > a_max:
        k = a_max / na
        for i in range(3):
            a[i] *= k
    for i in range(3):
        st[SM_V + i] += a[i] * dt
        st[SM_P + i] += st[SM_V + i] * dt
        ref[i] = st[SM_P + i]
        ref[3 + i] = st[SM_V + i]
        ref[6 + i] = a[i]


@njit(cache=True)
def desired_rotation(f0, f1, f2, yaw, max_tilt):
    """R_d = [b1 b2 b3], b3 = -F_d/|F_d| (tilt-limited), b1 from the yaw; row-major 9 values."""
    n = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    if n == 0.0:
        n = 1e-6
    b3x, b3y, b3z = -f0 / n, -f1 / n, -f2 / n
    if b3z < math.cos(max_tilt):  # a large error must not flip the vehicle
        h = math.hypot(b3x, b3y)
        if h == 0.0:
            h = 1e-9
        st = math.sin(max_tilt)
        b3x, b3y, b3z = st * b3x / h, st * b3y / h, math.cos(max_tilt)
    cx, cy = math.cos(yaw), math.sin(yaw)
    b2x, b2y, b2z = -b3z * cy, b3z * cx, b3x * cy - b3y * cx  # b3 x b1c
    n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
    if n2 == 0.0:
        n2 = 1e-9
    b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
    b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
    return np.array([b1x, b2x, b3x, b1y, b2y, b3y, b1z, b2z, b3z])


@njit(cache=True)
def attitude_moment(r, w, d, pr):
    """Eq. 3.15 with Omega_d = 0: M = Omega x J Omega - K_R e_R - K_Omega Omega; r, d row-major 9 values."""
    e = np.empty((3, 3))  # E = R_d^T R
    for i in range(3):
        for j in range(3):
            e[i, j] = d[i] * r[j] + d[3 + i] * r[3 + j] + d[6 + i] * r[6 + j]
    e0, e1, e2 = 0.5 * (e[2, 1] - e[1, 2]), 0.5 * (e[0, 2] - e[2, 0]), 0.5 * (e[1, 0] - e[0, 1])
    jx, jy, jz = pr[P_J], pr[P_J + 1], pr[P_J + 2]
    wx, wy, wz = w[0], w[1], w[2]
    m = np.empty(3)
    m[0] = wy * jz * wz - wz * jy * wy - pr[P_KR] * e0 - pr[P_KW] * wx
    m[1] = wz * jx * wx - wx * jz * wz - pr[P_KR + 1] * e1 - pr[P_KW + 1] * wy
    m[2] = wx * jy * wy - wy * jx * wx - pr[P_KR + 2] * e2 - pr[P_KW + 2] * wz
    return m


@njit(cache=True)
def _l1_adapt(st, pr, v, r, w):
    """Algorithm 3.1 steps 1-7: predictor, prediction error, sigma, the filters, u_ad (into the state).
    Returns sigma and the prediction error for the predictor's next derivative (``_l1_predict``)."""
    z = np.empty(6)
    for i in range(3):
        z[i] = v[i]
        z[3 + i] = w[i]
    if st[L1_FRESH] != 0.0:
        for i in range(6):
            st[L1_ZH + i] = z[i]
        st[L1_FRESH] = 0.0
    ts = pr[P_TS]
    zt = np.empty(6)
    h = np.empty(6)
    for i in range(6):
        st[L1_ZH + i] += ts * st[L1_ZHD + i]  # step 1: predictor (Euler)
        zt[i] = st[L1_ZH + i] - z[i]  # step 2: prediction error
        h[i] = pr[P_GAIN] * zt[i]  # step 3
    m = pr[P_M]
    jx, jy, jz = pr[P_J], pr[P_J + 1], pr[P_J + 2]
    rt0 = r[0] * h[0] + r[3] * h[1] + r[6] * h[2]  # step 4: sigma = -Bbar^-1 h, closed form
    rt1 = r[1] * h[0] + r[4] * h[1] + r[7] * h[2]
    rt2 = r[2] * h[0] + r[5] * h[1] + r[8] * h[2]
    sig = np.array([m * rt2, -jx * h[3], -jy * h[4], -jz * h[5], -m * rt0, -m * rt1])
    at, a1, a2 = pr[P_AT], pr[P_A1], pr[P_A2]  # steps 5-6: low-pass filters on the matched part
    st[L1_UT] = at * st[L1_UT] + (1.0 - at) * sig[0]
    for i in range(3):
        st[L1_UM1 + i] = a1 * st[L1_UM1 + i] + (1.0 - a1) * sig[1 + i]
        st[L1_UM + i] = a2 * st[L1_UM + i] + (1.0 - a2) * st[L1_UM1 + i]
    st[L1_UAD] = -st[L1_UT]  # step 7
    for i in range(3):
        st[L1_UAD + 1 + i] = -st[L1_UM + i]
    return sig, zt


@njit(cache=True)
def _l1_predict(st, pr, v, r, w, u, sig, zt):
    """The predictor's derivative for the next step (eq. 3.26), driven by ``u``: the (T, M) the rotors were
    asked for. Where the mixer saturated that is less than u_c + u_ad, and a predictor fed the demand
    instead sees the shortfall as an uncertainty, estimates it, asks for still more and winds up (a
    struck rigid carbon trial's yaw estimate grew to 1.2 N m while the vehicle coned at 45 deg tilt)."""
    m = pr[P_M]
    jx, jy, jz = pr[P_J], pr[P_J + 1], pr[P_J + 2]
    t_all = u[0] + sig[0]
    a = pr[P_AS]
    for k in range(3):
        acc = (-r[2 + 3 * k] * t_all + r[3 * k] * sig[4] + r[1 + 3 * k] * sig[5]) / m
        if k == 2:
            acc += G
        st[L1_ZHD + k] = acc + a * zt[k]
    wx, wy, wz = w[0], w[1], w[2]
    st[L1_ZHD + 3] = (u[1] + sig[1] - (wy * jz * wz - wz * jy * wy)) / jx + a * zt[3]
    st[L1_ZHD + 4] = (u[2] + sig[2] - (wz * jx * wx - wx * jz * wz)) / jy + a * zt[4]
    st[L1_ZHD + 5] = (u[3] + sig[3] - (wx * jy * wy - wy * jx * wx)) / jz + a * zt[5]


@njit(cache=True)
def allocate(u, a_inv, pr, throttle, rotor_thrust):
    """(T, M) -> rotor thrusts (eq. 3.8 inverted) -> throttle % (Table 3.3 inverted). Like PX4's mixer,
    yaw has the lowest priority: it gets only the headroom thrust, roll and pitch leave (a strike on one
    rotor must not make the mixer starve the opposite one to hold the heading)."""
    fmax = pr[P_FMAX]
    scale = 1.0
    base = np.empty(4)
    yaw = np.empty(4)
    for i in range(4):
        base[i] = a_inv[i, 0] * u[0] + a_inv[i, 1] * u[1] + a_inv[i, 2] * u[2]
        yaw[i] = a_inv[i, 3] * u[3]
        b, y = base[i], yaw[i]
        if y > 0.0 and b + y > fmax:
            scale = min(scale, max(0.0, (fmax - b) / y))
        elif y < 0.0 and b + y < 0.0:
            scale = min(scale, max(0.0, -b / y))
    lo, hi = math.inf, -math.inf
    saturated = scale < 1.0
    for i in range(4):
        rotor_thrust[i] = base[i] + scale * yaw[i]
        lo = min(lo, rotor_thrust[i])
        hi = max(hi, rotor_thrust[i])
    if hi > fmax or lo < 0.0:  # keep attitude authority over thrust: shift, then clip
        saturated = True
        shift = max(0.0, -lo) - max(0.0, hi - fmax)
        for i in range(4):
            rotor_thrust[i] = min(fmax, max(0.0, rotor_thrust[i] + shift))
    la, lb, ha, hb, split = pr[P_CURVE], pr[P_CURVE + 1], pr[P_CURVE + 2], pr[P_CURVE + 3], pr[P_CURVE + 4]
    for i in range(4):
        t = rotor_thrust[i]
        a, b = (la, lb) if t < split else (ha, hb)
        x = (-b + math.sqrt(b * b + 4.0 * a * (t if t > 0.0 else 0.0))) / (2.0 * a)
        throttle[i] = 100.0 if x > 100.0 else (0.0 if x < 0.0 else x)
    return saturated


@njit(cache=True)
def control_step(
    st, pr, a_inv, mix, mode, l1_on, p, v, r, w, tp, tv, yaw, smoother, ref, r_d_in, thrust_in, throttle, rotor_thrust
):
    """One controller step at T_s. ``mode``: MODE_SMOOTHER (the smoother turns the position/velocity target
    tp/tv into the reference, written into ``ref``), MODE_REFERENCE (``ref`` is given), MODE_ATTITUDE
    (``r_d_in`` and ``thrust_in`` are given). ``smoother``: omega_n, v_max_xy, v_max_z, a_max."""
    rm = r.ravel()
    uc = np.empty(4)
    if mode == MODE_ATTITUDE:
        uc[0] = thrust_in
        mom = attitude_moment(rm, w, r_d_in.ravel(), pr)
    else:
        if mode == MODE_SMOOTHER:
            _smoother(st, pr[P_TS], smoother[0], smoother[1], smoother[2], smoother[3], tp, tv, ref)
        m = pr[P_M]
        # eqs. 3.10-3.12: F_d = m a_d - m g e3 - K_p e_p - K_v e_v
        f0 = m * ref[6] - pr[P_KP] * (p[0] - ref[0]) - pr[P_KV] * (v[0] - ref[3])
        f1 = m * ref[7] - pr[P_KP + 1] * (p[1] - ref[1]) - pr[P_KV + 1] * (v[1] - ref[4])
        f2 = m * ref[8] - m * G - pr[P_KP + 2] * (p[2] - ref[2]) - pr[P_KV + 2] * (v[2] - ref[5])
        d = desired_rotation(f0, f1, f2, yaw, pr[P_TILT])
        uc[0] = -(f0 * rm[2] + f1 * rm[5] + f2 * rm[8])  # eq. 3.9: -F_d . R e3
        mom = attitude_moment(rm, w, d, pr)
    for i in range(3):
        uc[1 + i] = mom[i]
    for i in range(4):
        st[U_C + i] = uc[i]
    if l1_on:
        sig, zt = _l1_adapt(st, pr, v, rm, w)
    else:
        for i in range(4):
            st[L1_UAD + i] = 0.0
    u = np.empty(4)
    for i in range(4):
        u[i] = uc[i] + st[L1_UAD + i]
    saturated = allocate(u, a_inv, pr, throttle, rotor_thrust)
    if l1_on:
        if saturated:  # what the rotors were asked for: eq. 3.8 on the mixed thrusts
            for i in range(4):
                u[i] = mix[i, 0] * rotor_thrust[0] + mix[i, 1] * rotor_thrust[1]
                u[i] += mix[i, 2] * rotor_thrust[2] + mix[i, 3] * rotor_thrust[3]
        _l1_predict(st, pr, v, rm, w, u, sig, zt)


@njit(cache=True)
def body_step(dt, m, j, thrust, rx, ry, torque_extra, motors_z, force_ned, contact_frd, r, v, p, w, drag_c):
    """Eq. 3.6 (diagonal J) and the translational dynamics, one explicit step, in NED / FRD.
    ``torque_extra``: body torques besides the rotors' (external, hull, contact); ``force_ned``: external
    forces besides thrust and gravity; ``contact_frd``: the rotors' contact force in the body frame;
    ``drag_c`` the linear drag coefficient (0: none). Returns new (r, v, p, omega, specific force)."""
    t0, t1, t2, t3 = thrust[0], thrust[1], thrust[2], thrust[3]
    m_x = -(ry[0] * t0 + ry[1] * t1 + ry[2] * t2 + ry[3] * t3) + torque_extra[0]  # eq. 3.8: M = r x (-T b3)
    m_y = rx[0] * t0 + rx[1] * t1 + rx[2] * t2 + rx[3] * t3 + torque_extra[1]
    m_z = motors_z + torque_extra[2]
    t_total = t0 + t1 + t2 + t3
    c0, c1, c2 = contact_frd[0], contact_frd[1], contact_frd[2]
    fx = -t_total * r[0, 2] + force_ned[0] + r[0, 0] * c0 + r[0, 1] * c1 + r[0, 2] * c2
    fy = -t_total * r[1, 2] + force_ned[1] + r[1, 0] * c0 + r[1, 1] * c1 + r[1, 2] * c2
    fz = -t_total * r[2, 2] + m * G + force_ned[2] + r[2, 0] * c0 + r[2, 1] * c1 + r[2, 2] * c2
    vx, vy, vz = v[0], v[1], v[2]
    if drag_c > 0.0:
        c = drag_c * math.sqrt(vx * vx + vy * vy + vz * vz)
        fx -= c * vx
        fy -= c * vy
        fz -= c * vz
    ax, ay, az = fx / m, fy / m, fz / m
    sx, sy, sz = ax, ay, az - G  # IMU specific force, R^T (a - g e3)
    acc = np.empty(3)
    acc[0] = r[0, 0] * sx + r[1, 0] * sy + r[2, 0] * sz
    acc[1] = r[0, 1] * sx + r[1, 1] * sy + r[2, 1] * sz
    acc[2] = r[0, 2] * sx + r[1, 2] * sy + r[2, 2] * sz
    jx, jy, jz = j[0], j[1], j[2]
    wx, wy, wz = w[0], w[1], w[2]
    w_new = np.empty(3)
    w_new[0] = wx + (m_x - (wy * jz * wz - wz * jy * wy)) / jx * dt
    w_new[1] = wy + (m_y - (wz * jx * wx - wx * jz * wz)) / jy * dt
    w_new[2] = wz + (m_z - (wx * jy * wy - wy * jx * wx)) / jz * dt
    v_new = np.empty(3)
    v_new[0] = vx + ax * dt
    v_new[1] = vy + ay * dt
    v_new[2] = vz + az * dt
    p_new = np.empty(3)
    for i in range(3):
        p_new[i] = p[i] + v_new[i] * dt
    r_new = r @ expm_so3(w_new[0] * dt, w_new[1] * dt, w_new[2] * dt)
    return r_new, v_new, p_new, w_new, acc


@njit(cache=True)
def expm_so3(x, y, z):
    """Rotation exp(w^) by Rodrigues' formula, I + a K + b K^2 written out (K = hat(w))."""
    theta2 = x * x + y * y + z * z
    out = np.empty((3, 3))
    if theta2 < 1e-18:
        out[0, 0], out[0, 1], out[0, 2] = 1.0, -z, y
        out[1, 0], out[1, 1], out[1, 2] = z, 1.0, -x
        out[2, 0], out[2, 1], out[2, 2] = -y, x, 1.0
        return out
    theta = math.sqrt(theta2)
    a = math.sin(theta) / theta
    b = (1.0 - math.cos(theta)) / theta2
    out[0, 0], out[0, 1], out[0, 2] = 1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z
    out[1, 0], out[1, 1], out[1, 2] = a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z
    out[2, 0], out[2, 1], out[2, 2] = -a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)
    return out


@njit(cache=True)
def simple_rotors(dt, throttle, w_old, ang, failed, brake, bias, slope, sag, rp):
    """Chapter-3 rotors: Table 3.3's throttle -> thrust curve at V_nom gives the commanded speed (scaled by
    the battery), a first-order motor lag, a brake torque knob, and each rotor's k_F bias and slope.
    ``rp``: thrust curve (low a, b, high a, b, split %), k_F, motor tau, hover speed, rotor inertia, spin
    signs. Returns new speeds, angles, thrusts."""
    lo_a, lo_b, hi_a, hi_b, split = rp[0], rp[1], rp[2], rp[3], rp[4]
    kfn, inv_tau, w_hover, inertia = rp[5], dt / rp[6], rp[7], rp[8]
    w_new = np.empty(4)
    ang_new = np.empty(4)
    thrust = np.empty(4)
    for i in range(4):
        x = min(100.0, max(0.0, throttle[i]))
        t_nom = (lo_a * x + lo_b) * x if x < split else (hi_a * x + hi_b) * x
        w_cmd = 0.0 if failed[i] else math.sqrt(t_nom / kfn) * sag
        w = w_old[i] + (w_cmd - w_old[i]) * inv_tau
        if brake[i] != 0.0:
            w -= brake[i] / inertia * dt
        if w < 0.0:
            w = 0.0
        w_new[i] = w
        ang_new[i] = ang[i] + rp[9 + i] * w * dt
        thrust[i] = kfn * (1.0 + bias[i] + slope[i] * (w / w_hover - 1.0)) * w * w
    return w_new, ang_new, thrust


#: Layout of the three-link propeller's parameter array (propeller.py's TomboPropeller owns it): motor
#: K_t, K_b, R, L, b_m; links a0 (eq. 4.27's constant part), d, m2 l1 l2, l1, l_d, kappa, k, b; the ESC's
#: current limit and the pack voltage it is measured at; (l1 + l_d)^3 (the wing's drag lever cubed), the
#: inertia of the propeller turning as one rigid body, the share of its thrust it still gives (0: broken).
PP_KT, PP_KB, PP_R, PP_L, PP_BM, PP_A0, PP_D, PP_MLL, PP_L1, PP_LD, PP_KAPPA, PP_K, PP_B = range(13)
PP_ILIM, PP_VBATT, PP_R3, PP_JR, PP_SCALE = range(13, 18)
PROP_PARAMS_LEN = 18
#: Layout of a propeller's state row: current, hub speed, hub angle (wrapped), unwrapped angle (what the
#: encoder counts), the propeller's own clock, both wings' angles (relative to the hub).
RY_I, RY_W, RY_TH, RY_ANGLE, RY_T, RY_TH2, RY_TH3 = range(7)
PROP_STATE_LEN = 7
TWO_PI = 2.0 * math.pi
#: Layout of a wing's contact row: active, t0, amplitude, zeta*omega0, omega_d, lever, crush force (inf: none).
C_ACTIVE, C_T0, C_AMP, C_ZW, C_WD, C_LEVER, C_CRUSH = range(7)
CONTACT_ROW_LEN = C_CRUSH + 1


@njit(cache=True)
def esc_voltage(pp, voltage, w):
    """The ESC's voltage for a demanded one at rotor speed w, held within its current limit from the pack
    (propeller.py's TomboPropeller.esc_voltage says why)."""
    emf = pp[PP_KB] * w
    budget = pp[PP_ILIM] * pp[PP_VBATT] * pp[PP_R]
    if (voltage - emf) * voltage <= budget:
        return voltage
    return 0.5 * (emf + math.sqrt(emf * emf + 4.0 * budget))


@njit(cache=True)
def drag_rigid(pp, w):
    """Both wings' air drag about the shaft at hub speed w, wings at rest relative to the hub."""
    return 2.0 * pp[PP_KAPPA] * w * abs(w) * pp[PP_R3]


@njit(cache=True)
def voltage_for_speed(pp, w):
    """The steady voltage that holds the rigid propeller at speed w."""
    return pp[PP_KB] * w + pp[PP_R] * (pp[PP_BM] * w + drag_rigid(pp, w)) / pp[PP_KT]


@njit(cache=True)
def free_rotor(pp, dt, voltage, y):
    """propeller.py's TomboPropeller.free_step (it says why), on a state row (RY_*) in place."""
    w = y[RY_W]
    voltage = esc_voltage(pp, voltage, w)
    # Linearise drag about w: torque(w') ~ drag(w) + 2 c |w| (w' - w); solve for w' implicitly.
    c = 2.0 * pp[PP_KAPPA] * pp[PP_R3]
    k_lin = pp[PP_BM] + pp[PP_KT] * pp[PP_KB] / pp[PP_R] + 2.0 * c * abs(w)
    drive = pp[PP_KT] * voltage / pp[PP_R] - drag_rigid(pp, w) + 2.0 * c * abs(w) * w
    j = pp[PP_JR]
    w_new = (j * w + dt * drive) / (j + dt * k_lin)
    inc = 0.5 * dt * (w + w_new)
    y[RY_ANGLE] += inc
    y[RY_TH] = (y[RY_TH] + inc) % TWO_PI
    y[RY_W] = w_new
    y[RY_I] = (voltage - pp[PP_KB] * w_new) / pp[PP_R]
    y[RY_T] += dt


@njit(cache=True)
def rotor_drive(dt, throttle, sag, v_batt, curve, k_f, pp4, esc_pp4, free, y4, v_motor):
    """Chapter-4.1 rotors, first half of a physics step (vehicle.py's Vehicle._step_bldc says why): each
    ESC's voltage for its throttle, and the free-running rotors (``free`` nonzero) stepped. ``curve``: the
    thrust curve's low a, b, high a, b and its split (percent). ``esc_pp4``: the rotors the ESCs were
    set up for (``pp4`` itself, unless the vehicle's rotors differ from the nominal ones)."""
    for n in range(4):
        x = min(100.0, max(0.0, throttle[n]))
        t_nom = (curve[0] * x + curve[1]) * x if x < curve[4] else (curve[2] * x + curve[3]) * x
        w_target = math.sqrt(t_nom / k_f)
        v_motor[n] = min(voltage_for_speed(esc_pp4[n], w_target) * sag, v_batt)
        if free[n] != 0.0:
            free_rotor(pp4[n], dt, v_motor[n], y4[n])


@njit(cache=True)
def rotor_loads(pp4, y4, bias, slope, k_f, w_hover, c_mf, spin, w_out, angle_out, thrust):
    """Second half: each rotor's speed and signed angle as the encoders see them, its thrust (a folded
    wing lifts less) and the motors' yaw reaction on the airframe, which is returned."""
    yaw = 0.0
    for n in range(4):
        pp = pp4[n]
        w = max(0.0, y4[n, RY_W])
        w_out[n] = w
        angle_out[n] = spin[n] * y4[n, RY_ANGLE]
        fold = 0.5 * (math.cos(y4[n, RY_TH2]) ** 2 + math.cos(y4[n, RY_TH3]) ** 2)
        k = k_f * (1.0 + bias[n] + slope[n] * (w / w_hover - 1.0))
        thrust[n] = k * w * w * (pp[PP_SCALE] * max(0.0, fold))
        beyond_drag = (pp[PP_KT] * y4[n, RY_I] - pp[PP_BM] * y4[n, RY_W]) - drag_rigid(pp, w)
        yaw += spin[n] * (c_mf * thrust[n] + beyond_drag)
    return yaw


@njit(cache=True)
def _pulse(c, t):
    """Eq. 4.8's Maxwell force pulse of one wing's contact at time t (>= 0; 0 once it has ended), capped at
    the obstacle's crush force."""
    if c[C_ACTIVE] == 0.0:
        return 0.0
    tau = t - c[C_T0]
    if tau < 0.0 or tau * c[C_WD] > math.pi:
        return 0.0
    return min(c[C_CRUSH], max(0.0, c[C_AMP] * math.exp(-c[C_ZW] * tau) * math.sin(c[C_WD] * tau)))


@njit(cache=True)
def _deriv_full(pp, y, voltage, f0, f1, s0, s1, out):
    """The three-link propeller's equations (propeller.py's module docstring), M's closed-form solve."""
    i, w1, th2, w2, th3, w3 = y[0], y[2], y[3], y[4], y[5], y[6]
    c2, s2 = math.cos(th2), math.sin(th2)
    c3, s3 = math.cos(th3), math.sin(th3)
    mll, d, l1, l_d, kappa = pp[PP_MLL], pp[PP_D], pp[PP_L1], pp[PP_LD], pp[PP_KAPPA]
    a = pp[PP_A0] + 2.0 * mll * (c2 + c3)
    b = d + mll * c2
    c = d + mll * c3
    v2 = l1 * w1 * c2 + l_d * (w1 + w2)  # drag on each wing at l_d from its joint
    v3 = l1 * w1 * c3 + l_d * (w1 + w3)
    fd2 = kappa * v2 * abs(v2)
    fd3 = kappa * v3 * abs(v3)
    q1 = (
        pp[PP_KT] * i
        - pp[PP_BM] * w1
        + mll * (s2 * (2.0 * w1 * w2 + w2 * w2) + s3 * (2.0 * w1 * w3 + w3 * w3))
        - fd2 * (l1 * c2 + l_d)
        - fd3 * (l1 * c3 + l_d)
        - f0 * (l1 * c2 + s0)
        - f1 * (l1 * c3 + s1)
    )
    q2 = -pp[PP_K] * th2 - pp[PP_B] * w2 - mll * s2 * w1 * w1 - fd2 * l_d - f0 * s0
    q3 = -pp[PP_K] * th3 - pp[PP_B] * w3 - mll * s3 * w1 * w1 - fd3 * l_d - f1 * s1
    acc1 = (q1 - (b * q2 + c * q3) / d) / (a - (b * b + c * c) / d)
    out[0] = (esc_voltage(pp, voltage, w1) - pp[PP_KB] * w1 - pp[PP_R] * i) / pp[PP_L]
    out[1] = w1
    out[2] = acc1
    out[3] = w2
    out[4] = (q2 - b * acc1) / d
    out[5] = w3
    out[6] = (q3 - c * acc1) / d


@njit(cache=True)
def full_rk4(pp, y0, h, voltage, t0, contacts):
    """One RK4 step of the full model (state i, th1, w1, th2, w2, th3, w3) with both wings' contact pulses;
    returns the new state and each wing's contact force at its end."""
    s0, s1 = contacts[0, C_LEVER], contacts[1, C_LEVER]
    k = np.empty((4, 7))
    y = np.empty(7)
    for stage in range(4):
        frac = 0.0 if stage == 0 else (1.0 if stage == 3 else 0.5)
        for n in range(7):
            y[n] = y0[n] if stage == 0 else y0[n] + frac * h * k[stage - 1, n]
        t = t0 + frac * h
        _deriv_full(pp, y, voltage, _pulse(contacts[0], t), _pulse(contacts[1], t), s0, s1, k[stage])
    out = np.empty(7)
    for n in range(7):
        out[n] = y0[n] + h / 6.0 * (k[0, n] + 2.0 * k[1, n] + 2.0 * k[2, n] + k[3, n])
    t_end = t0 + h
    return out, _pulse(contacts[0], t_end), _pulse(contacts[1], t_end)
