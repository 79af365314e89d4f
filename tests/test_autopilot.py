"""The autopilot bridge against the PX4 emulator over UDP: what ``connect`` guarantees before anyone decides."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from emulators.physics.flight import Flight, Setpoint
from emulators.px4 import PX4Emulator
from groundstation.config import Config
from groundstation.core.errors import LinkTimeoutError
from groundstation.core.mission import Hover, Land, Takeoff
from groundstation.core.reactions import ReactionPlanner
from groundstation.flight import FlightService
from groundstation.io.autopilot import AutopilotBridge
from groundstation.io.store import Store
from groundstation.lab.net import free_udp_port


def _hovering_at_1_m() -> Flight:
    """A vehicle that is already flying, as a service restarted after a kill -9 finds it (PX4 in Hold)."""
    f = Flight()
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(4.0)
    return f


async def test_a_service_restarted_in_flight_sees_the_vehicle_airborne_and_skips_the_takeoff(tmp_path: Path) -> None:
    """The first thing a mission does is decide whether to take off, from the state ``connect`` leaves:
    the position and landed state must be there, not the defaults (the origin, landed state unknown)."""
    port = free_udp_port()
    emu = PX4Emulator(target_port=port, flight=_hovering_at_1_m()).start()
    bridge = AutopilotBridge(f"udpin://0.0.0.0:{port}")
    store = Store(tmp_path / "gs.sqlite")
    try:
        await bridge.connect(timeout_s=20.0)
        tel = bridge.telemetry
        assert tel.updated_s > 0.0 and tel.landed == "IN_AIR", tel
        assert tel.position_enu[2] == pytest.approx(1.0, abs=0.1)
        hil = FlightService(
            Config(serial="socket://127.0.0.1:9"), bridge, ReactionPlanner(), store, [Takeoff(1.0), Hover(5.0), Land()]
        )
        out = hil.sequencer.start(hil.view())
        assert out.notices and out.notices[0].startswith("already airborne at"), out
        assert not [c for c in out.commands if c.name == "arm"], out.commands
    finally:
        await bridge.close()
        emu.stop()
        store.close()


async def test_an_autopilot_that_sends_no_position_is_a_clear_error() -> None:
    """Healthy but silent about its position (a MAVLink instance in a mode that drops it): connect says
    what is missing and where to look, instead of flying on a position it never had."""
    port = free_udp_port()
    emu = PX4Emulator(target_port=port)
    emu.core.streams[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED].hz = 0.0  # what PX4's SET_MESSAGE_INTERVAL -1 does
    emu.start()
    bridge = AutopilotBridge(f"udpin://0.0.0.0:{port}")
    try:
        with pytest.raises(LinkTimeoutError, match="no position"):
            await bridge.connect(timeout_s=3.0)
    finally:
        await bridge.close()
        emu.stop()
