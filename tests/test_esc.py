"""ESC output protocols: PX4's values as throttle and back, which protocol a vehicle's parameters set,
and the bridge reading a PWM vehicle's motor outputs through the emulated PX4 over UDP."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from emulators.physics.flight import Flight, Setpoint
from emulators.px4 import PX4Emulator
from groundstation.core.esc import DSHOT, PWM, EscOutputs, choose
from groundstation.io.autopilot import AutopilotBridge
from groundstation.lab.net import free_udp_port


@given(st.lists(st.floats(0.0, 100.0), min_size=4, max_size=4), st.sampled_from([DSHOT, PWM]))
def test_a_throttle_survives_the_wire_to_one_output_step(throttle: list[float], esc: EscOutputs) -> None:
    back = esc.to_pct(esc.from_pct(throttle))
    step = 100.0 / (esc.maximum - esc.minimum)
    assert all(abs(b - t) <= step / 2 + 1e-9 or (t < step and b == 0.0) for b, t in zip(back, throttle, strict=True))


def test_a_stopped_motor_reads_zero_in_either_protocol() -> None:
    assert DSHOT.to_pct(DSHOT.from_pct([50.0] * 4, armed=False)) == [0.0] * 4
    assert PWM.from_pct([50.0] * 4, armed=False) == [900] * 4 and PWM.to_pct([900, 950, 1000, 2100]) == [
        0.0,
        0.0,
        0.0,
        100.0,
    ]
    assert PWM.to_pct([1500])[0] == pytest.approx(50.0) and DSHOT.to_pct([1000])[0] == pytest.approx(50.0)


def test_the_vehicle_parameters_choose_the_protocol_and_its_range() -> None:
    assert choose("auto", {"DSHOT_CONFIG": 600})[0] == DSHOT
    pwm, why = choose("auto", {"DSHOT_CONFIG": 0, "PWM_MAIN_MIN1": 1100, "PWM_MAIN_MAX1": 1940, "PWM_MAIN_DIS1": -1})
    assert (pwm.protocol, pwm.minimum, pwm.maximum, pwm.disarmed) == ("pwm", 1100.0, 1940.0, 900.0)
    assert "DSHOT_CONFIG 0" in why
    unread, why = choose("auto", {"DSHOT_CONFIG": None})
    assert unread == DSHOT and "--esc-protocol pwm" in why
    assert choose("pwm", {})[0] == PWM and choose("dshot", {"DSHOT_CONFIG": 0})[0] == DSHOT
    with pytest.raises(ValueError, match="auto, dshot, pwm"):
        choose("oneshot", {})


@pytest.mark.parametrize("dshot_config", [0, 600])
async def test_the_bridge_reads_a_hovering_vehicles_motor_outputs_as_throttle_in_either_protocol(
    dshot_config: int,
) -> None:
    f = Flight()
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(4.0)
    hover_pct = [float(x) for x in f.throttle]
    port = free_udp_port()
    emu = PX4Emulator(target_port=port, flight=f)
    emu.core.params["DSHOT_CONFIG"].value = dshot_config
    emu.start()
    bridge = AutopilotBridge(f"udpin://0.0.0.0:{port}")
    seen: list[list[float]] = []
    try:
        await bridge.connect(timeout_s=20.0)
        outputs = await bridge.read_esc_outputs("auto")
        assert outputs.protocol == ("pwm" if dshot_config == 0 else "dshot"), bridge.esc_outputs_reason
        bridge.on_motor_commands = lambda _t, pct: seen.append(pct)
        for _ in range(100):
            if len(seen) >= 20:
                break
            await asyncio.sleep(0.05)
    finally:
        await bridge.close()
        emu.stop()
    assert len(seen) >= 20
    # Hovering: each motor near where it hovered before the link came up (read as DShot, a PWM
    # vehicle's 1400 us would be 70 % and a stopped one's 900 us 45 %).
    mean = np.mean(seen[-10:], axis=0)
    assert np.allclose(mean, hover_pct, atol=8.0), (mean, hover_pct)
