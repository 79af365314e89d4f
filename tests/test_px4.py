"""The PX4 emulator over real UDP: MAVSDK drives it unmodified; PX4's protocol rules hold."""

from __future__ import annotations

import asyncio
import json
import math
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from emulators.px4 import PX4Emulator
from groundstation.lab.net import free_udp_port
from tests.mavclient import MavClient, mavlink


@pytest.fixture
def emulator():  # type: ignore[no-untyped-def]
    port = free_udp_port()
    client = MavClient(port)
    emu = PX4Emulator(target_port=port, speed=2.0).start()
    client.wait("HEARTBEAT")
    yield emu, client
    emu.stop()
    client.close()


def test_heartbeat_looks_like_px4(emulator) -> None:  # type: ignore[no-untyped-def]
    _, c = emulator
    hb = c.wait("HEARTBEAT")
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    sys_status = c.wait("SYS_STATUS")
    prearm = 1 << 28
    for bits in (sys_status.onboard_control_sensors_present, sys_status.onboard_control_sensors_health):
        assert (
            bits & prearm and bits & mavlink.MAV_SYS_STATUS_SENSOR_GPS and bits & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
        )
    assert c.wait("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_position_and_attitude_stream_at_30_hz_or_more(emulator) -> None:  # type: ignore[no-untyped-def]
    emu, c = emulator
    counts = {"LOCAL_POSITION_NED": 0, "ATTITUDE": 0}
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        for m in c.recv(0.2):
            if m.get_type() in counts:
                counts[m.get_type()] += 1
    elapsed_sim = 2.0 * emu.speed
    assert all(n / elapsed_sim >= 30 for n in counts.values()), counts


def test_parameter_list_starts_with_hash_check_then_alphabetical_and_ints_are_bit_packed(emulator) -> None:  # type: ignore[no-untyped-def]
    _, c = emulator
    c.send(c.mav.param_request_list_encode(1, 1))
    values = []
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        values += [m for m in c.recv(0.2) if m.get_type() == "PARAM_VALUE"]
        if values and len(values) > values[0].param_count:
            break
    assert values[0].param_id == "_HASH_CHECK" and values[0].param_index == 65535
    names = [v.param_id for v in values[1:]]
    assert names == sorted(names) and "COM_OF_LOSS_T" in names and "MIS_TAKEOFF_ALT" in names
    assert [v.param_index for v in values[1:]] == list(range(len(names)))
    sysid = next(v for v in values if v.param_id == "MAV_SYS_ID")
    assert sysid.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
    c.send(c.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 3.0, mavlink.MAV_PARAM_TYPE_REAL32))
    echoed = c.wait("PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert echoed.param_value == pytest.approx(3.0)


def test_commands_are_acknowledged_and_nan_parameters_are_tolerated(emulator) -> None:  # type: ignore[no-untyped-def]
    _, c = emulator
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, math.nan) == mavlink.MAV_RESULT_DENIED  # not armed
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, math.nan) == mavlink.MAV_RESULT_ACCEPTED
    assert c.mode()[2] is True
    assert c.command(31337) == mavlink.MAV_RESULT_UNSUPPORTED
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    assert c.wait("AUTOPILOT_VERSION").capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    # SET_MESSAGE_INTERVAL: -1 disables a stream, 0 restores the default.
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ALTITUDE, -1) == 0
    time.sleep(0.3)
    c.last.pop("ALTITUDE", None)
    c.recv(1.0)
    c.recv(1.0)
    assert "ALTITUDE" not in c.last
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ALTITUDE, 0) == 0
    c.wait("ALTITUDE", 3.0)


def _offboard_mode(c: MavClient) -> int:
    return c.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)


def test_offboard_needs_a_setpoint_stream_and_falls_back_to_hold_when_it_stops(emulator) -> None:  # type: ignore[no-untyped-def]
    emu, c = emulator
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == 0
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 1.5) == 0
    c.wait("HEARTBEAT", 15.0, lambda m: (m.custom_mode >> 24) & 0xFF == 3)  # Hold after takeoff
    assert _offboard_mode(c) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # no setpoints yet

    def setpoint() -> None:
        c.send(
            c.mav.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 1.0, 0.0, -1.5, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )

    for _ in range(10):
        setpoint()
        time.sleep(0.05)
    assert _offboard_mode(c) == mavlink.MAV_RESULT_ACCEPTED
    assert c.mode()[0] == 6
    for _ in range(40):
        setpoint()
        time.sleep(0.05)
    # Stop streaming: after COM_OF_LOSS_T (1 s emulated) PX4 leaves offboard for Hold.
    hold = c.wait("HEARTBEAT", 5.0, lambda m: (m.custom_mode >> 16) & 0xFF == 4 and (m.custom_mode >> 24) & 0xFF == 3)
    assert hold is not None
    assert "offboard lost" in emu.core.events
    lost_after = emu.core.offboard_lost_t_s - emu.core.offboard.t_s  # type: ignore[operator]
    assert 1.0 <= lost_after <= 1.0 + 3 * emu.core.flight.ts
    assert emu.core.flight.state.p[0] == pytest.approx(1.0, abs=0.25)  # it had flown towards the setpoint


def test_a_vehicle_landed_in_land_mode_stays_down_and_disarms_after_com_disarm_land() -> None:
    """Lock-step (no socket): take off, fly off, return, land. Once it touches down in Land mode the vehicle stays on
    the ground (it used to hop every 30 ms, so the REST test's disarm was refused and PX4 never disarmed it)."""
    from emulators.physics.flight import Flight, Setpoint
    from emulators.px4 import PX4Core

    core = PX4Core(Flight())
    core.flight.arm()
    core.set_mode("TAKEOFF")
    core._takeoff_alt = 1.6
    core.flight.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.6]))
    for _ in range(2000):
        core.step()
    core.flight.setpoint = Setpoint(p=np.array([-0.5, 0.8, -1.4]))
    for _ in range(2000):
        core.step()
    core._start_rtl()
    touched = None
    contact_changes = 0
    was = False
    while core.armed and core.t_s < 60.0:
        core.step()
        s = core.flight.state
        if s.in_contact != was:
            contact_changes += 1
            was = s.in_contact
        if s.in_contact and touched is None:
            touched = core.t_s
    assert touched is not None and not core.armed and "auto-disarmed" in core.events
    assert contact_changes == 1  # down once, and stayed down
    assert core.t_s - touched == pytest.approx(core.params["COM_DISARM_LAND"].value, abs=0.01)


def _stream_period_s(c: MavClient, kind: str, n: int = 12) -> float:
    """Median spacing, in the emulator's flight time, of the next n messages of one kind."""
    stamps = [c.wait(kind).time_usec for _ in range(n)]
    return float(np.median(np.diff(stamps))) / 1e6


def test_motor_outputs_and_esc_telemetry_stream_like_px4_on_an_onboard_link(emulator) -> None:  # type: ignore[no-untyped-def]
    """PX4 streams ESC_INFO, ESC_STATUS and SERVO_OUTPUT_RAW at 10 Hz on an onboard link and SET_MESSAGE_INTERVAL
    raises them; disarmed its outputs are 0; flying, the outputs are DShot throttle values and each ESC reports
    its rotor's speed and a current."""
    _emu, c = emulator
    info = c.wait("ESC_INFO")
    assert (info.count, info.connection_type, info.info) == (4, 5, 0b1111)
    assert c.wait("SERVO_OUTPUT_RAW").servo1_raw == 0
    assert c.wait("ESC_STATUS").rpm == [0, 0, 0, 0]
    for kind in ("ESC_STATUS", "ESC_INFO", "SERVO_OUTPUT_RAW"):
        assert _stream_period_s(c, kind, 6) == pytest.approx(0.1, abs=0.01)
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 291, 10_000) == 0  # ESC_STATUS at 100 Hz
    c.wait("ESC_STATUS")
    assert _stream_period_s(c, "ESC_STATUS", 30) == pytest.approx(0.01, abs=0.003)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == 0
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 1.5) == 0
    c.wait("HEARTBEAT", 15.0, lambda m: (m.custom_mode >> 24) & 0xFF == 3)  # Hold after takeoff
    status = c.wait("ESC_STATUS")
    servo = c.wait("SERVO_OUTPUT_RAW")
    outputs = [servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw]
    assert all(300 < o < 1999 for o in outputs) and servo.servo5_raw == 0
    assert all(3000 < r < 7000 for r in status.rpm)
    assert all(0.5 < a < 20.0 for a in status.current) and status.voltage[0] == pytest.approx(16.8, abs=1.5)
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 375, 50_000) == 0  # ACTUATOR_OUTPUT_STATUS on request
    actuators = c.wait("ACTUATOR_OUTPUT_STATUS")
    assert actuators.active == 0b1111 and all(300 < a < 1999 for a in actuators.actuator[:4])


MAVSDK_SQUARE = r"""
import asyncio, json, sys
from mavsdk.asyncio import Mavsdk, Configuration, ComponentType
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw

async def main(port):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(f"udpin://0.0.0.0:{port}")
    system = await m.first_autopilot(timeout_s=15)
    tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    async for ok in tel.subscribe_health_all_ok():
        if ok:
            break
    await act.set_takeoff_altitude(2.0)
    await act.arm()
    await act.takeoff()
    async for pv in tel.subscribe_position_velocity_ned():
        if pv.position.down_m < -1.85:
            break
    await off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.0, 0.0))
    await off.start()
    corners = []
    for n, e in [(2, 0), (2, 2), (0, 2), (0, 0)]:
        await off.set_position_ned(PositionNedYaw(n, e, -2.0, 0.0))
        await asyncio.sleep(2.0)  # 4 s of flight: the emulator runs at twice real time
        async for pv in tel.subscribe_position_velocity_ned():
            corners.append([pv.position.north_m, pv.position.east_m, pv.position.down_m])
            break
    await off.stop()
    await act.land()
    async for armed in tel.subscribe_armed():
        if not armed:
            break
    async for landed in tel.subscribe_landed_state():
        print(json.dumps({"corners": corners, "landed": int(landed)}))
        break

asyncio.run(main(int(sys.argv[1])))
"""


def _run_mavsdk_script(path: Path, source: str, port: int, timeout_s: float) -> dict:  # type: ignore[type-arg]
    """Run a MAVSDK script as a process of its own against the emulator on ``port``; its last stdout line (JSON)."""
    path.write_text(source)
    out = subprocess.run([sys.executable, str(path), str(port)], capture_output=True, text=True, timeout=timeout_s)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def test_mavsdk_flies_a_square_against_the_emulator_as_a_separate_process(tmp_path) -> None:  # type: ignore[no-untyped-def]
    port = free_udp_port()
    emu = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "groundstation.cli",
            "emulate",
            "drone",
            "--udp",
            str(port),
            "--speed",
            "2",
            "--log-level",
            "WARNING",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert emu.stdout is not None
        assert "px4_emulator" in json.loads(emu.stdout.readline())
        result = _run_mavsdk_script(tmp_path / "square.py", MAVSDK_SQUARE, port, timeout_s=120)
    finally:
        emu.terminate()
        emu.wait(10)
        emu.stdout.close()  # type: ignore[union-attr]
    for got, want in zip(result["corners"], [(2, 0), (2, 2), (0, 2), (0, 0)], strict=True):
        assert got[0] == pytest.approx(want[0], abs=0.15) and got[1] == pytest.approx(want[1], abs=0.15)
        assert got[2] == pytest.approx(-2.0, abs=0.15)
    assert result["landed"] == 1  # LandedState.ON_GROUND


MAVSDK_ESC = r"""
import asyncio, json, sys
from mavsdk.asyncio import Mavsdk, Configuration, ComponentType
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

async def main(port):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(f"udpin://0.0.0.0:{port}")
    direct = MavlinkDirectAsync(await m.first_autopilot(timeout_s=15))
    out = {}
    async def first(name):
        async for msg in direct.subscribe_message(name):
            out[name] = json.loads(msg.fields_json)
            return
    await asyncio.wait_for(asyncio.gather(first("ESC_STATUS"), first("ESC_INFO")), 10)
    print(json.dumps(out))

asyncio.run(main(int(sys.argv[1])))
"""


def test_mavsdk_decodes_the_emulated_esc_telemetry(tmp_path: Path) -> None:
    """MAVSDK's own MAVLink definitions (its MavlinkDirect plugin) read the ESC messages our pymavlink codec writes:
    the layout and CRC extras are MAVLink's, not just self-consistent."""
    port = free_udp_port()
    emu = PX4Emulator(target_port=port, speed=1.0).start()
    try:
        got = _run_mavsdk_script(tmp_path / "esc.py", MAVSDK_ESC, port, timeout_s=60)
    finally:
        emu.stop()
    assert got["ESC_STATUS"]["rpm"] == [0, 0, 0, 0] and got["ESC_STATUS"]["voltage"][0] == pytest.approx(16.8, abs=0.5)
    assert got["ESC_INFO"]["count"] == 4 and got["ESC_INFO"]["connection_type"] == 5
    assert got["ESC_INFO"]["temperature"] == [32767] * 4


MAVPROXY = shutil.which("mavproxy.py") or shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed: the dev extra brings it")
def test_mavproxy_connects_shows_the_mode_and_arms(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """MAVProxy at its prompt: arm, change mode, disarm. Its prompt shows the PX4 mode it decodes.

    (MAVProxy 1.8.75's ``mode POSCTL`` sends nothing to a PX4 vehicle: it hands pymavlink's PX4 mode
    tuple to ``set_mode`` as if it were a number. ``long DO_SET_MODE 1 3 0`` is the same request by hand.)
    """
    port = free_udp_port()
    emu = PX4Emulator(target_port=port).start()
    run = subprocess.Popen(
        [str(MAVPROXY), "--master", f"udpin:127.0.0.1:{port}", "--state-basedir", str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert run.stdin is not None
        time.sleep(5.0)
        for line in ("arm throttle", "long DO_SET_MODE 1 3 0", "disarm"):
            run.stdin.write(line + "\n")
            run.stdin.flush()
            time.sleep(2.0)
        try:
            out, _ = run.communicate("exit\n", timeout=10)
        except subprocess.TimeoutExpired:
            run.kill()
            out, _ = run.communicate()
    finally:
        emu.stop()
    assert "POSCTL>" in out  # MAVProxy decoded the PX4 custom mode from our heartbeat
    assert emu.core.events[:3] == ["armed", "mode POSCTL", "disarmed"]


def test_headless_lockstep_runs_faster_than_real_time() -> None:
    from emulators.physics.flight import Flight

    f = Flight()
    f.arm()
    t0 = time.perf_counter()
    f.run(2.0)
    assert time.perf_counter() - t0 < 2.0  # the figure itself is printed by `tombo-gs bench drone`


async def test_asyncio_loop_is_not_needed_by_the_emulator() -> None:
    # The emulator runs in its own thread: an asyncio program (the service) shares the process safely.
    port = free_udp_port()
    client = MavClient(port)
    emu = PX4Emulator(target_port=port).start()
    try:
        await asyncio.sleep(1.2)
        assert await asyncio.to_thread(client.wait, "HEARTBEAT", 3.0)
    finally:
        emu.stop()
        client.close()


def test_a_starved_emulator_resumes_on_its_clock_without_a_burst_or_an_offboard_loss(
    tombo_gs: list[str], tmp_path: Path
) -> None:
    """SIGSTOP the emulated drone's process for 0.5 s in offboard flight while the setpoints keep coming:
    flight time must not jump when it resumes (no catch-up burst that no setpoint can reach), every
    setpoint must arrive in order, and no offboard loss may fire because of the pause."""
    import os
    import signal

    port = free_udp_port()
    client = MavClient(port)
    trace = tmp_path / "setpoints.json"
    emu = subprocess.Popen(
        [*tombo_gs, "emulate", "drone", "--udp", str(port), "--setpoint-trace", str(trace)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    sent = 0

    def setpoints(seconds: float) -> None:
        nonlocal sent
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            sent += 1
            mask = 0b0000_1111_1111_1000  # position only
            client.send(client.mav.set_position_target_local_ned_encode(
                sent, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 0.0, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
            client.recv(0.0)
            time.sleep(0.02)

    try:
        client.wait("HEARTBEAT", 15.0)
        assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        setpoints(0.5)
        custom = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        assert client.command(mavlink.MAV_CMD_DO_SET_MODE, custom, 6.0) == mavlink.MAV_RESULT_ACCEPTED  # OFFBOARD
        setpoints(2.0)
        assert client.mode()[0] == 6, "not in offboard before the pause"
        before = sent
        os.kill(emu.pid, signal.SIGSTOP)
        try:
            setpoints(0.5)
        finally:
            os.kill(emu.pid, signal.SIGCONT)
        after = sent
        setpoints(1.5)
        main, _, armed = client.mode()
        assert main == 6 and armed, "the pause made the vehicle leave offboard"
    finally:
        emu.send_signal(signal.SIGTERM)
        out, err = emu.communicate(timeout=15)
        client.close()
    assert emu.returncode == 0, err
    record = json.loads(trace.read_text())
    assert "offboard lost" not in record["events"]
    times = [t for t, _ in record["setpoints"]]
    senders = [k for _, k in record["setpoints"]]
    first = senders[0]
    assert senders == list(range(first, first + len(senders))), "a setpoint was lost or reordered"
    assert senders[-1] >= sent - 3
    assert times == sorted(times)
    by_sender = dict(zip(senders, times, strict=True))
    # the flight time that passed between the last setpoint before the pause and the first one sent in it
    jump_s = by_sender[before + 1] - by_sender[before]
    assert jump_s <= 0.05, f"flight time jumped {jump_s:.3f} s across the pause: a catch-up burst"
    # and the ones sent during the pause were applied together, right after the resume
    assert by_sender[after] - by_sender[before + 1] <= 0.05
    clock = json.loads(out.strip().splitlines()[-1])["clock"]
    assert clock["slowdowns"] >= 1 and clock["rtf_min"] < 0.9


@pytest.mark.parametrize(("extra", "expected"), [([], 0.6), (["--px4-param", "MPC_XY_VEL_MAX=1.5"], 1.5)])
def test_a_hil_session_serves_the_scenario_speed_limit(tmp_path, extra: list[str], expected: float) -> None:  # type: ignore[no-untyped-def]
    """The HIL vehicle process serves the scenario's max_speed_mps (0.6 m/s in the default HIL scenario) as
    MPC_XY_VEL_MAX, which is what its controller flies at: PX4's default 2 m/s in its place flew the HIL
    pass four times faster than the lock-step one. A --px4-param still wins."""
    import subprocess
    import sys

    port = free_udp_port()
    client = MavClient(port)
    proc = subprocess.Popen(
        [sys.executable, "-m", "emulators.hil", "--udp", str(port), "--link", str(tmp_path / "board"), *extra],
        stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        client.wait("HEARTBEAT", timeout_s=20.0)
        client.send(client.mav.param_request_read_encode(1, 1, b"MPC_XY_VEL_MAX", -1))
        value = client.wait("PARAM_VALUE", timeout_s=5.0, cond=lambda m: m.param_id.startswith("MPC_XY_VEL_MAX"))
        assert value.param_value == pytest.approx(expected)
    finally:
        assert proc.stdin is not None
        proc.stdin.close()  # the vehicle process stops when its parent's pipe closes
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        client.close()


def test_a_link_delay_holds_back_what_the_vehicle_sends_in_flight_time() -> None:
    """``link_delay_s`` (``emulate drone --link-delay-ms``): a command's acknowledgement and the telemetry leave
    that much flight time late; what the vehicle reports is as old as that when it arrives."""
    port = free_udp_port()
    client = MavClient(port)
    emu = PX4Emulator(target_port=port, speed=1.0, link_delay_s=0.15).start()
    try:
        client.wait("HEARTBEAT", 10.0)
        t0 = time.monotonic()
        assert client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ALTITUDE, 100_000) == 0
        assert time.monotonic() - t0 >= 0.14
        att = client.wait("ATTITUDE")
        assert emu.core.t_s - att.time_boot_ms / 1e3 >= 0.12  # the vehicle is further on than what arrived
    finally:
        emu.stop()
        client.close()
