"""End-to-end: the user-facing commands as processes, over a real pty."""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from groundstation.cli import build_parser
from groundstation.core.detector import DETECTORS
from groundstation.lab.net import free_port
from tests.conftest import ROOT, rrd_entities


def all_subcommands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> list[list[str]]:
    """Every command path the parser knows, so a new subcommand is covered without editing a list."""
    out: list[list[str]] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.append([*prefix, name])
                out.extend(all_subcommands(sub, (*prefix, name)))
    return out


SUBCOMMANDS = all_subcommands(build_parser())


def test_help_lists_every_subcommand(tombo_gs: list[str]) -> None:
    out = subprocess.run([*tombo_gs, "--help"], capture_output=True, text=True, check=True).stdout
    top = {sub[0] for sub in SUBCOMMANDS}
    assert {"run", "monitor", "replay", "sim", "emulate", "bench", "view", "router"} <= top
    for name in top:
        assert name in out


@pytest.mark.parametrize("sub", SUBCOMMANDS, ids=" ".join)
def test_every_subcommand_has_help(tombo_gs: list[str], sub: list[str]) -> None:
    out = subprocess.run([*tombo_gs, *sub, "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "usage:" in out.stdout


def test_detector_choices_are_the_detector_registry() -> None:
    # The CLI keeps a literal list so that --help does not import numpy; it must name what exists.
    top = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name in ("run", "monitor", "replay", "sim"):
        action = next(a for a in top.choices[name]._actions if "--detector" in a.option_strings)
        assert sorted(action.choices) == sorted(DETECTORS)


def test_sim_prints_its_built_in_scenarios_as_files_it_reads_back(tombo_gs: list[str], tmp_path: Path) -> None:
    from emulators.scenario import load

    for extra, hil in (([], True), (["--no-autopilot"], False)):
        out = subprocess.run([*tombo_gs, "sim", "--print-scenario", *extra], capture_output=True, text=True, check=True)
        path = tmp_path / f"scenario_{hil}.toml"
        path.write_text(out.stdout)
        ours, builtin = load(path), load(None, hil=hil)
        assert (ours.name, ours.mission, ours.vehicle) == (builtin.name, builtin.mission, builtin.vehicle)
        assert [(b.bar.pivot.tolist(), b.bar.mass_kg) for b in ours.bars] == [
            (b.bar.pivot.tolist(), b.bar.mass_kg) for b in builtin.bars
        ]


def start_board(tombo_gs: list[str], *args: str) -> tuple[subprocess.Popen[str], str]:
    """The board on a pty reached through its own symlink (``--link``), as a udev rule gives a real
    board: a bare /dev/pts/N is handed to the next pty opened on the machine once the board exits, so a
    monitor that outlives its board reconnected to another test's board (seqs from 2 after 36, ...:
    run 7 of session 11's loop). The link goes away with the board."""
    if "--link" not in args and "--tcp" not in args:
        args = (*args, "--link", str(Path(tempfile.mkdtemp(prefix="tombo-test-board-")) / "board"))
    proc = subprocess.Popen([*tombo_gs, "emulate", "encoder", *args], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stdout is not None
    first = json.loads(proc.stdout.readline())
    return proc, first["encoder_board"]


def test_monitor_json_prints_frames_and_the_seeds_detections_then_replay_agrees(
    tombo_gs: list[str], tmp_path: Path
) -> None:
    # The profile is 9 s (strikes at 3, 5 and 7 s) at twice real time; the monitor outlasts it, so however
    # late it starts on a loaded machine (up to ~1.4 s) it sees the first two strikes.
    board, path = start_board(tombo_gs, "--profile", "seed-hover", "--rate", "50", "--speed", "2", "--duration", "9")
    raw = tmp_path / "frames.tomboraw"
    try:
        mon = subprocess.run(
            [*tombo_gs, "monitor", path, "--json", "--duration", "5.0", "--raw-log", str(raw)],
            capture_output=True,
            text=True,
            timeout=30,
        )
    finally:
        board.wait(timeout=30)
        board.stdout.close()  # type: ignore[union-attr]
    assert mon.returncode == 0, mon.stderr
    lines = [json.loads(line) for line in mon.stdout.splitlines()]
    frames = [x for x in lines if "seq" in x]
    events = [x for x in lines if x.get("event") == "collision"]
    assert len(frames) > 250  # 100 frames a second for 4.5 s, less what came before the port opened
    assert all(len(f["rpm"]) == 4 and isinstance(f["t_us"], int) for f in frames)
    assert any(f["rpm"] == pytest.approx([4600.0] * 4, abs=1.0) for f in frames)
    seqs = [f["seq"] for f in frames]
    assert seqs == sorted(seqs)
    assert [e["propeller"] for e in events] == [3, 1]
    assert events[0]["ratio"] == pytest.approx(0.864, abs=0.003)
    assert {"t_s", "ratio", "propeller"} <= set(events[0])

    rep = subprocess.run([*tombo_gs, "replay", str(raw), "--json"], capture_output=True, text=True, check=True)
    replayed = [json.loads(line) for line in rep.stdout.splitlines()]
    assert [(e["propeller"], e["t_s"]) for e in replayed if e.get("event") == "collision"] == [
        (e["propeller"], e["t_s"]) for e in events
    ]


def test_monitor_rejects_an_unknown_url_scheme(tombo_gs: list[str]) -> None:
    out = subprocess.run([*tombo_gs, "monitor", "bogus://x", "--json"], capture_output=True, text=True)
    assert out.returncode == 2
    assert "'bogus'" in out.stderr and "Traceback" not in out.stderr


def test_monitor_survives_corrupt_bytes_and_dropped_frames(tombo_gs: list[str]) -> None:
    board, path = start_board(
        tombo_gs, "--profile", "collision", "--rate", "200", "--corrupt", "0.05", "--drop", "0.02", "--speed", "2"
    )
    try:
        mon = subprocess.run(
            [*tombo_gs, "monitor", path, "--json", "--duration", "3.0"], capture_output=True, text=True, timeout=30
        )
    finally:
        board.terminate()
        board.wait(timeout=10)
        board.stdout.close()  # type: ignore[union-attr]
    assert mon.returncode == 0, mon.stderr
    frames = [json.loads(line) for line in mon.stdout.splitlines() if '"seq"' in line]
    assert len(frames) > 500
    assert "crc_errors" in mon.stderr  # the decoder's error counts are reported at the end


def test_replay_of_a_missing_log_is_a_clear_error(tombo_gs: list[str], tmp_path: Path) -> None:
    out = subprocess.run([*tombo_gs, "replay", str(tmp_path / "nope.tomboraw")], capture_output=True, text=True)
    assert out.returncode == 2 and "not found" in out.stderr


def test_sim_with_an_rpm_profile_runs_the_encoder_session(tombo_gs: list[str], tmp_path: Path) -> None:
    out = subprocess.run(
        [
            *tombo_gs,
            "sim",
            "--profile",
            "collision",
            "--duration",
            "7",
            "--quiet",
            "--log-level",
            "INFO",
            "--check",
            "--no-bus",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert "detected on propeller 3" in out.stdout
    assert "detected on propeller 1" in out.stdout
    assert "all impacts detected on the right propeller" in out.stdout
    logs = list(tmp_path.glob("runs/tombo1/*/frames.tomboraw"))
    assert len(logs) == 1 and logs[0].stat().st_size > 10_000


def test_sim_flies_the_default_scenario_and_detects_the_physical_collisions(
    tombo_gs: list[str], tmp_path: Path
) -> None:
    """The default scenario: the emulated drone's own rotors, struck by bars, drive the encoder board on a pty."""
    out = subprocess.run(
        [*tombo_gs, "sim", "--no-autopilot", "--quiet", "--log-level", "INFO", "--check", "--no-bus"],
        capture_output=True,
        text=True,
        timeout=90,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    # Every collision of the flight (the swinging bar on propeller 3 first; how many more, and on which
    # rotors, is the physics' outcome) detected on the propeller that was struck, no frame lost.
    collisions = int(out.stdout.split("collisions: ")[1].split()[0])
    struck = re.findall(r"on propeller (\d): detected on propeller (\d)", out.stdout)
    assert collisions >= 2 and len(struck) == collisions and all(a == b for a, b in struck), out.stdout
    assert struck[0][0] == "3"
    assert "lost 0" in out.stdout


def test_sim_rejects_a_broken_scenario_file(tombo_gs: list[str], tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[vehicle]\npropeller = "wooden"\n')
    out = subprocess.run([*tombo_gs, "sim", "--scenario", str(bad)], capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "propeller" in out.stderr and "Traceback" not in out.stderr


def test_sim_with_the_autopilot_link_detects_reacts_records_publishes_and_writes_a_recording(
    tombo_gs: list[str], tmp_path: Path
) -> None:
    """The whole loop: PX4 emulator over UDP (MAVSDK), encoder board on a pty, detector, reactions, store,
    with a second process on the Zenoh bus and the .rrd every sim flight writes.

    The default scenario: hover, a bar swings into propeller 3, then a flight past a heavy hanging bar."""
    import json
    import signal
    import sqlite3

    zenoh_ep = f"tcp/127.0.0.1:{free_port()}"
    listener = subprocess.Popen(
        [sys.executable, str(ROOT / "tests" / "zenoh_listener.py"), zenoh_ep, "170"], stdout=subprocess.PIPE, text=True
    )
    assert listener.stdout is not None and listener.stdout.readline().strip() == "ready"
    try:
        out = subprocess.run(
            [*tombo_gs, "sim", "--quiet", "--detector", "ours",
             "--log-level", "INFO", "--check", "--zenoh-listen", zenoh_ep, "--api-port", str(free_port())],
            capture_output=True, text=True, timeout=150, cwd=tmp_path,
        )  # fmt: skip
    finally:
        listener.send_signal(signal.SIGTERM)
        seen = json.loads(listener.communicate(timeout=20)[0].strip().splitlines()[-1])
    # The verdict: every strike detected on its rotor, no false alarm, no repeat contact, no crash, the
    # target reached (--check exits 1 otherwise). A flight that does not end ok is a defect of the
    # emulator or the planner, not of this test.
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert out.stdout.rstrip().endswith("result: ok") and "FALSE ALARM" not in out.stdout, out.stdout[-3000:]
    # The emulated vehicle flew in its own process, on its own clock, and said how fast that ran.
    rtf_min, rtf_mean = map(float, re.search(r"real-time factor: ([\d.]+) min, ([\d.]+) mean", out.stdout).groups())
    assert 0.0 < rtf_min <= rtf_mean <= 1.1
    assert len(seen["rtf"]) >= 10 and min(seen["rtf"]) >= rtf_min - 0.01  # the summary prints 2 digits
    assert "hover reaction to propeller 3" in out.stdout  # the swinging bar, detected on the right rotor
    # ... answered by flying to x_r (reached = within the 0.1 m acceptance radius, through MAVLink) ...
    assert "reached hover waypoint" in out.stdout
    # ... then every collision of the flight detected on the propeller that was struck, and a strike in
    # flight (the bar on the +y leg) answered with a trajectory reaction that got past it.
    # The emulated board has index channels: the service asked for them and timed the hover strike's blade.
    assert "obstacle of propeller 3 at" in out.stdout + out.stderr
    # ours identified the emulated motors and their link from the flight's own speeds and commands.
    assert re.search(r"command model: identified in flight \(R2 0\.\d+ on \d+ samples\): lag \d+ ms", out.stdout)
    struck = re.findall(r"t=\s*[\d.]+ s propeller \d: detected on propeller \d", out.stdout)
    assert struck and "MISSED" not in out.stdout, out.stdout  # a strike matched on another rotor is MISSED
    assert len(struck) >= 2 and "trajectory reaction to propeller" in out.stdout, out.stdout
    assert "repeat contacts with a known obstacle: 0" in out.stdout and "target [0.5, 5.0, 1.0]: reached" in out.stdout
    reactions = int(out.stdout.split("reactions sent: ")[1].split()[0])
    detections = int(out.stdout.split("detections: ")[1].split()[0])
    assert reactions >= 1
    flight = next(tmp_path.glob("runs/tombo1/*/groundstation.sqlite")).parent
    assert f"emulated vehicle's log: runs/tombo1/{flight.name}/emulator.log" in out.stdout
    con = sqlite3.connect(flight / "groundstation.sqlite")
    assert con.execute("SELECT COUNT(*) FROM events").fetchone()[0] == detections
    assert con.execute("SELECT COUNT(*) FROM reactions").fetchone()[0] == reactions
    stored = [
        (round(t, 6), p, round(json.loads(e)["ratio"], 4))
        for t, p, e in con.execute("SELECT t_s, propeller, event_json FROM events ORDER BY id")
    ]
    # Each event keeps the rotor speeds around it: 20 ms windows from before the detection to after it.
    for t_s, speeds_json in con.execute("SELECT t_s, speeds_json FROM events"):
        times = [row[0] for row in json.loads(speeds_json)]
        assert min(times) < t_s - 0.3 and max(times) > t_s + 0.3 and len(json.loads(speeds_json)[0]) == 5

    # The flight's raw frame log, replayed offline, gives the same detections at the same board times
    # (same frame, same rotor, same ratio): the log holds the motor commands where the detector got them.
    def replayed(log: Path, *more: str) -> tuple[list[tuple[float, int, float]], dict[str, int]]:
        replay = subprocess.run(
            [*tombo_gs, "replay", str(log), "--json", "--detector", "ours", *more],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert replay.returncode == 0, replay.stderr[-2000:]
        lines = [json.loads(line) for line in replay.stdout.splitlines()]
        events = [(round(e["t_s"], 6), e["propeller"], e["ratio"]) for e in lines if e.get("event") == "collision"]
        return events, lines[-1]["summary"]

    events, summary = replayed(flight / "frames.tomboraw")
    assert events == stored and summary["motor_commands"] > 500, (events, stored, summary)
    # The same bytes without the commands decide otherwise: the commands are what makes it reproduce.
    from groundstation.io.rawlog import RawLogWriter, read_raw_log
    from groundstation.lab.scoring import MATCH_WINDOW_S

    stripped = RawLogWriter(tmp_path / "bytes-only.tomboraw")
    for t_ns, data in read_raw_log(flight / "frames.tomboraw"):
        stripped.write(t_ns, data)
    stripped.close()
    events_without, summary_without = replayed(tmp_path / "bytes-only.tomboraw")
    assert summary_without["motor_commands"] == 0 and events_without != stored
    # Those bytes with PX4's own log of the flight (the emulated PX4 writes one, as PX4's logger does): its
    # motor outputs, aligned on the board's clock, give the same strikes on the same rotors. Not frame for
    # frame: the alignment is found on a 2.5 ms grid and the motor model is fitted from the log, not the one
    # identified in flight, so a drop may pass a few frames sooner or later, and a repeat detection inside
    # one contact episode tens of ms apart (34 ms seen). Each is within the match window, which is what every
    # score of this product calls the same detection of a strike.
    events_ulog, summary_ulog = replayed(tmp_path / "bytes-only.tomboraw", "--ulog", str(flight / "px4.ulg"))
    assert summary_ulog["motor_commands"] > 500
    assert [p for _, p, _ in events_ulog] == [p for _, p, _ in stored], (events_ulog, stored)
    apart = [a[0] - b[0] for a, b in zip(events_ulog, stored, strict=True)]
    assert all(abs(d) <= MATCH_WINDOW_S for d in apart), (apart, events_ulog, stored)
    both = subprocess.run(
        [*tombo_gs, "replay", str(flight / "frames.tomboraw"), "--ulog", str(flight / "px4.ulg")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert both.returncode == 2 and "replay it without --ulog" in both.stderr

    # The bus, seen from another process: every detection and reaction, and state at >= 50 Hz on the
    # flight clock (board time) and in arrival time.
    assert len(seen["events"]) == detections and seen["reactions"] == reactions and seen["bad"] == 0
    state_t = [t for t in seen["state"] if t]
    flight_span = state_t[-1] - state_t[0]
    assert flight_span > 10.0 and len(state_t) / flight_span >= 50.0
    rx = seen["state_rx"]
    assert len(rx) / (rx[-1] - rx[0]) >= 50.0

    # The recording: every entity of the view.
    rrd = flight / "flight.rrd"
    assert f"Rerun recording: runs/tombo1/{flight.name}/flight.rrd" in out.stdout
    entities = rrd_entities(rrd)
    for entity in (
        "/world/tombo1/vehicle", "/world/tombo1/propellers", "/world/tombo1/trajectory", "/world/tombo1/setpoints",
        "/world/tombo1/collisions/3", "/world/tombo1/obstacles", "/rpm/tombo1/p1", "/rpm/tombo1/p4",
        "/ratio/tombo1/p3", "/ratio/tombo1/threshold", "/position/tombo1/z", "/position/tombo1/error",
        "/events/tombo1",
    ):  # fmt: skip
        assert entity in entities, (entity, sorted(entities))


def test_sim_with_an_old_board_keeps_the_hub_rule_and_still_reacts(tombo_gs: list[str], tmp_path: Path) -> None:
    """A board without index channels (firmware before INDEX frames, or encoders without the index wire):
    never asked for them, no bearing, every reaction from the hub rule, as before."""
    out = subprocess.run(
        [*tombo_gs, "sim", "--quiet",
         "--log-level", "INFO", "--no-index", "--no-bus", "--viewer", "none", "--api-port", str(free_port())],
        capture_output=True, text=True, timeout=150, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    both = out.stdout + out.stderr
    assert "hover reaction to propeller 3" in out.stdout and "reached hover waypoint" in out.stdout
    assert "obstacle of propeller" not in both and "bearing reaction" not in out.stdout
    assert "INDEX" not in both  # not even refused: never asked
    bad = subprocess.run([*tombo_gs, "sim", "--no-autopilot", "--no-index"], capture_output=True, text=True)
    assert bad.returncode != 0 and "--no-index" in bad.stderr


def run_beside_emulators(
    tombo_gs: list[str], drone_args: list[str], board_args: list[str], run_args: list[str], store: Path
) -> subprocess.CompletedProcess[str]:
    """Three processes, as beside a real drone: the PX4 emulator (UDP), an encoder board (pty), and
    `tombo-gs run --mission` flying the hover mission into ``store``."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    drone = subprocess.Popen(
        [*tombo_gs, "emulate", "drone", "--udp", str(port), "--log-level", "WARNING", *drone_args],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    board, path = start_board(tombo_gs, *board_args)
    try:
        return subprocess.run(
            [
                *tombo_gs, "run", "--serial", path, "--mavlink", f"udpin://0.0.0.0:{port}",
                "--mission", str(ROOT / "scenarios" / "hover_mission.toml"), "--store", str(store), *run_args,
            ],
            capture_output=True, text=True, timeout=90,
        )  # fmt: skip
    finally:
        for proc in (drone, board):
            proc.terminate()
            proc.wait(10)
            proc.stdout.close()  # type: ignore[union-attr]


def test_run_with_mavlink_reacts_to_each_detection_with_the_hover_reaction(tombo_gs: list[str], tmp_path: Path) -> None:
    """Three processes, as beside a real drone: PX4 emulator (UDP), encoder board (pty), and `tombo-gs run`."""
    import math
    import sqlite3

    import numpy as np

    from groundstation.core.reactions import hover_reaction

    store = tmp_path / "gs.sqlite"
    # The board strikes on its own clock from when it starts; the vehicle hovers once the service has found the
    # autopilot, armed and climbed. 20 s of service leave >= 3 strikes in the hover even when a loaded machine
    # makes that take twice its usual ~6 s (12 s left 2 in a run beside a regeneration of every figure).
    out = run_beside_emulators(
        tombo_gs, [], ["--profile", "collision", "--rate", "200", "--duration", "24"], ["--duration", "20"], store
    )
    assert out.returncode == 0, out.stderr[-3000:]
    # Stopped (--duration) mid-hover: the vehicle is told to hold rather than left in offboard.
    assert "commanding hold (on_shutdown)" in out.stderr
    con = sqlite3.connect(store)
    events = {e[0]: e for e in con.execute("SELECT id, propeller, position_json FROM events ORDER BY id")}
    reactions = con.execute("SELECT event, kind, waypoints_json FROM reactions ORDER BY id").fetchall()
    props = [e[1] for e in events.values()]
    order = [3, 1, 4, 2] * 3  # the collision profile strikes 3, 1, 4, 2, ... every 2.5 s
    assert any(order[k : k + len(props)] == props for k in range(4)), props
    assert len(reactions) >= 3  # every strike once airborne (one during the takeoff climb gets none)
    for eid, kind, wps in reactions:
        _, prop, pos = events[eid]
        assert kind == "hover"
        x_c = np.array(json.loads(pos))
        got = np.array(json.loads(wps)[0])
        # The emulated drone faces north: ENU yaw pi/2.
        assert got == pytest.approx(hover_reaction(x_c, prop, 0.5, yaw=math.pi / 2), abs=0.02)


def test_sim_keep_running_stays_up_after_the_mission_until_interrupted(tombo_gs: list[str], tmp_path: Path) -> None:
    """DESIGN's `--keep-running`: the mission ends, the service and its REST API stay up, Ctrl-C stops
    it and the summary still comes."""
    import signal
    import time
    import urllib.request

    scenario = tmp_path / "short.toml"
    scenario.write_text(
        '[scenario]\nname = "takeoff and hover"\nduration_s = 4.0\n[vehicle]\nuncertain = true\n'
        '[[mission]]\ndo = "takeoff"\naltitude_m = 1.0\n[[mission]]\ndo = "hover"\nseconds = 1.0\n'
    )
    port = free_port()
    proc = subprocess.Popen(
        [*tombo_gs, "sim", "--scenario", str(scenario), "--keep-running", "--quiet", "--log-level", "INFO", "--no-bus",
         "--viewer", "none", "--api-port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        deadline = time.monotonic() + 60
        for line in proc.stderr:
            if "mission done" in line or time.monotonic() > deadline:
                break
        time.sleep(2.0)  # past where the sim would have ended without the flag
        assert proc.poll() is None, "exited despite --keep-running"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=5) as r:
            status = json.loads(r.read())
        assert status["step"] == "done"
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and "tombo-gs sim summary: takeoff and hover" in out


def test_run_with_a_refused_arm_ends_in_one_error_line_not_a_traceback(tombo_gs: list[str], tmp_path: Path) -> None:
    """PX4 refuses to arm (a failed preflight check): the mission's takeoff is tried three times, then
    `tombo-gs run --mission` ends with exit 1 and one line that says what failed; the store keeps it."""
    import sqlite3

    store = tmp_path / "gs.sqlite"
    out = run_beside_emulators(
        tombo_gs, ["--deny-arm"], ["--profile", "hover", "--rate", "100", "--duration", "40"],
        ["--api-port", "0", "--no-bus"], store,
    )  # fmt: skip
    assert out.returncode == 1, out.stderr[-3000:]
    assert "Traceback" not in out.stderr, out.stderr[-3000:]
    errors = [line for line in out.stderr.splitlines() if line.startswith("tombo-gs run: error:")]
    assert len(errors) == 1 and "takeoff to 1.0 m failed 3 times" in errors[0] and "arm" in errors[0], errors
    con = sqlite3.connect(store)
    kinds = [r[0] for r in con.execute("SELECT kind FROM link_incidents ORDER BY id")]
    assert kinds.count("command_failed") == 3 and kinds[-1] == "failed", kinds


def test_board_commands_read_and_set_the_emulated_board(tombo_gs: list[str]) -> None:
    """`tombo-gs board`: hello, set-rate (confirmed by the next hello), a refused rate with its reason,
    set-ppr and ping, against the emulated board on a pty as against a real one."""
    board, path = start_board(tombo_gs, "--profile", "hover", "--rate", "100", "--duration", "30")
    try:
        info = subprocess.run([*tombo_gs, "board", "info", path, "--json"], capture_output=True, text=True, timeout=30)
        assert info.returncode == 0, info.stderr
        assert json.loads(info.stdout)["rate_hz"] == 100 and json.loads(info.stdout)["counts_per_rev"] == 8192
        fast = subprocess.run([*tombo_gs, "board", "set-rate", path, "1000"], capture_output=True, text=True)
        assert fast.returncode == 0 and "1000 Hz" in fast.stdout, fast.stderr
        too_fast = subprocess.run([*tombo_gs, "board", "set-rate", path, "5000"], capture_output=True, text=True)
        assert too_fast.returncode != 0 and "3072 Hz at most" in too_fast.stderr
        ppr = subprocess.run([*tombo_gs, "board", "set-ppr", path, "1024"], capture_output=True, text=True)
        assert ppr.returncode == 0 and "1024 PPR" in ppr.stdout, ppr.stderr
        ping = subprocess.run([*tombo_gs, "board", "ping", path], capture_output=True, text=True, timeout=30)
        assert ping.returncode == 0 and ping.stdout.startswith("pong from")
    finally:
        board.terminate()
        board.wait(10)
        board.stdout.close()  # type: ignore[union-attr]


def test_monitor_sets_the_board_rate_on_connect(tombo_gs: list[str]) -> None:
    """A board flashed at 100 Hz, `monitor --board-rate 500`: the station sets it on connect and the
    frames that follow come 2 ms apart."""
    board, path = start_board(tombo_gs, "--profile", "hover", "--rate", "100", "--duration", "30")
    try:
        out = subprocess.run(
            [*tombo_gs, "monitor", path, "--json", "--board-rate", "500", "--duration", "3"],
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
    finally:
        board.terminate()
        board.wait(10)
        board.stdout.close()  # type: ignore[union-attr]
    assert out.returncode == 0, out.stderr[-2000:]
    t_us = [json.loads(line)["t_us"] for line in out.stdout.splitlines() if '"seq"' in line]
    gaps = [b - a for a, b in itertools.pairwise(t_us[-200:])]
    assert len(gaps) > 100 and sorted(gaps)[len(gaps) // 2] == 2000, gaps[:20]
    assert "setting 500" in out.stderr and "board configured: 500 Hz" in out.stderr


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["run", "--serial", "loop://", "--mission", "m.toml", "--api-port", "9"],
            "--mission, --api-port need the autopilot",
        ),
        (["run", "--serial", "loop://", "--viewer", "rrd"], "--viewer needs the autopilot link: add --mavlink"),
        (
            ["sim", "--profile", "collision", "--forward", "udpout://127.0.0.1:14550"],
            "an --profile session has no drone",
        ),
        (["sim", "--no-autopilot", "--no-preflight"], "--no-autopilot flies without a PX4 link"),
        (["sim", "--vehicles", "2"], "it needs --profile"),
        (["view", "--connect", "--viewer", "web"], "--viewer and --save do not apply"),
        (["view", "--save", "x.rrd"], "add --viewer rrd"),
        (["view", "--connect", "http://laptop:9876"], "rerun+http://HOST:9876/proxy"),
        (["replay", "x.tomboraw", "--board-rate", "1000"], "replay reads a recorded log and sets no board"),
    ],
)
def test_flags_that_would_be_ignored_are_refused_with_the_reason(
    tombo_gs: list[str], argv: list[str], message: str
) -> None:
    out = subprocess.run([*tombo_gs, *argv], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    lines = out.stderr.strip().splitlines()
    assert message in lines[-1] and "Traceback" not in out.stderr, out.stderr[-2000:]


def test_view_connect_streams_the_bus_to_a_rerun_viewer_elsewhere(tombo_gs: list[str], tmp_path: Path) -> None:
    """`tombo-gs view --connect URL`: what a viewer on the operator's laptop receives (a headless `rerun`
    saving what reaches its port) holds the speeds and ratios of a session on the bus."""
    rrd = tmp_path / "laptop.rrd"
    port, zenoh = free_port(), f"tcp/127.0.0.1:{free_port()}"
    rerun = Path(sys.executable).parent / "rerun"
    # `rerun` is a Python launcher that starts the viewer binary as its child: its own process group, so
    # the binary goes too at the end (terminating the launcher alone left one `rerun --save` per run).
    viewer = subprocess.Popen([str(rerun), "--port", str(port), "--save", str(rrd)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
    sim = subprocess.Popen(
        [*tombo_gs, "sim", "--profile", "collision", "--duration", "12", "--zenoh-listen", zenoh, "--quiet",
         "--log-level", "INFO"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        time.sleep(1.0)
        view = subprocess.run(
            [*tombo_gs, "view", "--connect", f"rerun+http://127.0.0.1:{port}/proxy", "--zenoh-connect", zenoh,
             "--duration", "6"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert view.returncode == 0, view.stderr[-2000:]
        assert "streaming to the Rerun viewer" in view.stderr
        time.sleep(1.0)
    finally:
        sim.terminate()
        sim.wait(15)
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(15)
    entities = rrd_entities(rrd)
    assert {"/rpm/tombo1/p1", "/ratio/tombo1/p1", "/ratio/tombo1/threshold"} <= entities, sorted(entities)


def _sim_until_offboard(tombo_gs: list[str], tmp_path: Path) -> tuple[subprocess.Popen[str], int, list[str]]:
    """A default HIL sim in its own process group, read until the vehicle flies offboard; returns the
    sim, the emulated vehicle's pid (from the sim's log) and the log lines read so far."""
    proc = subprocess.Popen(
        [*tombo_gs, "sim", "--quiet", "--log-level", "INFO", "--no-bus", "--api-port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path, start_new_session=True,
    )  # fmt: skip
    assert proc.stderr is not None
    lines: list[str] = []
    pid = 0
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if m := re.search(r"emulated vehicle pid (\d+)", line):
            pid = int(m.group(1))
        if "start offboard" in line:
            time.sleep(1.5)  # the mode switch acknowledged, flying the hover
            return proc, pid, lines
    proc.kill()
    raise AssertionError("".join(lines[-30:]))


def _gone(pid: int, timeout_s: float = 10.0) -> bool:
    import os

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def test_ctrl_c_of_a_sim_holds_the_vehicle_then_stops_every_process(tombo_gs: list[str], tmp_path: Path) -> None:
    """Ctrl-C reaches the whole process group: the emulated vehicle ignores it so that the service can
    command Hold before it stops; then the vehicle's process is stopped too and the summary comes."""
    import os
    import signal

    proc, pid, _ = _sim_until_offboard(tombo_gs, tmp_path)
    assert pid
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=40)
    assert "commanding hold (on_shutdown)" in err and "could not command" not in err, err[-3000:]
    assert "tombo-gs sim summary" in out and "real-time factor:" in out
    assert _gone(pid), "the emulated vehicle outlived the sim"
    log_text = next(tmp_path.glob("runs/tombo1/*/emulator.log")).read_text()
    assert "OFFBOARD -> HOLD" in log_text


def test_a_sim_whose_vehicle_dies_says_so_and_keeps_what_it_recorded(tombo_gs: list[str], tmp_path: Path) -> None:
    import os
    import signal
    import sqlite3

    proc, pid, _ = _sim_until_offboard(tombo_gs, tmp_path)
    os.kill(pid, signal.SIGKILL)
    _, err = proc.communicate(timeout=40)
    assert proc.returncode != 0
    last = err.strip().splitlines()[-1]
    assert last.startswith("tombo-gs sim: error: the emulated vehicle exited mid-flight (code -9)"), err[-3000:]
    assert "emulator.log" in last
    store = next(tmp_path.glob("runs/tombo1/*/groundstation.sqlite"))
    with sqlite3.connect(store) as con:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert con.execute("SELECT COUNT(*) FROM events").fetchone()[0] >= 0


def test_run_refuses_a_mission_that_leaves_the_geofence_before_it_connects(tombo_gs: list[str], tmp_path: Path) -> None:
    mission = tmp_path / "far.toml"
    mission.write_text(
        '[[mission]]\ndo = "takeoff"\naltitude_m = 1.0\n[[mission]]\ndo = "goto"\nposition = [9.0, 0.0, 1.0]\n'
    )
    out = subprocess.run(
        [*tombo_gs, "run", "--serial", "loop://", "--mavlink", "udpin://0.0.0.0:14999", "--mission", str(mission),
         "--store", str(tmp_path / "gs.sqlite"), "--connect-timeout", "3"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert "the mission leaves the geofence: step 2: goto [9.0, 0.0, 1.0] is outside the geofence" in last, out.stderr
    assert "geofence_upper" in last


def test_bench_drone_prints_its_figure_beside_another_revisions(tombo_gs: list[str]) -> None:
    """`bench drone --against REV`: today's emulated seconds per wall second and REV's, measured in one run
    (the way the issue's before/after speed figures are made); an unknown revision is a clear error."""
    out = subprocess.run(
        [*tombo_gs, "bench", "drone", "--duration", "4", "--against", "HEAD"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert re.search(r"-> \d+ emulated s per wall s", out.stdout)
    assert re.search(r"against HEAD, 3 alternating runs each: now \d+ .* at HEAD \d+ .*: \d+\.\dx", out.stdout)
    bad = subprocess.run(
        [*tombo_gs, "bench", "drone", "--duration", "1", "--against", "no-such-rev"], capture_output=True, text=True
    )
    assert bad.returncode != 0 and "cannot export revision 'no-such-rev'" in bad.stderr


def test_the_reaction_benchs_bar_choices_are_the_worlds_bar_kinds() -> None:
    """The CLI spells the choices out (importing the physics would slow every command's start); this keeps
    them the world's."""
    import argparse

    from emulators.physics.world import BAR_KINDS
    from groundstation.cli import build_parser

    def sub(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
        return next(
            a.choices[name] for a in parser._actions if isinstance(a, argparse._SubParsersAction) and name in a.choices
        )

    bar = next(a for a in sub(sub(build_parser(), "bench"), "reaction")._actions if a.dest == "bar")
    assert set(bar.choices) == set(BAR_KINDS)
