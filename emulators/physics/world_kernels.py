"""Compiled world queries of the emulated drone: a hanging bar's swing, whether it can reach the vehicle,
where it crosses each rotor disc, its contact with the airframe.

Compiled for the reason ``kernels`` gives (the per-bar Python was most of a step with obstacles), with the
same ``cache=True`` and ``NUMBA_DISABLE_JIT=1`` behaviour; the equations are the ones world.py documents.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Layout of a rotor's row in the world's disc query (bar_contacts): crossed (the bar's number) or not (0),
#: the crossing point in the rotor's plane relative to its hub (body x, y), the distance along the bar from its pivot.
D_HIT, D_X, D_Y, D_ALONG = range(4)
#: Layout of an airframe element's row in the hull query: touching (1.0) or not, the force on the bar
#: (NED), the distance along the bar where it acts.
H_ON, H_FX, H_FY, H_FZ, H_ALONG = range(5)


@njit(cache=True)
def pendulum_step(swing, rate, neg_g_over_l, damping, drag, dt):
    """A free-hanging bar's swing about the north and east axes (world.py's Bar.step), in place; ``drag``
    the air's quadratic drag on the swing (1/rad), along the swing's own direction."""
    speed = math.sqrt(rate[0] * rate[0] + rate[1] * rate[1])
    for k in range(2):
        acc = neg_g_over_l * math.sin(swing[k]) - damping * rate[k] - drag * speed * rate[k]
        rate[k] = rate[k] + acc * dt
        swing[k] = swing[k] + rate[k] * dt


@njit(cache=True)
def bar_end(pivot, swing, length, end):
    """The free end of a bar hanging from ``pivot`` swung by (about north, about east), into ``end``."""
    sx, cx, sy, cy = math.sin(swing[0]), math.cos(swing[0]), math.sin(swing[1]), math.cos(swing[1])
    n = math.sqrt(sy * sy + sx * sx * cy * cy + cx * cx * cy * cy)
    end[0] = pivot[0] + length * (sy / n)
    end[1] = pivot[1] + length * (-sx * cy / n)
    end[2] = pivot[2] + length * (cx * cy / n)


@njit(cache=True)
def bar_near(pivot, swing, length, bar_radius, p, reach, end):
    """Writes the bar's free end into ``end`` and says whether the bar could be within ``reach`` of p (the
    cheap check that runs every physics step for every bar)."""
    bar_end(pivot, swing, length, end)
    if not min(pivot[2], end[2]) - reach <= p[2] <= max(pivot[2], end[2]) + reach:
        return False
    dz = end[2] - pivot[2]
    u = 0.0 if abs(dz) < 1e-9 else min(1.0, max(0.0, (p[2] - pivot[2]) / dz))
    qx = pivot[0] + u * (end[0] - pivot[0])
    qy = pivot[1] + u * (end[1] - pivot[1])
    return math.hypot(qx - p[0], qy - p[1]) < reach + bar_radius


@njit(cache=True)
def closest_segment_points(p1, q1, p2, q2):
    """Parameters (s, t) in [0, 1] of the closest points of segments p1-q1 and p2-q2 (Ericson, 5.1.9)."""
    a = e = f = c = b = 0.0
    for k in range(3):
        d1, d2, r = q1[k] - p1[k], q2[k] - p2[k], p1[k] - p2[k]
        a += d1 * d1
        e += d2 * d2
        f += d2 * r
        c += d1 * r
        b += d1 * d2
    if a <= 1e-12 and e <= 1e-12:
        return 0.0, 0.0
    if a <= 1e-12:
        return 0.0, min(1.0, max(0.0, f / e))
    if e <= 1e-12:
        return min(1.0, max(0.0, -c / a)), 0.0
    denom = a * e - b * b
    s = min(1.0, max(0.0, (b * f - c * e) / denom)) if denom > 1e-12 else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t, s = 0.0, min(1.0, max(0.0, -c / a))
    elif t > 1.0:
        t, s = 1.0, min(1.0, max(0.0, (b - c) / a))
    return s, t


@njit(cache=True)
def bar_contacts(
    pivot, end, length, bar_radius, p, r, v, rotor_pos, disc_max_m, hull, force, torque_ned, disc, rows, mark
):
    """One bar against the vehicle (world.py's World.contacts says what and why). ``disc`` (4 x 4, D_*):
    each rotor whose disc the bar crosses within ``disc_max_m`` of the hub and that no earlier bar crossed,
    marked with ``mark`` (the bar's number from 1).
    ``rows`` (5 x 5, H_*): the centre plate's and the four arms' contact with the bar; their force and
    moment (NED, about p) are added to ``force`` and ``torque_ned``. hull: stiffness, damping, centre
    plate radius, arm radius."""
    hubs = np.empty((4, 3))
    for i in range(4):
        for k in range(3):
            hubs[i, k] = p[k] + r[k, 0] * rotor_pos[i, 0] + r[k, 1] * rotor_pos[i, 1] + r[k, 2] * rotor_pos[i, 2]
    for i in range(4):
        if disc[i, D_HIT] != 0.0:
            continue
        ab = np.empty(3)  # the bar's ends relative to the hub, body frame
        bb = np.empty(3)
        h0, h1, h2 = hubs[i, 0], hubs[i, 1], hubs[i, 2]
        for k in range(3):
            ab[k] = r[0, k] * (pivot[0] - h0) + r[1, k] * (pivot[1] - h1) + r[2, k] * (pivot[2] - h2)
            bb[k] = r[0, k] * (end[0] - h0) + r[1, k] * (end[1] - h1) + r[2, k] * (end[2] - h2)
        za, zb = ab[2], bb[2]
        if za * zb > 0.0 or za == zb:
            continue  # the bar does not cross the disc plane
        u = za / (za - zb)
        x = ab[0] + u * (bb[0] - ab[0])
        y = ab[1] + u * (bb[1] - ab[1])
        radius = math.hypot(x, y)
        if radius > disc_max_m + bar_radius or radius < 0.03:
            continue
        disc[i, D_HIT], disc[i, D_X], disc[i, D_Y], disc[i, D_ALONG] = mark, x, y, u * length
    stiffness, damping, centre_radius, arm_radius = hull[0], hull[1], hull[2], hull[3]
    for el in range(5):
        rows[el, H_ON] = 0.0
        e1 = p if el == 0 else hubs[el - 1]
        s_bar, s_el = closest_segment_points(pivot, end, p, e1)
        gap = np.empty(3)
        q_el = np.empty(3)
        dist2 = 0.0
        for k in range(3):
            q_bar = pivot[k] + s_bar * (end[k] - pivot[k])
            q_el[k] = p[k] + s_el * (e1[k] - p[k])
            gap[k] = q_el[k] - q_bar
            dist2 += gap[k] * gap[k]
        dist = math.sqrt(dist2)
        depth = bar_radius + (centre_radius if el == 0 else arm_radius) - dist
        if depth <= 0.0 or dist < 1e-9:
            continue
        closing = -(v[0] * gap[0] + v[1] * gap[1] + v[2] * gap[2]) / dist  # towards the bar along its normal
        f_n = stiffness * depth + damping * closing
        if f_n <= 0.0:
            continue
        f = np.empty(3)
        for k in range(3):
            f[k] = f_n * (gap[k] / dist)
            force[k] += f[k]
        lx, ly, lz = q_el[0] - p[0], q_el[1] - p[1], q_el[2] - p[2]
        torque_ned[0] += ly * f[2] - lz * f[1]
        torque_ned[1] += lz * f[0] - lx * f[2]
        torque_ned[2] += lx * f[1] - ly * f[0]
        rows[el, H_ON], rows[el, H_FX], rows[el, H_FY], rows[el, H_FZ] = 1.0, -f[0], -f[1], -f[2]
        rows[el, H_ALONG] = s_bar * length
