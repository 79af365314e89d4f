"""Emulated ESP32 encoder board: the firmware's behaviour on a pty or a TCP port.

Pure part (``board.BoardSim``): rotor angles come from a source (``profiles``: an rpm profile; ``angles``: the
flight emulator's rotors), are quantised like an AMT10E3 in x4 decoding at the configured PPR, sampled on the
board's own clock, accumulated into int32 counts that wrap, and framed exactly like ``firmware_esp32/core`` (the
same ``groundstation.core.protocol`` codec, held to the C core by the shared vectors). Station commands (set
rate, set PPR, ping, hello) are answered as the firmware's ``tombo_board_handle_command`` does.

I/O part (``ports``: a pty or a TCP server; ``server``: the frames paced onto one in real time, or clocked by
the physics) with fault injection: dropped frames, corrupted bytes, stalls and disconnects."""

from __future__ import annotations

from emulators.encoder_board.angles import TWO_PI, AngleSource, FlightAngles, RotorTrace, quantise
from emulators.encoder_board.board import MAX_RATE_AT_921600_BAUD, BoardSim, BoardStats, EncoderImperfections, FaultPlan
from emulators.encoder_board.ports import Port, PtyPort, TcpPort
from emulators.encoder_board.profiles import (
    PROFILES,
    SEED_TOMBO_DROP,
    ProfileAngles,
    RpmProfile,
    ScriptedImpact,
    make_profile,
    profile_arming,
    profile_collision,
    profile_hover,
    profile_seed_hover,
)
from emulators.encoder_board.server import EncoderBoardServer, PhysicsClockedBoard

__all__ = [
    "MAX_RATE_AT_921600_BAUD",
    "PROFILES",
    "SEED_TOMBO_DROP",
    "TWO_PI",
    "AngleSource",
    "BoardSim",
    "BoardStats",
    "EncoderBoardServer",
    "EncoderImperfections",
    "FaultPlan",
    "FlightAngles",
    "PhysicsClockedBoard",
    "Port",
    "ProfileAngles",
    "PtyPort",
    "RotorTrace",
    "RpmProfile",
    "ScriptedImpact",
    "TcpPort",
    "make_profile",
    "profile_arming",
    "profile_collision",
    "profile_hover",
    "profile_seed_hover",
    "quantise",
]
