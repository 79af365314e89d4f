"""Collision reactions of seed section 4.3: where to go after a propeller is struck. Pure functions.

Frames are the seed's: world ENU, body x forward; ``yaw`` is the body x axis's ENU heading (0 = east,
the seed's "body-fixed frame aligned with the global frame"); ``heading`` is the ENU direction of
flight (pi/2 = +y, the seed's trajectory experiments).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from groundstation.frames import PROPELLERS, propeller_direction_enu, rotate_z, wrap_pi
from groundstation.params import ARM_LENGTH_M

#: Section 4.3.1.1: recovery offsets per propeller in the body frame (d = 1), before rotation by yaw.
HOVER_OFFSETS = {1: (-1.0, 1.0), 2: (1.0, -1.0), 3: (-1.0, -1.0), 4: (1.0, 1.0)}


def _check_propeller(propeller: int) -> None:
    if propeller not in (1, 2, 3, 4):
        raise ValueError(f"propeller must be 1..4 (PX4 quad-X), got {propeller!r}")


def hover_reaction(x_c: Sequence[float] | np.ndarray, propeller: int, d: float = 0.5, yaw: float = 0.0) -> np.ndarray:
    """Section 4.3.1.1: the recovery position x_r = x_c + offset(propeller) * d, rotated by the vehicle yaw.

    Propeller 1 +[-d, d, 0], 2 +[d, -d, 0], 3 +[-d, -d, 0], 4 +[d, d, 0] (ENU, metres): a step of d along
    each body axis away from the struck propeller's side.
    """
    _check_propeller(propeller)
    ox, oy = HOVER_OFFSETS[propeller]
    return np.asarray(x_c, dtype=float) + rotate_z((ox * d, oy * d, 0.0), yaw)


#: Sides an obstacle can be on, relative to the direction of flight.
AHEAD, RIGHT, BEHIND, LEFT = "ahead", "right", "behind", "left"


def obstacle_side(propeller: int, heading: float = math.pi / 2, yaw: float = 0.0) -> str:
    """Which side of the flight path the obstacle is on, from where the struck propeller sits.

    Eqs. 4.42-4.47 read, for flight along +y with body yaw 0: propeller 2 (rear-left in PX4 numbering,
    here the side facing +y) -> obstacle ahead; 3 -> on the right (+x); 4 -> on the left (-x); 1 -> behind,
    nothing to avoid. That is the struck propeller's bearing from the flight direction, turned 45 degrees
    clockwise, rounded to the nearest quarter. The same rule gives the side for any heading and yaw.
    """
    _check_propeller(propeller)
    v = propeller_direction_enu(propeller, yaw)
    bearing = wrap_pi(math.atan2(v[1], v[0]) - heading - math.pi / 4)  # 0 = ahead, -pi/2 = right
    quarter = round(bearing / (math.pi / 2)) % 4
    return {0: AHEAD, 1: LEFT, 2: BEHIND, 3: RIGHT}[quarter]


def _axes(heading: float) -> tuple[np.ndarray, np.ndarray]:
    along = np.array([math.cos(heading), math.sin(heading), 0.0])
    right = np.array([math.sin(heading), -math.cos(heading), 0.0])
    return along, right


def obstacle_estimate(
    x_c: Sequence[float] | np.ndarray,
    propeller: int,
    l_a: float = ARM_LENGTH_M,
    heading: float = math.pi / 2,
    yaw: float = 0.0,
) -> np.ndarray | None:
    """Eqs. 4.42, 4.44, 4.46: x_co = x_c + l_a towards the obstacle's side; None when it is behind."""
    side = obstacle_side(propeller, heading, yaw)
    along, right = _axes(heading)
    x = np.asarray(x_c, dtype=float)
    return {AHEAD: x + l_a * along, RIGHT: x + l_a * right, LEFT: x - l_a * right, BEHIND: None}[side]


def trajectory_reaction(
    x_c: Sequence[float] | np.ndarray,
    propeller: int,
    d: float,
    l_a: float,
    heading: float = math.pi / 2,
    yaw: float = 0.0,
) -> list[np.ndarray]:
    """Section 4.3.2.1: detour waypoints around the estimated obstacle, then the planned path continues.

    With the defaults (flight along ENU +y, yaw 0) these are exactly eqs. 4.43, 4.45 and 4.47:
    propeller 2: x_c + [0, -d, 0], x_c + [d, l_a, 0], x_c + [0, d + l_a, 0];
    propeller 3: x_c + [-d, 0, 0], x_c + [0, d, 0];
    propeller 4: x_c + [d, 0, 0], x_c + [0, d, 0];
    propeller 1: [] (struck at the rear: keep flying).
    """
    side = obstacle_side(propeller, heading, yaw)
    along, right = _axes(heading)
    x = np.asarray(x_c, dtype=float)
    if side == BEHIND:
        return []
    if side == AHEAD:
        return [x - d * along, x + d * right + l_a * along, x + (d + l_a) * along]
    away = -right if side == RIGHT else right
    return [x + d * away, x + d * along]


def propeller_name(propeller: int) -> str:
    _check_propeller(propeller)
    return PROPELLERS[propeller - 1].name
