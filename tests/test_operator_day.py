"""An operator's day through the real CLI and the real server: restarts on one port, two services in
one folder, closed pipes, an emulator that runs until stopped, the commands after a landing, the
offline docs page, a laptop without a display, and the small things a new user trips over."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from groundstation.lab.net import free_port
from tests.test_cli import start_board

SHORT = (
    '[scenario]\nname = "takeoff and hover"\nduration_s = 4.0\n[vehicle]\nuncertain = true\n'
    '[[mission]]\ndo = "takeoff"\naltitude_m = 1.0\n[[mission]]\ndo = "hover"\nseconds = 1.0\n'
)


def _get(port: int, path: str, timeout_s: float = 5.0) -> Any:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=timeout_s) as r:
        body = r.read()
        return json.loads(body) if r.headers.get_content_type() == "application/json" else body.decode()


def _serving(port: int, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            _get(port, "/health", 1.0)
            return True
        except urllib.error.HTTPError:
            return True  # 503 while unhealthy: but it answers
        except OSError:
            time.sleep(0.2)
    return False


def _until(check, within_s: float, every_s: float = 0.2) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        if check():
            return True
        time.sleep(every_s)
    return False


def _keep_running(tombo_gs: list[str], cwd: Path, port: int, *extra: str) -> subprocess.Popen[str]:
    scenario = cwd / "short.toml"
    scenario.write_text(SHORT)
    return subprocess.Popen(
        [*tombo_gs, "sim", "--scenario", str(scenario), "--keep-running", "--api-port", str(port), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
    )  # fmt: skip


def _stop(proc: subprocess.Popen[str]) -> tuple[str, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()


def _end(board: subprocess.Popen[str]) -> None:
    if board.poll() is None:
        board.send_signal(signal.SIGINT)
    # It exits in well under a second. (A suite started in the background by a non-interactive shell
    # inherits SIGINT ignored: then this waits in vain, as it should tell, and the board is killed so that
    # it does not outlive the test.)
    try:
        board.wait(timeout=10)
    finally:
        if board.poll() is None:
            board.kill()
            board.wait(timeout=10)
        if board.stdout is not None:
            board.stdout.close()


def _command(tombo_gs: list[str], cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*tombo_gs, "command", *args], capture_output=True, text=True, cwd=cwd, timeout=60)


# --- 1. restarts and the token file -------------------------------------------------------


def test_a_restart_on_the_same_port_serves_rest_again_at_once(tombo_gs: list[str], tmp_path: Path) -> None:
    """start, command, Ctrl-C, start again on the port at once: the closed connection's TIME-WAIT no
    longer keeps the REST API from starting, and a Ctrl-C does not end the view process with an error."""
    port, zenoh = free_port(), free_port()
    bus = ("--zenoh-listen", f"tcp/127.0.0.1:{zenoh}")  # the bus on, so the view is a process of its own
    for run in range(2):
        proc = _keep_running(tombo_gs, tmp_path, port, *bus)
        try:
            assert _serving(port, 30), f"run {run + 1}: no REST API on {port} within 30 s"
            done = _command(tombo_gs, tmp_path, "hold", "--api", f"localhost:{port}")  # host:port, no scheme
            assert done.returncode == 0, done.stderr
            assert json.loads(done.stdout)["ok"] is True
        finally:
            out, err = _stop(proc)
        assert proc.returncode == 0, err[-3000:]
        assert "REST API not started" not in err and "cannot listen" not in err
        assert "the view process ended with" not in err, err[-3000:]
        assert "tombo-gs sim summary" in out


def test_a_port_another_program_holds_ends_the_command_with_the_fix(tombo_gs: list[str], tmp_path: Path) -> None:
    import socket

    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        proc = _keep_running(tombo_gs, tmp_path, port, "--no-bus", "--viewer", "none")
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 3, err[-2000:]  # UnavailableError's exit code
    last = err.strip().splitlines()[-1]
    assert f"cannot listen on 127.0.0.1:{port}" in last and "--api-port" in last and "Traceback" not in err


def test_a_second_service_in_the_folder_leaves_the_first_ones_token(tombo_gs: list[str], tmp_path: Path) -> None:
    first_port, second_port = free_port(), free_port()
    first = _keep_running(tombo_gs, tmp_path, first_port, "--no-bus", "--viewer", "none")
    second = None
    try:
        assert _serving(first_port, 30)
        token_file = tmp_path / "runs" / "tombo1" / "api-token"
        assert _until(token_file.exists, 5)
        token = token_file.read_text()
        assert f"pid {first.pid}" in (tmp_path / "runs" / "tombo1" / "api-token.lock").read_text()
        second = _keep_running(tombo_gs, tmp_path, second_port, "--no-bus", "--viewer", "none")
        assert _serving(second_port, 30)
        own = tmp_path / "runs" / "tombo1" / f"api-token.{second_port}"
        assert _until(own.exists, 5)
        assert token_file.read_text() == token, "the second service replaced the first one's token"
        assert own.read_text() != token
        for port in (first_port, second_port):  # each one's token is found for its own port
            done = _command(tombo_gs, tmp_path, "hold", "--api", str(port))
            assert done.returncode == 0, done.stderr
    finally:
        if second is not None:
            _, err2 = _stop(second)
            assert "belongs to a live service" in err2 and f"pid {first.pid}" in err2
        _stop(first)
    assert not own.exists(), "the second service's own token file outlived it"


# --- 2. emulators until stopped; the monitor's words and counts ---------------------------


def test_emulate_encoder_without_a_duration_runs_until_stopped(tombo_gs: list[str]) -> None:
    """Past its profile's 12 s: still sending after 60 s, and a monitor then still reads 50 frames/s."""
    board, path = start_board(tombo_gs, "--profile", "collision", "--rate", "50")
    try:
        time.sleep(60.0)
        assert board.poll() is None, "emulate encoder quit by itself"
        mon = subprocess.run(
            [*tombo_gs, "monitor", path, "--json", "--duration", "2"], capture_output=True, text=True, timeout=30
        )
        assert mon.returncode == 0, mon.stderr
        frames = [json.loads(line) for line in mon.stdout.splitlines() if '"seq"' in line]
        assert len(frames) >= 50 and frames[-1]["rpm"] == pytest.approx([4600.0] * 4, abs=2.0)
    finally:
        _end(board)


def test_monitor_says_the_port_went_away_not_that_it_is_unplugged(tombo_gs: list[str]) -> None:
    board, path = start_board(tombo_gs, "--profile", "hover", "--rate", "100", "--duration", "2")
    mon = subprocess.run(
        [*tombo_gs, "monitor", path, "--json", "--duration", "4"], capture_output=True, text=True, timeout=30
    )
    _end(board)
    assert mon.returncode == 0, mon.stderr
    assert f"the port {path} went away" in mon.stderr and "is the board plugged in" not in mon.stderr


def test_monitor_table_counts_counts_frames_apart_from_index_frames(tombo_gs: list[str]) -> None:
    """Into a pipe the monitor writes lines (a table redraws a terminal); the rate it shows elsewhere
    is of counts frames, not counts plus the INDEX frame of every revolution."""
    from emulators.encoder_board import BoardSim, ProfileAngles, make_profile
    from groundstation.core.detector import make_detector
    from groundstation.core.pipeline import EncoderPipeline
    from groundstation.core.protocol import encode_frame
    from groundstation.io.sinks import TableSink

    sim = BoardSim(ProfileAngles(make_profile("hover", 5.0)), rate_hz=1000)
    sim.index_enabled = True  # as after the station's INDEX_ENABLE
    pipe = EncoderPipeline(make_detector("seed"), 0.02, 2048)
    table = TableSink(lambda: pipe.decoder.stats)
    try:
        for _ in range(4000):
            frames = [sim.step(), sim.index_frame()]  # as the board sends them
            for result in pipe.feed(b"".join(encode_frame(f) for f in frames if f is not None)):
                table.on_frame(result)
        caption = str(table._render().caption)
    finally:
        table.close()
    counts = int(re.search(r"counts frames (\d+)", caption).group(1))  # type: ignore[union-attr]
    other = int(re.search(r"other frames (\d+)", caption).group(1))  # type: ignore[union-attr]
    assert counts == 4000 and other > 0, caption
    assert pipe.decoder.stats.frames == counts + other


# --- 3. closed pipes ----------------------------------------------------------------------


def _head(cmd: list[str], lines: int, cwd: Path | None = None) -> tuple[int, str, float]:
    """Read ``lines`` lines of ``cmd``'s stdout, close it as ``head`` does; (exit code, stderr, seconds
    from the close to the exit)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd)
    assert proc.stdout is not None
    got = [proc.stdout.readline() for _ in range(lines)]
    assert all(got), got
    proc.stdout.close()
    t0 = time.monotonic()
    try:
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, err, time.monotonic() - t0


def test_monitor_json_into_head_ends_quietly_within_2_s(tombo_gs: list[str]) -> None:
    board, path = start_board(tombo_gs, "--profile", "hover", "--rate", "1000", "--duration", "30")
    try:
        code, err, after_s = _head([*tombo_gs, "monitor", path, "--json"], 2)
        assert code in (0, 141) and "Traceback" not in err and "BrokenPipe" not in err, err[-2000:]
        assert after_s < 2.0, f"still running {after_s:.1f} s after its reader went away"
        assert "a sink failed" not in err
        code, err, after_s = _head([*tombo_gs, "monitor", path], 1)  # the human lines, into a pipe
        assert code in (0, 141) and "Traceback" not in err and after_s < 2.0, err[-2000:]
    finally:
        _end(board)


def test_replay_json_and_config_show_into_head_end_quietly(tombo_gs: list[str], tmp_path: Path) -> None:
    from emulators.encoder_board import BoardSim, ProfileAngles, make_profile
    from groundstation.core.protocol import encode_frame
    from groundstation.io.rawlog import RawLogWriter

    log = tmp_path / "frames.tomboraw"
    sim = BoardSim(ProfileAngles(make_profile("collision", 12.0)), rate_hz=1000)
    w = RawLogWriter(log)
    for k in range(12000):
        w.write(k * 1_000_000, encode_frame(sim.step()))
    w.close()
    code, err, _ = _head([*tombo_gs, "replay", str(log), "--json"], 1)
    assert code in (0, 141) and "Traceback" not in err and "Exception ignored" not in err, err[-2000:]
    env_many = {**os.environ, **{f"TOMBO_GS_X{k}": "1" for k in range(3)}}
    proc = subprocess.Popen(
        [*tombo_gs, "config", "show"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env_many, text=True
    )
    assert proc.stdout is not None
    proc.stdout.readline()
    proc.stdout.close()
    _, err = proc.communicate(timeout=20)
    assert proc.returncode in (0, 141) and "Traceback" not in err and "Exception ignored" not in err, err


# --- 4. the commands after a landing ------------------------------------------------------


def test_commands_after_a_landing_follow_the_state_machine_back_into_the_air(
    tombo_gs: list[str], tmp_path: Path
) -> None:
    port = free_port()
    proc = _keep_running(tombo_gs, tmp_path, port, "--no-bus", "--viewer", "none")
    api = ("--api", f"http://127.0.0.1:{port}")
    try:
        assert _serving(port, 30)
        assert _until(lambda: _get(port, "/mission")["state"] == "done", 60), _get(port, "/mission")
        assert _command(tombo_gs, tmp_path, "land", *api).returncode == 0
        assert _until(lambda: not _get(port, "/status")["vehicle"]["armed"], 40)
        after = _get(port, "/mission")["next"]
        assert after["state"] == "landed_disarmed" and "arm" in after["can"] and "takeoff" not in after["can"]
        text = subprocess.run([*tombo_gs, "mission", *api], capture_output=True, text=True, timeout=30).stdout
        assert "now: landed and disarmed" in text and "can: arm" in text and "{'do'" not in text, text

        refused = _command(tombo_gs, tmp_path, "takeoff", "--altitude-m", "1.5", *api)
        assert refused.returncode != 0 and "arm first, then takeoff" in refused.stderr, refused.stderr
        armed = _command(tombo_gs, tmp_path, "arm", *api)  # in LAND mode: the station holds first
        assert armed.returncode == 0, armed.stderr
        assert _get(port, "/mission")["next"]["state"] == "landed_armed"
        assert _command(tombo_gs, tmp_path, "takeoff", "--altitude-m", "1.5", *api).returncode == 0

        def level_at_1_5() -> bool:
            v = _get(port, "/status")["vehicle"]
            return v["mode"] == "HOLD" and abs(v["position"][2] - 1.5) < 0.1 and abs(v["velocity"][2]) < 0.05

        assert _until(level_at_1_5, 30), _get(port, "/status")["vehicle"]
        time.sleep(1.5)
        assert abs(_get(port, "/status")["vehicle"]["position"][2] - 1.5) < 0.1

        # goto, a takeoff in the air, then start: the mission flies in offboard, not "flying" in Hold
        assert _command(tombo_gs, tmp_path, "goto", "--position", "0,0.5,1.2", *api).returncode == 0
        assert _until(lambda: _get(port, "/mission")["state"] == "done", 30)
        assert _command(tombo_gs, tmp_path, "takeoff", "--altitude-m", "1.4", *api).returncode == 0
        assert _until(lambda: _get(port, "/status")["vehicle"]["mode"] == "HOLD", 20)
        started = _command(tombo_gs, tmp_path, "start", *api)
        assert started.returncode == 0 and "mission started" in json.loads(started.stdout)["says"]
        assert _until(lambda: _get(port, "/status")["vehicle"]["mode"] == "OFFBOARD", 10), _get(port, "/status")

        # hold pauses the mission and says so; start resumes it at the step it paused
        assert _command(tombo_gs, tmp_path, "goto", "--position", "0,-1.5,1.2", *api).returncode == 0
        held = _command(tombo_gs, tmp_path, "hold", *api)
        assert (
            held.returncode == 0
            and json.loads(held.stdout)["says"] == "mission paused at step 1: start resumes it there"
        )
        resumed = _command(tombo_gs, tmp_path, "start", *api)
        assert json.loads(resumed.stdout)["says"] == "mission resumed at step 1", resumed.stdout
        assert _until(lambda: _get(port, "/status")["vehicle"]["mode"] == "OFFBOARD", 10)
        assert _until(lambda: _get(port, "/mission")["state"] == "done", 30)
        assert _get(port, "/status")["vehicle"]["position"][1] == pytest.approx(-1.5, abs=0.2)
    finally:
        _stop(proc)


# --- 5. offline and headless --------------------------------------------------------------


def test_the_docs_page_loads_nothing_from_another_host(tombo_gs: list[str], tmp_path: Path) -> None:
    port = free_port()
    proc = _keep_running(tombo_gs, tmp_path, port, "--no-bus", "--viewer", "none")
    try:
        assert _serving(port, 30)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/docs", timeout=5) as r:
            assert r.status == 200
            html = r.read().decode()
        refs = re.findall(r"""(?:src|href|url)\s*[=:]\s*["']([^"']+)["']""", html)
        assert refs and all(ref.startswith("/") for ref in refs), refs
        assert not re.search(r"https?://", html), html
        for ref in refs:
            if ref.startswith("/docs-assets/"):
                with urllib.request.urlopen(f"http://127.0.0.1:{port}{ref}", timeout=5) as r:
                    assert r.status == 200 and len(r.read()) > 100
    finally:
        _stop(proc)


def test_view_without_a_display_says_so_at_once_and_serves_the_web_viewer(tombo_gs: list[str]) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    t0 = time.monotonic()
    native = subprocess.run(
        [*tombo_gs, "view", "--viewer", "native", "--duration", "1"],
        capture_output=True,
        text=True,
        env=env,
        timeout=30,
    )
    assert native.returncode == 2 and time.monotonic() - t0 < 10
    assert "no display" in native.stderr and "--viewer web" in native.stderr, native.stderr
    web_port = free_port()
    proc = subprocess.Popen(
        [*tombo_gs, "view", "--web-port", str(web_port), "--duration", "20", "--zenoh-connect",
         f"tcp/127.0.0.1:{free_port()}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert _until(lambda: _http_ok(web_port), 20), "no web viewer served"
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert "serving the web viewer instead" in err, err[-2000:]


def _http_ok(port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1) as r:
            return r.status == 200
    except OSError:
        return False


# --- 6. the small ones --------------------------------------------------------------------


def test_sim_quiet_prints_the_summary_alone(tombo_gs: list[str], tmp_path: Path) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT)
    out = subprocess.run(
        [*tombo_gs, "sim", "--scenario", str(scenario), "--quiet", "--no-bus", "--viewer", "none", "--api-port",
         str(free_port())],
        capture_output=True, text=True, cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert "\x1b[" not in out.stdout and " INFO " not in out.stderr, (out.stdout[:500], out.stderr[-1000:])
    assert out.stdout.lstrip().startswith("=== tombo-gs sim summary")
    assert "sent before the station opened the port" in out.stdout or "lost 0 (gaps" in out.stdout


def test_board_commands_name_the_range_and_the_index_wiring(tombo_gs: list[str]) -> None:
    board, path = start_board(tombo_gs, "--profile", "hover", "--rate", "100", "--duration", "30")
    try:
        refused = subprocess.run([*tombo_gs, "board", "set-rate", path, "10000"], capture_output=True, text=True)
        assert refused.returncode != 0 and "1..5000 Hz" in refused.stderr, refused.stderr
        info = subprocess.run([*tombo_gs, "board", "info", path], capture_output=True, text=True, timeout=30)
        assert "index channels wired" in info.stdout, info.stdout
        as_json = subprocess.run([*tombo_gs, "board", "info", path, "--json"], capture_output=True, text=True)
        assert json.loads(as_json.stdout)["index_wired"] is True
    finally:
        _end(board)
