"""Faults a real flight arena brings, each on real ports: a board that hangs with its port open, a pilot
or PX4 or another ground station taking the vehicle, a full disk (a real tmpfs), a task that dies.

Each asserts what the vehicle was told on the MAVLink wire (the PX4 emulator's record of what it
took), and what the station stored after it; times are bounded loosely (a loaded host is slow), the
order and the absence of a command are exact.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import subprocess
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from emulators.px4 import custom_mode
from groundstation.core.detector import CollisionEvent
from groundstation.io.rawlog import RawLogWriter, read_raw_log
from groundstation.lab.bench.faults import fill, tmpfs
from groundstation.service import stall_threshold_s
from tests.test_api import AUTH, GOAL, served, take_off_into_offboard

HOLD = (4.0, 3.0)  # DO_SET_MODE param2/param3: PX4's AUTO / LOITER
MAIN_OFFBOARD = 6.0


def offboard_or_arm_after(emu, t0: float) -> list:  # type: ignore[no-untyped-def,type-arg]
    """Every switch to offboard and every arm request PX4 received since ``t0`` (monotonic)."""
    switches = [c for c in emu.core.commands_rx if c[0] >= t0 and c[1] == 176 and c[2] == MAIN_OFFBOARD]
    return switches + [t for t in emu.core.arm_requests if t >= t0]


async def until(condition, timeout_s: float, step_s: float = 0.02) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        await asyncio.sleep(step_s)
    return bool(condition())


def test_the_automatic_stall_threshold_is_ten_frames_and_never_under_50_ms() -> None:
    assert stall_threshold_s(0.0, 1000) == pytest.approx(0.05)
    assert stall_threshold_s(0.0, 50) == pytest.approx(0.2)
    assert stall_threshold_s(0.0, None) == pytest.approx(0.2)  # before the hello: the seed's 50 Hz
    assert stall_threshold_s(120.0, 1000) == pytest.approx(0.12)


# --- a board that hangs with its port open -----------------------------------------------------


@pytest.fixture
async def hanging(tmp_path: Path):  # type: ignore[no-untyped-def]
    async with served(tmp_path, [], speed=1.0, run_service=False, on_encoder_loss="hold") as parts:
        yield parts


async def test_a_board_silent_with_its_port_open_is_an_encoder_loss_answered_with_hold(hanging) -> None:  # type: ignore[no-untyped-def]
    client, hil, emu, board = hanging
    await take_off_into_offboard(client, hil, emu)
    assert (await client.get("/health")).status_code == 200
    frozen_at = time.monotonic()
    board.faults.stall_s = 2.0
    board.faults.stall_at_s = board.sim.t_s  # from now: no frames, no answers, the pty stays open
    assert await until(lambda: hil.encoder.stalled_since_s is not None, 2.0)
    assert hil.encoder.link.stats.connected  # the port never closed: only the silence says it
    r = await client.get("/health")
    assert r.status_code == 503
    detail = r.json()["checks"]["encoder_link"]["detail"]
    assert detail.startswith("no encoder frames for ") and " ms" in detail, detail
    # Hold on the wire (DO_SET_MODE to AUTO/LOITER), after the freeze
    assert await until(
        lambda: any(c[0] >= frozen_at and c[1] == 176 and c[2:] == HOLD for c in emu.core.commands_rx), 3
    )
    assert await until(lambda: emu.core.mode == "HOLD", 3)
    # frames again: recovered as after a replug, healthy, and both changes stored after the command
    assert await until(lambda: hil.encoder.stalled_since_s is None, 5)
    assert await until(lambda: hil.encoder.pipeline.speed.last_t_s is not None, 2)
    r = await client.get("/health")
    assert r.status_code == 200, r.json()
    kinds = [(i["link"], i["kind"]) for i in hil.store.link_incidents(hil.flight)]
    assert ("encoder", "stalled") in kinds and ("encoder", "resumed") in kinds and ("failsafe", "hold") in kinds
    stalled = next(i for i in hil.store.link_incidents(hil.flight) if i["kind"] == "stalled")
    silence_ms = float(stalled["detail"].split("no encoder frames for ")[1].split()[0])
    assert 40.0 <= silence_ms < 1000.0, stalled


async def test_a_stall_threshold_from_the_config_is_the_one_used(tmp_path: Path) -> None:
    async with served(tmp_path, [], speed=1.0, run_service=False, encoder_stall_ms=400.0) as (client, hil, _e, board):
        assert await until(lambda: hil.encoder.board_rate_hz == 100, 5)
        board.faults.stall_s = 0.25
        board.faults.stall_at_s = board.sim.t_s
        await asyncio.sleep(0.6)
        assert hil.encoder.stalls == 0  # 250 ms of silence is under the configured 400 ms
        board.faults.stall_s = 1.0
        board.faults.stall_at_s = board.sim.t_s
        assert await until(lambda: hil.encoder.stalls == 1, 2)
        assert (await client.get("/health")).status_code == 503


def test_emulate_encoder_freezes_with_its_port_open(tombo_gs: list[str]) -> None:
    """``tombo-gs emulate encoder --freeze-at S --freeze-for S``: the board's frames stop, the pty stays."""
    proc = subprocess.Popen(
        [*tombo_gs, "emulate", "encoder", "--rate", "200", "--freeze-at", "1.0", "--freeze-for", "1.0",
         "--duration", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    stats = __import__("json").loads(out.strip().splitlines()[-1])["stats"]
    assert 180 <= stats["frames_stalled"] <= 220, stats  # 1 s of a 200 Hz board
    assert stats["disconnects"] == 0


# --- the pilot and PX4 own the vehicle ---------------------------------------------------------


@pytest.fixture
async def flying(tmp_path: Path):  # type: ignore[no-untyped-def]
    mission = [{"do": "takeoff", "altitude_m": 1.0}, {"do": "hover", "seconds": 30.0}, {"do": "goto", "position": GOAL}]
    async with served(tmp_path, mission, speed=1.0, run_service=True) as (client, hil, emu, _board):
        assert await until(lambda: hil.step == "hover", 20), hil.step
        assert emu.core.mode == "OFFBOARD"
        yield client, hil, emu


async def assert_hands_off(  # type: ignore[no-untyped-def]
    client, hil, emu, t0: float, new_mode: str, px4_modes: tuple[str, ...] = (), within_s: float = 1.0
) -> None:
    """The station let go at once and keeps off: no offboard, no arm, the mission ended and says so.
    ``new_mode`` as MAVSDK names it; ``px4_modes`` the emulated PX4's own names it may be in by the end."""
    assert await until(lambda: hil.commander.hands_off is not None, 2.0)
    assert hil.takeovers and hil.takeovers[0][2] == new_mode
    assert hil.takeovers[0][0] - t0 < within_s
    progress = (await client.get("/mission")).json()
    assert progress["state"] == "taken_over" and progress["flying"] is False and progress["hands_off"]
    await asyncio.sleep(2.5)  # longer than PX4's offboard-loss time: nothing of ours comes back
    assert offboard_or_arm_after(emu, t0) == []
    assert emu.core.mode in (px4_modes or (new_mode,))
    assert not hil.bridge.offboard_active
    kinds = [i["kind"] for i in hil.store.link_incidents(hil.flight)]
    assert "takeover" in kinds
    # a failsafe that fires now commands nothing: the pilot has it
    t1 = time.monotonic()
    await hil.failsafe("hold", "test: an encoder loss under the pilot")
    await asyncio.sleep(0.3)
    assert not [c for c in emu.core.commands_rx if c[0] >= t1]


async def test_the_pilots_rc_switch_takes_the_vehicle_and_only_start_gives_it_back(flying) -> None:  # type: ignore[no-untyped-def]
    client, hil, emu = flying
    t0 = time.monotonic()
    with emu.lock:
        emu.core.rc_takeover("POSCTL")
    await assert_hands_off(client, hil, emu, t0, "POSCTL")
    assert (await client.post("/commands/arm", headers=AUTH)).status_code == 409  # not while hands off
    assert offboard_or_arm_after(emu, t0) == []
    # the operator's start hands it back: the mission flies again, through offboard
    assert (await client.post("/commands/start", headers=AUTH)).status_code == 200
    assert await until(lambda: emu.core.mode == "OFFBOARD", 10)
    assert hil.commander.hands_off is None and hil.sequencer.flying


@pytest.mark.parametrize("how", ["SET_MODE", "DO_SET_MODE"])
async def test_another_ground_stations_mode_change_is_obeyed_and_not_fought(flying, how: str) -> None:  # type: ignore[no-untyped-def]
    client, hil, emu = flying
    t0 = time.monotonic()
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{emu.port}", source_system=245, source_component=190)
    try:
        if how == "SET_MODE":
            gcs.mav.set_mode_send(1, 1, custom_mode("HOLD"))
        else:
            gcs.mav.command_long_send(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)
    finally:
        gcs.close()
    assert await until(lambda: emu.core.mode == "HOLD", 2.0)
    await assert_hands_off(client, hil, emu, t0, "HOLD")
    assert "another ground station" in hil.takeovers[0][3] or "PX4" in hil.takeovers[0][3]


async def test_px4s_low_battery_failsafe_returns_and_the_station_lets_it(flying) -> None:  # type: ignore[no-untyped-def]
    client, hil, emu = flying
    t0 = time.monotonic()
    with emu.lock:
        emu.core.params["COM_LOW_BAT_ACT"].value = 1
        emu.core.battery_drained = emu.core.battery_remaining() - 0.1
    assert await until(lambda: emu.core.mode in ("RTL", "LAND"), 2.0)  # over home: Return lands at once
    await assert_hands_off(client, hil, emu, t0, "RETURN_TO_LAUNCH", ("RTL", "LAND"))
    assert "Low battery" in hil.takeovers[0][3], hil.takeovers  # PX4's STATUSTEXT says who acted


async def test_an_uplink_that_dies_is_px4s_failsafe_and_the_station_keeps_off_when_it_returns(flying) -> None:  # type: ignore[no-untyped-def]
    """Nothing the station sends arrives for 3 s (its telemetry still does): PX4's offboard loss takes the
    vehicle to Hold after COM_OF_LOSS_T; the station sees a mode it did not command and lets go, and when
    the uplink returns it sends no offboard switch and no arm."""
    client, hil, emu = flying
    t0 = time.monotonic()
    emu.mute_uplink(3.0)
    assert await until(lambda: emu.core.mode == "HOLD", 3.0)
    await assert_hands_off(client, hil, emu, t0, "HOLD", within_s=2.0)  # PX4 waits COM_OF_LOSS_T (1 s)
    await asyncio.sleep(max(0.0, t0 + 3.5 - time.monotonic()))  # the uplink is back
    assert offboard_or_arm_after(emu, t0) == [] and emu.core.mode == "HOLD"


def test_the_battery_failsafe_follows_com_low_bat_act() -> None:
    from emulators.physics.flight import Flight
    from emulators.physics.params import VehicleConfig
    from emulators.px4 import PX4Core

    for act, mode in ((0, "OFFBOARD"), (1, "RTL"), (2, "LAND")):
        core = PX4Core(Flight(VehicleConfig()))
        core.params["COM_LOW_BAT_ACT"].value = act
        core.flight.arm()
        core.flight.state.p[2] = -1.0
        core.flight.state.in_contact = False
        core.mode = "OFFBOARD"
        core.offboard.t_s = math.inf  # setpoints "fresh": no offboard loss in this test
        core.battery_drained = 0.9
        core.step()
        assert core.mode == mode, (act, core.mode)
        assert any(e.startswith("says ") and "battery" in e for e in core.events)


# --- a full disk: a real tmpfs ------------------------------------------------------------------


needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="a real full disk needs a tmpfs: root mounts it")


@needs_root
def test_a_raw_log_on_a_full_disk_loses_those_chunks_and_stays_readable() -> None:
    with tmpfs("1m") as disk:
        log = RawLogWriter(disk / "frames.tomboraw")
        assert all(log.write(i, b"x" * 100) for i in range(50))
        filler = fill(disk)
        # the file's last page still has room for a few records; then every write fails
        kept = [100 + i for i in range(200) if log.write(100 + i, b"y" * 100)]
        assert len(kept) < 60 and log.failing is not None and log.chunks_lost == 200 - len(kept)
        assert kept == list(range(100, 100 + len(kept)))  # once full, nothing more got in
        filler.unlink()
        assert log.write(900, b"z" * 100) and log.failing is None
        log.close()
        records = list(read_raw_log(disk / "frames.tomboraw"))
    # every record that was reported written is there, whole, and the one after the disk came back too
    assert [t for t, _ in records] == [*range(50), *kept, 900]
    assert all(len(data) == 100 for _, data in records)


@needs_root
async def test_a_store_on_a_full_disk_keeps_detections_reacting_and_writes_them_later(tmp_path: Path) -> None:
    mission = [{"do": "takeoff", "altitude_m": 1.0}, {"do": "hover", "seconds": 60.0}]
    with tmpfs("8m") as disk:
        async with served(tmp_path, mission, speed=1.0, run_service=True, store_path=disk / "gs.sqlite") as parts:
            client, hil, _emu, _board = parts
            assert await until(lambda: hil.step == "hover", 20), hil.step
            filler = await asyncio.to_thread(fill, disk)
            for k in range(3):  # strikes on a full disk: each reaction still goes out
                before = hil.bridge.target_enu.copy()
                hil.on_collision(
                    CollisionEvent(t_s=100.0 + k, propeller=3, ratio=0.6, rpm=(4400.0, 4400.0, 2600.0, 4400.0))
                )
                assert (hil.bridge.target_enu != before).any()  # the hover reaction's setpoint went out
                await asyncio.sleep(0.3)
            assert hil.records.failing is not None and hil.records.pending_events() == 3
            r = await client.get("/health")
            assert r.status_code == 503 and "cannot be written" in r.json()["checks"]["store"]["detail"]
            filler.unlink()
            assert await until(lambda: hil.records.flush() and hil.records.failing is None, 5)
            stored = [e["t_s"] for e in hil.store.events(hil.flight)]
            assert stored == [100.0, 101.0, 102.0]
            assert len(hil.store.reactions(hil.flight)) == 3
            assert (await client.get("/health")).status_code == 200


# --- every task has an owner ----------------------------------------------------------------


async def test_a_killed_watchdog_is_answered_with_hold(flying) -> None:  # type: ignore[no-untyped-def]
    _client, hil, emu = flying
    t0 = time.monotonic()
    assert hil.supervisor.kill("mavlink watchdog")
    assert await until(lambda: any(c[0] >= t0 and c[1] == 176 and c[2:] == HOLD for c in emu.core.commands_rx), 3)
    assert hil.supervisor.deaths and hil.supervisor.deaths[0].name == "mavlink watchdog"


async def test_the_supervisor_answers_a_death_and_not_a_stop() -> None:
    from groundstation.supervisor import Supervisor

    answered: list[tuple[str, str]] = []
    sup = Supervisor(lambda name, err: answered.append((name, type(err).__name__)))
    stop = asyncio.Event()
    sup.stop_event = stop

    async def boom() -> None:
        await asyncio.sleep(0.01)
        raise ValueError("broken")

    sup.start("boom", boom())
    sup.start("waits", stop.wait())
    sup.start("forever", asyncio.sleep(100))
    await asyncio.sleep(0.05)
    assert answered == [("boom", "ValueError")]
    sup.kill("forever")
    await asyncio.sleep(0.01)
    assert answered[-1] == ("forever", "RuntimeError")
    stop.set()
    await sup.stop()
    assert len(answered) == 2  # the task that ended with the stop did not die


def test_no_task_in_groundstation_is_started_without_an_owner() -> None:
    """Every ``create_task`` / ``ensure_future`` result is kept (assigned, returned, appended): a bare call
    is a task whose death nobody sees."""
    import ast

    root = Path(__file__).resolve().parents[1] / "groundstation"
    bare = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
                fn = node.value.func
                name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
                if name in ("create_task", "ensure_future"):
                    bare.append(f"{path.relative_to(root.parent)}:{node.lineno}")
    assert bare == []


# --- arming like a ground station -------------------------------------------------------------


def test_a_refused_arm_is_tried_again_seconds_later_not_at_once() -> None:
    import numpy as np

    from groundstation.core.mission import TAKEOFF_RETRY_S, MissionSequencer, Takeoff, VehicleView

    seq = MissionSequencer([Takeoff(1.0)])
    ground = VehicleView(0.0, np.zeros(3), on_ground=True)
    out = seq.start(ground)
    assert [c.name for c in out.commands] == ["arm", "takeoff"]
    out = seq.command_failed(out.commands[0], "DENIED (PX4: Arming denied! Check the preflight)", ground)
    assert out.commands == [] and "trying again" in out.notices[0]
    assert seq.tick(VehicleView(TAKEOFF_RETRY_S / 2, np.zeros(3), on_ground=True)).commands == []
    again = seq.tick(VehicleView(TAKEOFF_RETRY_S + 0.01, np.zeros(3), on_ground=True))
    assert [c.name for c in again.commands] == ["arm", "takeoff"]
    for n in range(2):
        seq.command_failed(again.commands[0], "DENIED", ground)
        again = seq.tick(VehicleView((n + 2) * (TAKEOFF_RETRY_S + 0.01), np.zeros(3), on_ground=True))
    assert seq.state == "failed" or again.failed, (seq.state, again)


def test_emulate_drone_flips_the_rc_switch_when_told(tombo_gs: list[str]) -> None:
    import json

    done = subprocess.run(
        [*tombo_gs, "emulate", "drone", "--udp", "9", "--rc-takeover-at", "0.5", "--rc-mode", "altitude",
         "--duration", "1.0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    events = json.loads(done.stdout.strip().splitlines()[-1])["events"]
    assert "rc takeover ALTCTL" in events and "mode ALTCTL" in events


# --- bad input ----------------------------------------------------------------------------------


async def test_numbers_that_do_not_fit_are_a_422_on_every_route(tmp_path: Path) -> None:
    huge = "1" * 400
    async with served(tmp_path, [], speed=1.0, run_service=False) as (client, hil, _emu, _board):
        before = (await client.get("/detector/config")).json()
        headers = {**AUTH, "content-type": "application/json"}
        for body in (f'{{"r_collision": {huge}}}', '{"r_collision": 1e400}', '{"r_collision": NaN}',
                     '{"r_collision": -Infinity}', '{"r_collision": 1111111111111111111111111}'):  # fmt: skip
            r = await client.put("/detector/config", content=body, headers=headers)
            assert r.status_code == 422, (body[:40], r.status_code, r.text[:200])
            assert r.json()["detail"][0]["loc"] == ["body", "r_collision"]
        for path, body in (
            ("/mission", f'{{"waypoints": [[{huge}, 0, 1]]}}'),
            ("/mission", '{"waypoints": [[NaN, 0, 1]]}'),
            ("/commands/takeoff", f'{{"altitude_m": {huge}}}'),
            ("/commands/goto", '{"position": [1e400, 0, 1]}'),
        ):
            r = await client.post(path, content=body, headers=headers)
            assert r.status_code == 422, (path, body[:40], r.status_code, r.text[:200])
        assert (await client.get("/detector/config")).json() == before
        assert hil.sequencer.steps == []


@pytest.mark.parametrize(
    ("missing", "argv", "extra"),
    [
        ("numba", ["sim", "--quiet"], "emulators"),
        ("pymavlink", ["emulate", "drone", "--duration", "1"], "emulators"),
        ("numba", ["bench", "drone", "--duration", "1"], "bench"),
        ("scipy", ["bench", "collision", "--trials", "1"], "bench"),
        ("matplotlib", ["bench", "step"], "bench"),
        ("rerun", ["view", "--duration", "1"], "view"),
        ("dask", ["bench", "collision", "--executor", "dask", "--trials", "1"], "cluster"),
    ],
)
def test_a_missing_extra_is_named_before_anything_runs(
    tmp_path: Path, missing: str, argv: list[str], extra: str
) -> None:
    """The package is made unimportable for that process (a meta-path finder that finds nothing, as in an
    environment without it): the command names the extra to install, in one line, before it starts."""
    import sys

    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(
        "import importlib.abc, sys\n"
        f"class Gone(importlib.abc.MetaPathFinder):\n"
        f"    def find_spec(self, name, path=None, target=None):\n"
        f"        if name == {missing!r} or name.startswith({missing!r} + '.'):\n"
        f"            raise ModuleNotFoundError(f'No module named {{name!r}}', name=name)\n"
        "sys.meta_path.insert(0, Gone())\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    done = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", *argv], capture_output=True, text=True, timeout=60, env=env,
        cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 2, (done.returncode, done.stderr[-500:])
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f"[{extra}] extra" in lines[0] and missing in lines[0], done.stderr[-500:]


def test_a_scenarios_fault_step_freezes_the_board_in_a_sim_and_the_service_holds(
    tombo_gs: list[str], tmp_path: Path
) -> None:
    """``[[faults]]`` in a scenario: the sim's vehicle hangs its board 1 s after it first hovers; the
    service (``on_encoder_loss = hold`` from the environment) commands Hold and records the stall."""
    import sqlite3

    from emulators.scenario import DEFAULT_HIL_SCENARIO

    scenario = tmp_path / "frozen.toml"
    scenario.write_text(
        DEFAULT_HIL_SCENARIO.replace("duration_s = 26.0", "duration_s = 12.0")
        + '\n[[faults]]\nkind = "freeze"\nat_s = 1.0\nafter_hover = true\nfor_s = 2.0\n'
    )
    env = {**os.environ, "TOMBO_GS_ON_ENCODER_LOSS": "hold"}
    out = subprocess.run(
        [*tombo_gs, "sim", "--quiet",
         "--log-level", "INFO", "--check", "--scenario", str(scenario), "--api-port", "0", "--no-bus",
         "--viewer", "none"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env,
    )  # fmt: skip
    assert out.returncode == 1 and "result: MISMATCH" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]
    store = next(tmp_path.glob("runs/tombo1/*/groundstation.sqlite"))
    with contextlib.closing(sqlite3.connect(store)) as db:
        kinds = [tuple(r) for r in db.execute("SELECT link, kind FROM link_incidents ORDER BY id")]
    # the Hold ended the mission (and with it the sim) before the board came back
    assert kinds.index(("encoder", "stalled")) < kinds.index(("failsafe", "hold")), kinds


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('kind = "melt"\nat_s = 1.0', "kind must be one of"),
        ('kind = "freeze"', "needs at_s"),
        ('kind = "freeze"\nat_s = -1.0', "at_s must be a number >= 0"),
        ('kind = "battery"\nat_s = 1.0\nremaining = 2.0', "remaining is the charge left"),
        ('kind = "rc_takeover"\nat_s = 1.0\nmode = "acro"', "mode must be position or altitude"),
        ('kind = "freeze"\nat_s = 1.0\nwhen = 3', "unknown keys"),
    ],
)
def test_a_bad_fault_step_is_named(table: str, message: str) -> None:
    from emulators.scenario import DEFAULT_HIL_SCENARIO, parse
    from groundstation.core.errors import ConfigError

    with pytest.raises(ConfigError, match=message):
        parse(DEFAULT_HIL_SCENARIO + f"\n[[faults]]\n{table}\n", "test")


def test_the_recorder_keeps_rows_while_the_store_is_locked_and_writes_them_in_order_later(tmp_path: Path) -> None:
    """A real lock: another connection holds the database's write lock (another process writing, or a
    backup). Rows wait in memory with their own times, the reaction keeps its event's id; a row that can
    never be written is dropped and counted, not retried forever."""
    import sqlite3

    from groundstation.io.store import Store
    from groundstation.recorder import Recorder

    store = Store(tmp_path / "gs.sqlite", busy_timeout_s=0.01)
    flight = store.start_flight("f1", "tombo1")
    failures: list[str] = []
    rec = Recorder(store, flight, on_failure=failures.append)
    other = sqlite3.connect(tmp_path / "gs.sqlite", isolation_level=None)
    other.execute("BEGIN IMMEDIATE")  # the write lock, held
    t_before = time.time()
    ref = rec.add_event(CollisionEvent(t_s=5.0, propeller=2, ratio=0.7, rpm=(1.0, 2.0, 3.0, 4.0)), [0, 0, 1], [], {})
    rec.add_reaction(ref, "hover", [[0.5, 0.5, 1.0]], False, "")
    rec.add_incident("encoder", "stalled", "no encoder frames for 60 ms")
    assert rec.failing is not None and "locked" in rec.failing and rec.pending == 3 and ref.id is None
    assert len(failures) == 1  # the on_store_failure action runs once per failure, not per row
    assert not rec.flush()
    time.sleep(0.05)
    other.execute("COMMIT")
    other.close()
    assert rec.flush() and rec.failing is None and ref.id is not None
    events = store.events(flight)
    assert [e["t_s"] for e in events] == [5.0]
    assert store.reactions(flight)[0]["event"] == ref.id
    wall = store.db.execute("SELECT wall_s FROM events").fetchone()[0]
    assert t_before <= wall < t_before + 0.04  # when it happened, not when it was written
    kinds = [i["kind"] for i in store.link_incidents(flight)]
    assert kinds == ["stalled", "restored"]
    store.close()
    rec.add_incident("service", "late", "after the store closed")  # ProgrammingError: never writable
    assert rec.lost == 1 and rec.pending == 0
