"""Frames: the body/world rotations a view draws with."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st


@given(
    st.floats(-1.2, 1.2, allow_nan=False), st.floats(-1.2, 1.2, allow_nan=False), st.floats(-3.1, 3.1, allow_nan=False)
)
def test_body_flu_to_enu_is_the_same_attitude_as_frd_to_ned(roll: float, pitch: float, yaw_enu: float) -> None:
    from groundstation.core.frames import body_flu_to_enu, enu_to_ned, rot_from_euler, yaw_enu_to_ned

    r_enu = body_flu_to_enu(roll, pitch, yaw_enu)
    r_ned = rot_from_euler(roll, pitch, yaw_enu_to_ned(yaw_enu))
    forward_left_up = np.array([1.0, 2.0, 3.0])
    frd = forward_left_up * np.array([1.0, -1.0, -1.0])
    np.testing.assert_allclose(enu_to_ned(r_enu @ forward_left_up), r_ned @ frd, atol=1e-9)
    np.testing.assert_allclose(r_enu @ r_enu.T, np.eye(3), atol=1e-9)


def test_level_body_facing_north_has_its_nose_on_enu_y() -> None:
    from groundstation.core.frames import body_flu_to_enu

    np.testing.assert_allclose(body_flu_to_enu(0.0, 0.0, math.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
