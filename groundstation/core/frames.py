"""Frames and geometry: the only place that converts between ENU and NED, body and world.

Conventions. World: the seed's chapter 4 (and ROS) uses ENU; PX4, MAVSDK and
the emulator's physics use NED. Body: FRD (x forward, y right, z down) with
PX4, FLU (x forward, y left, z up) with ROS. Yaw in NED is measured from north
towards east; yaw in ENU from east towards north; ``yaw_enu = pi/2 - yaw_ned``.

Propellers: PX4 quad-X numbering, one table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# ENU <-> NED swaps the first two axes and flips the third; it is its own inverse.
#: Section 4.2.1: arm length of the encoder-equipped S5 quadrotor, l_a in eqs. 4.42-4.47.
ARM_LENGTH_M = 0.233

_SWAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def enu_to_ned(v: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    return np.asarray(v, dtype=float) @ _SWAP.T


def ned_to_enu(v: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    return np.asarray(v, dtype=float) @ _SWAP.T


def yaw_ned_to_enu(yaw_ned: float) -> float:
    return wrap_pi(math.pi / 2.0 - yaw_ned)


def yaw_enu_to_ned(yaw_enu: float) -> float:
    return wrap_pi(math.pi / 2.0 - yaw_enu)


def wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Propeller:
    number: int  # PX4 motor number 1..4
    name: str
    #: unit direction of the arm in body FRD (x forward, y right)
    x_sign: float
    y_sign: float
    #: +1 counter-clockwise seen from above, -1 clockwise (eq. 3.8: 1, 2 CCW; 3, 4 CW)
    spin: float


PROPELLERS: tuple[Propeller, ...] = (
    Propeller(1, "front-right", +1.0, +1.0, +1.0),
    Propeller(2, "rear-left", -1.0, -1.0, +1.0),
    Propeller(3, "front-left", +1.0, -1.0, -1.0),
    Propeller(4, "rear-right", -1.0, +1.0, -1.0),
)
SPIN = np.array([p.spin for p in PROPELLERS])


def prop_angle_to_body(angle_rad: float, spin: float) -> float:
    """An angle in a rotor's plane measured in its own spin sense (as its encoder counts, wing 0 at 0 at
    the index pulse) as a body FRD angle atan2(y, x), and back (the map is its own inverse): a rotor
    turning counter-clockwise seen from above turns from x towards -y."""
    return -spin * angle_rad


def rotor_positions_frd(l_m: float, d_m: float) -> np.ndarray:
    """(4, 3) rotor hub positions in body FRD for lateral spacing l and longitudinal spacing d (eq. 3.8)."""
    return np.array([[p.x_sign * d_m / 2.0, p.y_sign * l_m / 2.0, 0.0] for p in PROPELLERS])


def mixer_matrix(l_m: float, d_m: float, c_mf: float) -> np.ndarray:
    """Eq. 3.8: [T, M1, M2, M3] = A f, body FRD, T along -b3."""
    pos = rotor_positions_frd(l_m, d_m)
    return np.vstack([np.ones(4), -pos[:, 1], pos[:, 0], c_mf * SPIN])


# --- rotations ----------------------------------------------------------------------


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product; ten times faster than np.cross on single vectors (the physics hot path)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


def hat(v: np.ndarray) -> np.ndarray:
    """Eq. 3.7."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def rot_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body FRD -> world NED, ZYX (yaw, pitch, roll) as PX4."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def euler_from_rot(r: np.ndarray) -> tuple[float, float, float]:
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return roll, pitch, yaw


def quat_from_rot(r: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z), the MAVLink ATTITUDE_QUATERNION order."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        return (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    if r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2.0
        return ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    if r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2.0
        return ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2.0
    return ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)


def rot_from_quat(q: tuple[float, float, float, float] | list[float] | np.ndarray) -> np.ndarray:
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def propeller_direction_enu(propeller: int, yaw_enu: float = 0.0) -> np.ndarray:
    """Unit direction (ENU, horizontal) from the body centre towards propeller 1..4, for a vehicle whose
    body x axis points along ENU yaw (0 = east). Body FLU: front-right is (+x, -y)."""
    p = PROPELLERS[propeller - 1]
    return body_direction_enu(math.atan2(p.y_sign, p.x_sign), yaw_enu)


def body_direction_enu(angle_frd_rad: float, yaw_enu: float = 0.0) -> np.ndarray:
    """Unit direction (ENU, horizontal) of a body FRD angle atan2(y, x) (0 forward, +pi/2 right), for a
    vehicle whose body x axis points along ENU yaw: right in FRD is clockwise seen from above."""
    heading = yaw_enu - angle_frd_rad
    return np.array([math.cos(heading), math.sin(heading), 0.0])


def rotate_z(v: np.ndarray | list[float] | tuple[float, ...], angle: float) -> np.ndarray:
    """Rotate a 3-vector about the vertical axis (ENU: counter-clockwise seen from above)."""
    c, s = math.cos(angle), math.sin(angle)
    x, y, z = (float(a) for a in v)
    return np.array([c * x - s * y, s * x + c * y, z])


_FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])


def body_flu_to_enu(roll: float, pitch: float, yaw_enu: float) -> np.ndarray:
    """Rotation body FLU -> world ENU from PX4's roll and pitch (FRD/NED) and an ENU yaw: what a ROS or
    Rerun view draws. The same attitude as ``rot_from_euler`` in the other pair of frames."""
    r_ned_frd = rot_from_euler(roll, pitch, yaw_enu_to_ned(yaw_enu))
    return _SWAP @ r_ned_frd @ _FRD_TO_FLU
