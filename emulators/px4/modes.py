"""PX4's flight modes as its HEARTBEAT's custom mode carries them (main and sub mode), by MAVSDK's names."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")


# PX4 custom mode: main mode in bits 16-23, sub mode in bits 24-31 (px4_custom_mode.h).
MAIN_ALTCTL = 2


MAIN_POSCTL = 3


MAIN_AUTO = 4


MAIN_OFFBOARD = 6


SUB_AUTO_READY = 1


SUB_AUTO_TAKEOFF = 2


SUB_AUTO_LOITER = 3


SUB_AUTO_RTL = 5


SUB_AUTO_LAND = 6


MODES: dict[str, tuple[int, int]] = {
    "ALTCTL": (MAIN_ALTCTL, 0),
    "POSCTL": (MAIN_POSCTL, 0),
    "HOLD": (MAIN_AUTO, SUB_AUTO_LOITER),
    "TAKEOFF": (MAIN_AUTO, SUB_AUTO_TAKEOFF),
    "LAND": (MAIN_AUTO, SUB_AUTO_LAND),
    "RTL": (MAIN_AUTO, SUB_AUTO_RTL),
    "OFFBOARD": (MAIN_OFFBOARD, 0),
}


MODE_BY_CUSTOM = {v: k for k, v in MODES.items()}


def custom_mode(name: str) -> int:
    main, sub = MODES[name]
    return (main << 16) | (sub << 24)


def mode_from_custom(main: int, sub: int) -> str | None:
    if main == MAIN_AUTO and sub == SUB_AUTO_READY:
        return "HOLD"
    return MODE_BY_CUSTOM.get((main, sub)) or MODE_BY_CUSTOM.get((main, 0))
