"""REST API through a real uvicorn server, attached to the real service against the PX4 emulator (UDP)."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from pathlib import Path

import httpx
import pytest
import uvicorn

from emulators.encoder_board import BoardSim, EncoderBoardServer, FaultPlan, ProfileAngles, PtyPort, make_profile
from emulators.px4 import PX4Emulator
from groundstation.config import Config
from groundstation.core.mission import Command
from groundstation.core.reactions import Geofence, ReactionPlanner
from groundstation.flight import FlightService
from groundstation.io.api import create_app
from groundstation.io.autopilot import AutopilotBridge
from groundstation.io.store import Store
from groundstation.lab.net import free_port
from groundstation.rest import ServiceAdapter
from groundstation.watchdogs import watch_autopilot_link

TOKEN = "test-token-123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@contextlib.asynccontextmanager
async def served(
    tmp_path: Path,
    mission: list,  # type: ignore[type-arg]
    speed: float,
    run_service: bool,
    cors: tuple[str, ...] = (),
    detector: str = "seed",
    board_faults: FaultPlan | None = None,
    store_path: Path | None = None,
    **settings: object,
):  # type: ignore[no-untyped-def]
    """The PX4 emulator (UDP), an encoder board (pty), the flight service and its REST API through
    uvicorn. ``run_service``: the whole service (``FlightService.run``, flying ``mission``) instead of its
    encoder path alone. ``board_faults``: the board's fault plan; ``settings``: Config fields."""
    mav_port = free_port(socket.SOCK_DGRAM)
    emu = PX4Emulator(target_port=mav_port, speed=speed).start()
    board = EncoderBoardServer(
        BoardSim(ProfileAngles(make_profile("hover", 90.0)), rate_hz=100),
        PtyPort(tmp_path / "board"),
        faults=board_faults,
    ).start()  # a link: an unplug's new pty may get another /dev/pts number
    store = Store(store_path or tmp_path / "gs.sqlite", busy_timeout_s=0.02)
    bridge = AutopilotBridge(f"udpin://0.0.0.0:{mav_port}")
    await bridge.connect()
    cfg = Config(serial=board.path, detector=detector).replace(**settings)
    hil = FlightService(cfg, bridge, ReactionPlanner(), store, mission)
    stop = asyncio.Event()
    runner = asyncio.create_task(hil.run(stop, exit_after_mission=False) if run_service else hil.encoder.run(stop))
    fence = Geofence(lower=(-3, -3, 0), upper=(3, 3, 2.5))
    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(create_app(ServiceAdapter(hil), TOKEN, fence, cors_origins=cors), port=port, log_level="warning")
    )
    serve = asyncio.create_task(server.serve())
    while not server.started:
        await asyncio.sleep(0.05)
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=20) as client:
            yield client, hil, emu, board
    finally:
        server.should_exit = True
        await serve
        stop.set()
        await runner
        await bridge.close()
        board.stop()
        emu.stop()
        store.close()


@pytest.fixture
async def api(tmp_path: Path):  # type: ignore[no-untyped-def]
    async with served(tmp_path, [], speed=2.0, run_service=False) as parts:
        yield parts


@pytest.fixture
async def flying(tmp_path: Path):  # type: ignore[no-untyped-def]
    """The whole flight service flying a mission like ``tombo-gs run --mission``: take off, hover 30 s,
    then a goto that only an un-aborted mission would reach."""
    mission = [{"do": "takeoff", "altitude_m": 1.0}, {"do": "hover", "seconds": 30.0}, {"do": "goto", "position": GOAL}]
    async with served(tmp_path, mission, speed=1.0, run_service=True) as (client, hil, emu, _board):
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and hil.step != "hover":
            await asyncio.sleep(0.05)
        assert hil.step == "hover", hil.step
        yield client, hil, emu


GOAL = [0.0, 1.5, 1.0]


async def test_abort_stops_the_mission_it_did_not_start_and_holds(flying) -> None:  # type: ignore[no-untyped-def]
    client, hil, emu = flying
    r = await client.post("/commands/start", headers=AUTH)
    assert r.status_code == 409 and "already flying" in r.json()["detail"]
    r = await client.post("/commands/abort", headers=AUTH)
    assert r.status_code == 200
    assert emu.core.mode == "HOLD" and hil.step == "aborted"
    await asyncio.sleep(1.0)
    assert hil.sequencer.index == 1  # still the hover step: the goto never ran
    assert hil.bridge.target_enu is not None and abs(hil.bridge.target_enu[1] - GOAL[1]) > 1.0
    assert [i["kind"] for i in hil.store.link_incidents(hil.flight)] == ["aborted"]
    # Once aborted, a new start flies the (same) mission again from where the vehicle is.
    assert (await client.post("/commands/start", headers=AUTH)).status_code == 200


async def test_a_refused_hold_is_retried_and_stored_as_an_incident(flying) -> None:  # type: ignore[no-untyped-def]
    client, hil, emu = flying
    # DO_SET_MODE refused twice (the offboard stop before the Hold is one too), then accepted
    emu.core.deny_commands[176] = 2
    assert (await client.post("/commands/hold", headers=AUTH)).status_code == 200
    assert emu.core.mode == "HOLD" and emu.core.deny_commands[176] == 0
    incidents = hil.store.link_incidents(hil.flight)
    assert any(i["kind"] == "command_retried" and "hold acknowledged on try" in i["detail"] for i in incidents)
    emu.core.deny_commands[176] = -1  # and now never
    r = await client.post("/commands/hold", headers=AUTH)
    assert r.status_code == 409 and "hold" in r.json()["detail"]
    incidents = hil.store.link_incidents(hil.flight)
    assert any(i["kind"] == "command_failed" and "after 3 tries" in i["detail"] for i in incidents), incidents
    assert (await client.get("/status")).json()["command_failures"] >= 4


async def take_off_into_offboard(client, hil, emu) -> None:  # type: ignore[no-untyped-def]
    """Arm and take off through REST, then hand the vehicle to the bridge's offboard stream."""
    assert (await client.post("/commands/arm", headers=AUTH)).status_code == 200
    assert (await client.post("/commands/takeoff", headers=AUTH)).status_code == 200
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and -emu.core.flight.state.p[2] < 0.9:
        await asyncio.sleep(0.1)
    # through the commander, as the service's own offboard start goes: it knows the mode change is its own
    await hil.commander.run(Command("start_offboard"))


MUTATING = [
    ("PUT", "/detector/config", {"r_collision": 0.85}),
    ("POST", "/mission", {"waypoints": [[0, 0, 1]]}),
    *[("POST", f"/commands/{c}", None) for c in ("arm", "takeoff", "land", "hold", "start", "abort")],
]


async def test_reads_are_open_and_describe_the_service(api) -> None:  # type: ignore[no-untyped-def]
    client, _hil, _, _board = api
    deadline = time.monotonic() + 5
    while (r := await client.get("/health")).status_code != 200 and time.monotonic() < deadline:
        await asyncio.sleep(0.1)  # until the first speeds have come through
    assert r.status_code == 200 and r.json()["ok"], r.json()
    assert set(r.json()["checks"]) == {"encoder_link", "mavlink", "store", "detector"}
    status = (await client.get("/status")).json()
    assert status["detector"] == "seed" and "vehicle" in status and "encoder_link" in status
    assert (await client.get("/events")).json()["events"] == []
    assert (await client.get("/collision-map")).json() == {"obstacles": []}
    cfg = (await client.get("/detector/config")).json()
    assert cfg == {"detector": "seed", "n_min_rpm": 3800.0, "r_collision": 0.9, "holdoff_s": 1.0}
    spec = (await client.get("/openapi.json")).json()
    assert {"/health", "/status", "/events", "/collision-map", "/detector/config", "/mission"} <= set(spec["paths"])


@pytest.mark.parametrize(("method", "path", "body"), MUTATING, ids=[m[1] for m in MUTATING])
async def test_every_mutating_endpoint_needs_the_token_whatever_the_body(api, method, path, body) -> None:  # type: ignore[no-untyped-def]
    client, hil, _, _board = api
    before = (await client.get("/detector/config")).json()
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}):
        r = await client.request(method, path, json=body, headers=headers)
        assert r.status_code == 401, (headers, r.text)
        r = await client.request(method, path, content=b"{not json", headers=headers)
        assert r.status_code == 401
    assert (await client.get("/detector/config")).json() == before
    assert hil.mission == []


async def test_detector_config_changes_live_and_bad_values_change_nothing(api) -> None:  # type: ignore[no-untyped-def]
    client, hil, _, _board = api
    r = await client.put("/detector/config", json={"r_collision": 0.85, "holdoff_s": 0.5}, headers=AUTH)
    assert r.status_code == 200 and r.json()["r_collision"] == 0.85
    assert hil.encoder.pipeline.detector.config()["holdoff_s"] == 0.5  # the running detector, no restart
    for bad in ({"r_collision": 1.7}, {"r_collision": "x"}, {"bogus": 1.0}, {}, [1, 2]):
        r = await client.put("/detector/config", json=bad, headers=AUTH)
        assert r.status_code == 422, (bad, r.text)
    r = await client.put("/detector/config", content=b"{nope", headers=AUTH)
    assert r.status_code == 422
    assert (await client.get("/detector/config")).json()["r_collision"] == 0.85


async def test_mission_is_validated_against_the_geofence_in_either_frame(api) -> None:  # type: ignore[no-untyped-def]
    client, hil, _, _board = api
    r = await client.post("/mission", json={"waypoints": [[1, 1, 1], [0, 2, 1.5]]}, headers=AUTH)
    assert r.status_code == 200 and r.json()["accepted"] == 2
    r = await client.post("/mission", json={"waypoints": [[2.0, 1.0, -1.0]], "frame": "ned"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["waypoints"] == [[1.0, 2.0, 1.0]]  # NED -> ENU
    before = list(hil.mission)
    for bad in (
        {"waypoints": [[10, 0, 1]]},  # outside the fence
        {"waypoints": [[0, 0]]},  # two numbers
        {"waypoints": []},
        {"waypoints": [[0, 0, 1]], "frame": "ecef"},
        {"waypoints": [[0, 0, 1]], "extra": 1},
    ):
        r = await client.post("/mission", json=bad, headers=AUTH)
        assert r.status_code == 422, (bad, r.text)
        assert "loc" in r.text
    assert hil.mission == before


async def test_arm_takeoff_land_through_rest_move_the_emulated_drone(api) -> None:  # type: ignore[no-untyped-def]
    client, _hil, emu, _board = api
    assert (await client.post("/commands/takeoff", headers=AUTH)).status_code == 409  # not armed: refused
    assert (await client.post("/commands/arm", headers=AUTH)).status_code == 200
    assert (await client.post("/commands/takeoff", headers=AUTH)).status_code == 200
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and -emu.core.flight.state.p[2] < 0.9:
        await asyncio.sleep(0.1)
    assert -emu.core.flight.state.p[2] > 0.9
    assert (await client.post("/commands/land", headers=AUTH)).status_code == 200
    while time.monotonic() < deadline + 15 and not emu.core.flight.state.in_contact:
        await asyncio.sleep(0.1)
    assert emu.core.flight.state.in_contact
    assert (await client.post("/commands/fly-to-mars", headers=AUTH)).status_code == 404


async def silence_then_recovery(hil, emu, seconds: float, downlink_only: bool = False) -> list[dict]:  # type: ignore[no-untyped-def,type-arg]
    """Mute the emulated link for ``seconds`` (wall time) with the service's MAVLink watchdog running,
    until the watchdog has seen the link come back; the link incidents it stored."""
    stop = asyncio.Event()
    watchdog = asyncio.create_task(watch_autopilot_link(hil, stop))
    await asyncio.sleep(0.5)
    emu.mute(seconds, downlink_only=downlink_only)
    deadline = time.monotonic() + seconds + 10
    while time.monotonic() < deadline and hil.link_recoveries == 0:
        await asyncio.sleep(0.05)
    stop.set()
    await watchdog
    return list(hil.store.link_incidents(hil.flight))


async def test_mavlink_silence_is_recorded_and_the_vehicle_is_told_to_hold_when_it_returns(api) -> None:  # type: ignore[no-untyped-def]
    client, hil, emu, _board = api
    await take_off_into_offboard(client, hil, emu)
    unmuted_at = time.monotonic() + 3.5
    incidents = await silence_then_recovery(hil, emu, 3.0)  # the radio drops for 3 s
    kinds = [i["kind"] for i in incidents]
    # the Hold went out first, then the failsafe and the link's return were recorded
    assert kinds[:3] == ["silence", "hold", "restored"], incidents
    # noticed within mavlink_silence_s (0.5 s) of the last telemetry, give or take the 50 ms poll and a
    # loaded host; the detail says how old the telemetry was when it was noticed
    assert 0.5 <= float(incidents[0]["detail"].split()[-2]) < 1.0, incidents[0]
    assert incidents[2]["detail"].endswith("Hold")
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and emu.core.mode != "HOLD":
        await asyncio.sleep(0.1)
    assert emu.core.mode == "HOLD"
    # PX4 itself left offboard for Hold meanwhile; the service also commanded Hold once the link returned:
    # DO_SET_MODE with PX4's AUTO (4) / LOITER (3) after the radio came back.
    holds = [c for c in emu.core.commands_rx if c[0] >= unmuted_at and c[1] == 176 and c[2:] == (4.0, 3.0)]
    assert holds


async def test_a_short_mavlink_gap_is_recorded_but_answered_with_nothing(api) -> None:  # type: ignore[no-untyped-def]
    """0.7 s of silence: longer than mavlink_silence_s, shorter than PX4's COM_OF_LOSS_T, so PX4 flew our
    setpoints all along: recorded, and no Hold that would stop the mission."""
    client, hil, emu, _board = api
    await take_off_into_offboard(client, hil, emu)
    incidents = await silence_then_recovery(hil, emu, 0.7, downlink_only=True)  # the bridge measures wall time
    assert [i["kind"] for i in incidents[:2]] == ["silence", "restored"], incidents
    assert "no action" in incidents[1]["detail"], incidents
    assert emu.core.mode == "OFFBOARD"


async def test_a_long_mavlink_silence_lands_the_vehicle_blind(api) -> None:  # type: ignore[no-untyped-def]
    """Telemetry stops for good (the downlink died, the uplink works): after mavlink_land_after_s the
    service commands Land without waiting to hear back, and the vehicle lands."""
    client, hil, emu, _board = api
    await take_off_into_offboard(client, hil, emu)
    hil.cfg = hil.cfg.replace(mavlink_land_after_s=1.5)
    stop = asyncio.Event()
    watchdog = asyncio.create_task(watch_autopilot_link(hil, stop))
    emu.mute(4.0, downlink_only=True)
    deadline = time.monotonic() + 4.0
    while time.monotonic() < deadline and emu.core.mode != "LAND":
        await asyncio.sleep(0.05)
    assert emu.core.mode == "LAND"
    while time.monotonic() < deadline + 6 and hil.link_recoveries == 0:
        await asyncio.sleep(0.1)
    stop.set()
    await watchdog
    kinds = [(i["link"], i["kind"]) for i in hil.store.link_incidents(hil.flight)]
    assert ("mavlink", "silence") in kinds and ("failsafe", "land") in kinds and ("mavlink", "restored") in kinds


async def test_state_stream_sends_server_sent_events_with_state_and_new_collisions(api) -> None:  # type: ignore[no-untyped-def]
    """A dashboard's view: `GET /stream` as text/event-stream, state at the asked rate, and each detection
    stored after the stream opened arrives as a `collision` event."""
    from groundstation.core.detector import CollisionEvent

    client, hil, _, _board = api
    assert (await client.get("/stream", params={"rate_hz": 500})).status_code == 422

    async def strike() -> None:
        await asyncio.sleep(0.5)
        hil.on_collision(CollisionEvent(t_s=12.5, propeller=3, ratio=0.82, rpm=(4400.0, 4410.0, 3600.0, 4420.0)))

    task = asyncio.create_task(strike())
    kinds: list[str] = []
    data: list[str] = []
    async with client.stream("GET", "/stream", params={"rate_hz": 20, "max_s": 2.0}) as resp:
        assert resp.status_code == 200 and resp.headers["content-type"].startswith("text/event-stream")
        async for line in resp.aiter_lines():
            if line.startswith("event: "):
                kinds.append(line[7:])
            elif line.startswith("data: "):
                data.append(line[6:])
    await task
    import json

    assert kinds.count("collision") == 1 and 30 <= kinds.count("state") <= 42
    collision = json.loads(data[kinds.index("collision")])
    assert collision["propeller"] == 3 and collision["t_s"] == 12.5
    assert "vehicle" in json.loads(data[0])


async def test_health_is_503_with_the_part_that_failed_when_the_encoder_link_is_down(api) -> None:  # type: ignore[no-untyped-def]
    client, _hil, _emu, board = api
    board.unplug(2.0)
    deadline = time.monotonic() + 5
    while (r := await client.get("/health")).status_code == 200 and time.monotonic() < deadline:
        await asyncio.sleep(0.1)
    assert r.status_code == 503
    checks = r.json()["checks"]
    assert not checks["encoder_link"]["ok"] and checks["mavlink"]["ok"] and checks["store"]["ok"]
    # and healthy again once the board is back (the fixture must not stop mid-reconnect: that ended
    # the process with a native crash at exit, see the session note)
    deadline = time.monotonic() + 10
    while (r := await client.get("/health")).status_code != 200 and time.monotonic() < deadline:
        await asyncio.sleep(0.1)
    assert r.status_code == 200


async def test_encoder_loss_in_flight_runs_the_configured_action(api) -> None:  # type: ignore[no-untyped-def]
    """on_encoder_loss = hold: the board is unplugged in flight, the incident is stored and PX4 is told
    to hold (the default, continue, keeps flying the plan: see the failsafe test above)."""
    client, hil, emu, board = api
    hil.cfg = hil.cfg.replace(on_encoder_loss="hold")
    await take_off_into_offboard(client, hil, emu)
    unplugged_at = time.monotonic()
    board.unplug(2.0)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not hil.store.link_incidents(hil.flight):
        await asyncio.sleep(0.1)
    incidents = hil.store.link_incidents(hil.flight)
    assert incidents and incidents[0]["link"] == "encoder" and "action hold" in incidents[0]["detail"]
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and emu.core.mode != "HOLD":
        await asyncio.sleep(0.1)
    assert emu.core.mode == "HOLD"
    assert [c for c in emu.core.commands_rx if c[0] >= unplugged_at and c[1] == 176 and c[2:] == (4.0, 3.0)]


async def test_state_stream_starts_after_every_stored_event_even_past_one_page(api) -> None:  # type: ignore[no-untyped-def]
    """More than a page (1000) of stored events: none of them is sent as news."""
    from groundstation.core.detector import CollisionEvent

    client, hil, _, _board = api
    for k in range(1003):
        hil.store.add_event(hil.flight, CollisionEvent(t_s=float(k), propeller=1, ratio=0.8, rpm=(1.0, 1.0, 1.0, 1.0)))
    kinds: list[str] = []
    async with client.stream("GET", "/stream", params={"rate_hz": 20, "max_s": 0.5}) as resp:
        async for line in resp.aiter_lines():
            if line.startswith("event: "):
                kinds.append(line[7:])
    assert "collision" not in kinds and kinds.count("state") >= 5


async def wait_for(predicate, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.05)
    return bool(predicate())


async def test_operator_commands_take_off_to_an_altitude_go_to_return_and_kill(api) -> None:  # type: ignore[no-untyped-def]
    """takeoff with altitude_m, goto (read back through GET /mission), rtl to home, disarm; kill needs
    its confirmation field, then stops the motors in the air."""
    client, hil, emu, _board = api
    state = emu.core.flight.state
    assert (await client.post("/commands/arm", headers=AUTH)).status_code == 200
    r = await client.post("/commands/takeoff", headers=AUTH, json={"altitude_m": 3.0})
    assert r.status_code == 422 and "2.5" in r.text  # above the fence's ceiling: refused, nothing flown
    r = await client.post("/commands/takeoff", headers=AUTH, json={"altitude_m": 1.6})
    assert r.status_code == 200 and r.json()["altitude_m"] == 1.6
    assert await wait_for(lambda: -state.p[2] > 1.5, 20), state.p
    assert (await client.post("/commands/goto", headers=AUTH, json={})).status_code == 422
    r = await client.post("/commands/goto", headers=AUTH, json={"position": [0.8, -0.5, 1.4]})
    assert r.status_code == 200, r.text
    progress = (await client.get("/mission")).json()
    assert progress["steps"] == [{"do": "goto", "position": [0.8, -0.5, 1.4]}] and progress["flying"], progress
    # the emulator is NED: east -0.5 is y = -0.5 ENU -> NED north = -0.5, east = 0.8
    assert await wait_for(lambda: abs(state.p[0] + 0.5) < 0.15 and abs(state.p[1] - 0.8) < 0.15, 20), state.p
    assert (await client.post("/commands/rtl", headers=AUTH)).status_code == 200
    assert await wait_for(lambda: state.in_contact and abs(state.p[0]) < 0.35 and abs(state.p[1]) < 0.35, 40), state.p
    assert emu.core.mode in ("LAND", "RTL")
    assert not (await client.get("/mission")).json()["flying"]

    if not await wait_for(lambda: not emu.core.armed, 15):  # PX4 disarms itself after COM_DISARM_LAND
        assert await wait_for(lambda: state.on_ground, 20), state.p  # PX4 refuses a disarm until it has landed
        assert (await client.post("/commands/disarm", headers=AUTH)).status_code == 200
    assert (await client.post("/commands/hold", headers=AUTH)).status_code == 200  # PX4 arms in Hold, not Land
    assert (await client.post("/commands/arm", headers=AUTH)).status_code == 200
    assert (await client.post("/commands/takeoff", headers=AUTH)).status_code == 200
    assert await wait_for(lambda: -state.p[2] > 0.9, 20)
    r = await client.post("/commands/kill", headers=AUTH)
    assert r.status_code == 422 and "confirm" in r.json()["detail"][0]["msg"] and emu.core.armed
    assert (await client.post("/commands/kill", headers=AUTH, json={"confirm": "kill"})).status_code == 200
    assert await wait_for(lambda: not emu.core.armed, 5)
    kinds = [(i["link"], i["kind"]) for i in hil.store.link_incidents(hil.flight)]
    assert ("operator", "kill") in kinds


async def test_the_front_door_refuses_before_parsing_and_never_answers_bad_input_with_a_5xx(api) -> None:  # type: ignore[no-untyped-def]
    """Fuzz findings of the live API: without the token every mutating call is a 401 whatever its body
    (malformed, deep, huge); with it, deep nesting is a 400, a huge body a 413, non-finite numbers and
    integers past 64 bits a 422 in FastAPI's own shape; the OpenAPI document carries the bearer scheme."""
    client, _hil, _emu, _board = api
    json_ct = {"content-type": "application/json"}
    deep = b"[" * 20000 + b"]" * 20000
    for body in (b"{bad", deep, b"x" * 200_000, b'{"waypoints": [[NaN, 0, 1]]}'):
        r = await client.post("/mission", content=body, headers=json_ct)
        assert r.status_code == 401, (body[:20], r.status_code, r.text[:200])
    auth = {**AUTH, **json_ct}
    assert (await client.post("/mission", content=deep, headers=auth)).status_code == 400
    assert (await client.post("/mission", content=b"x" * 200_000, headers=auth)).status_code == 413
    for body in (
        b'{"waypoints": [[NaN, 0, 1]]}',
        b'{"waypoints": [[Infinity, 0, 1]]}',
        b'{"waypoints": [[1e999, 0, 1]]}',
        b'{"waypoints": [[1' + b"0" * 40 + b", 0, 1]]}",
    ):
        r = await client.post("/mission", content=body, headers=auth)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "waypoints"], r.text[:300]
    r = await client.post("/commands/takeoff", content=b'{"altitude_m": -Infinity}', headers=auth)
    assert r.status_code == 422 and r.json()["detail"][0]["input"] == "-inf"
    for query in ("since=" + "9" * 30, "since=-1", "limit=0", "limit=" + "9" * 25):
        r = await client.get(f"/events?{query}")
        assert r.status_code == 422, (query, r.status_code)
    spec = (await client.get("/openapi.json")).json()
    scheme = spec["components"]["securitySchemes"]["HTTPBearer"]
    assert (scheme["type"], scheme["scheme"]) == ("http", "bearer")
    assert spec["paths"]["/mission"]["post"]["security"] == [{"HTTPBearer": []}]


async def test_reads_need_the_token_when_the_service_is_bound_beyond_localhost() -> None:
    from groundstation.io.api import create_app

    class Quiet:
        def status(self) -> dict:  # type: ignore[type-arg]
            return {"vehicle_id": "tombo1", "flight": 1, "detections": 0, "waypoints": [], "vehicle": {},
                    "telemetry_age_s": None}  # fmt: skip

        def health(self) -> dict:  # type: ignore[type-arg]
            return {"ok": True}

    app = create_app(Quiet(), TOKEN, protect_reads=True)  # type: ignore[arg-type]
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://gs") as client:
        assert (await client.get("/status")).status_code == 401
        assert (await client.get("/status", headers=AUTH)).status_code == 200
        assert (await client.get("/health")).status_code == 200  # liveness stays open


async def test_a_reconnecting_dashboard_gets_every_collision_it_missed_and_streams_are_capped(api) -> None:  # type: ignore[no-untyped-def]
    """Every SSE id is the last collision id sent; reconnecting with Last-Event-ID replays what came
    after it (a new client gets only news). Four streams at once; a fifth is a 503 until one ends."""
    from groundstation.core.detector import CollisionEvent
    from groundstation.io.api import MAX_STREAM_CLIENTS

    client, hil, _, _board = api

    async def read(headers: dict[str, str], max_s: float) -> list[tuple[str, str]]:
        got: list[tuple[str, str]] = []
        kind = ""
        async with client.stream("GET", "/stream", params={"rate_hz": 20, "max_s": max_s}, headers=headers) as resp:
            assert resp.status_code == 200
            async for line in resp.aiter_lines():
                if line.startswith("event: "):
                    kind = line[7:]
                elif line.startswith("id: "):
                    got.append((kind, line[4:]))
        return got

    def strike(k: int) -> int:
        return hil.store.add_event(
            hil.flight, CollisionEvent(t_s=float(k), propeller=1 + k % 4, ratio=0.8, rpm=(1.0, 1.0, 1.0, 1.0))
        )

    first = strike(1)
    seen = await read({}, 0.3)
    assert all(kind == "state" and ident == f"c{first}" for kind, ident in seen)  # old news is not sent
    missed = [strike(k) for k in (2, 3, 4)]  # stored while the dashboard was away
    again = await read({"Last-Event-ID": seen[-1][1]}, 0.3)
    assert [ident for kind, ident in again if kind == "collision"] == [f"c{i}" for i in missed]
    assert again[-1] == ("state", f"c{missed[-1]}")

    held = [asyncio.create_task(read({}, 1.5)) for _ in range(MAX_STREAM_CLIENTS)]
    await asyncio.sleep(0.4)
    assert (await client.get("/stream", params={"max_s": 0.2})).status_code == 503
    await asyncio.gather(*held)
    assert len(await read({}, 0.2)) >= 1  # a place is free again


async def test_cors_headers_only_for_the_configured_origin(tmp_path: Path) -> None:
    """A browser dashboard on an allowed origin may call the API (preflight answered without a token, the
    Guard's 401 readable); any other origin gets no CORS header; with none configured, nobody does."""
    allowed, other = "http://localhost:3000", "http://evil.example"
    preflight = {"Access-Control-Request-Method": "POST", "Access-Control-Request-Headers": "authorization"}
    async with served(tmp_path, [], speed=2.0, run_service=False, cors=(allowed,)) as (client, *_):
        ok = await client.options("/commands/hold", headers={"Origin": allowed, **preflight})
        assert ok.status_code == 200 and ok.headers["access-control-allow-origin"] == allowed
        assert "authorization" in ok.headers["access-control-allow-headers"].lower()
        refused = await client.post("/commands/hold", headers={"Origin": allowed})  # no token
        assert refused.status_code == 401 and refused.headers["access-control-allow-origin"] == allowed
        stranger = await client.options("/commands/hold", headers={"Origin": other, **preflight})
        assert "access-control-allow-origin" not in stranger.headers
    async with served(tmp_path / "plain", [], speed=2.0, run_service=False) as (client, *_):
        r = await client.get("/health", headers={"Origin": allowed})
        assert "access-control-allow-origin" not in r.headers


async def test_status_shows_the_autopilots_motor_commands_reaching_the_detector_and_its_esc_telemetry(
    tmp_path: Path,
) -> None:
    """The bridge asks PX4 for its motor outputs (SET_MESSAGE_INTERVAL through MAVSDK) and reads ESC_STATUS
    through MavlinkDirect on the same connection; the commands reach the detector on the board's clock.

    This board plays a hover profile, not the emulated vehicle's rotors: its speeds follow no command, so
    the station could never identify a command model from them (tests/test_cli.py's sim does, on the
    vehicle's own rotors). The operator gives one here, and the detector uses it."""
    mission = [{"do": "takeoff", "altitude_m": 1.0}, {"do": "hover", "seconds": 30.0}]
    model = {"motor_tau_s": 0.04, "command_exponent": 0.45, "autopilot_delay_s": 0.008}
    async with served(tmp_path, mission, speed=1.0, run_service=True, detector="ours", detector_params=model) as (
        client,
        hil,
        emu,
        _b,
    ):
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and hil.step != "hover":
            await asyncio.sleep(0.05)
        assert hil.step == "hover", hil.step
        await _motor_commands_and_esc_telemetry_in_status(client, hil, emu)


async def _motor_commands_and_esc_telemetry_in_status(client, hil, emu) -> None:  # type: ignore[no-untyped-def]
    before, flight_t0 = (await client.get("/status")).json(), emu.core.t_s
    await asyncio.sleep(2.0)
    after, flight_t1 = (await client.get("/status")).json(), emu.core.t_s
    assert after["detector"] == "ours" and after["detector_status"]["autopilot"] == "commands"
    assert after["detector_status"]["command_model"] == "configured", after["motor_identification"]
    got = after["detector_status"]["command_samples"] - before["detector_status"]["command_samples"]
    # asked for 100 Hz of the vehicle's time (on a loaded machine the emulator slows down, and so does it)
    assert 60 <= got / (flight_t1 - flight_t0) <= 140, (got, flight_t1 - flight_t0)
    assert hil.bridge.motor_commands_error is None
    commands = hil.encoder.pipeline.detector.commands  # type: ignore[union-attr]
    board_now = hil.encoder.pipeline.fast_speed.last_t_s  # type: ignore[union-attr]
    assert abs(commands.newest_t_s - board_now) < 0.1  # on the board's clock, and fresh
    esc = after["esc"]
    assert esc["messages"] > before["esc"]["messages"] >= 1  # PX4's 10 Hz onboard default
    assert all(3000 < r < 7000 for r in esc["rpm"]) and all(a > 0.5 for a in esc["current_a"])  # hovering
    assert esc["voltage_v"][0] == pytest.approx(16.0, abs=1.5)
