"""`tombo-gs preflight` and the preflight before a mission, against the emulated PX4 over UDP; MAVLink
forwarding to a second client (QGroundControl's place) while the station flies."""

from __future__ import annotations

import json
import socket
import subprocess
import time
from pathlib import Path

from tests.test_cli import run_beside_emulators


def udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_drone(tombo_gs: list[str], port: int, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*tombo_gs, "emulate", "drone", "--udp", str(port), "--log-level", "WARNING", "--duration", "120", *args],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip


def preflight(tombo_gs: list[str], port: int, *args: str, stdin: str = "") -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*tombo_gs, "preflight", "--mavlink", f"udpin://127.0.0.1:{port}", "--connect-timeout", "15", *args],
        input=stdin, capture_output=True, text=True, timeout=60,
    )  # fmt: skip


def test_a_minute_of_offboard_loss_fails_preflight_and_is_named(tombo_gs: list[str]) -> None:
    port = udp_port()
    drone = start_drone(tombo_gs, port, "--px4-param", "COM_OF_LOSS_T=60")
    try:
        out = preflight(tombo_gs, port)
    finally:
        drone.terminate()
        drone.wait(10)
        drone.stdout.close()  # type: ignore[union-attr]
    assert out.returncode == 1, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("FAIL: COM_OF_LOSS_T is 60 s"), out.stdout
    assert "set COM_OF_LOSS_T 1" in lines[0]
    assert "Traceback" not in out.stderr


def test_stock_px4_parameters_fail_then_fix_sets_them_after_confirmation(tombo_gs: list[str]) -> None:
    """A freshly flashed Pixhawk (PX4's defaults) without a transmitter answers a dead station with
    Return to 30 m; `--fix` asks, sets COM_OBL_RC_ACT and the vehicle then passes; a "no" sets nothing."""
    port = udp_port()
    drone = start_drone(tombo_gs, port, "--px4-defaults")
    try:
        before = preflight(tombo_gs, port)
        refused = preflight(tombo_gs, port, "--fix", stdin="n\n")
        fixed = preflight(tombo_gs, port, "--fix", stdin="y\n")
        after = preflight(tombo_gs, port)
    finally:
        drone.terminate()
        drone.wait(10)
        drone.stdout.close()  # type: ignore[union-attr]
    assert before.returncode == 1 and "offboard loss ends in Return" in before.stdout, before.stdout
    assert "set COM_OBL_RC_ACT 5" in before.stdout
    assert refused.returncode == 1 and "set COM_OBL_RC_ACT to 5?" in refused.stderr
    assert fixed.returncode == 0, fixed.stdout + fixed.stderr[-2000:]
    assert after.returncode == 0 and after.stdout == "", after.stdout


def test_run_refuses_to_fly_a_mission_when_preflight_fails(tombo_gs: list[str], tmp_path: Path) -> None:
    import sqlite3

    store = tmp_path / "gs.sqlite"
    out = run_beside_emulators(
        tombo_gs, ["--px4-param", "COM_OF_LOSS_T=60"], ["--profile", "hover", "--rate", "100", "--duration", "40"],
        ["--api-port", "0", "--no-bus"], store,
    )  # fmt: skip
    assert out.returncode == 1, out.stderr[-3000:]
    assert "Traceback" not in out.stderr, out.stderr[-3000:]
    errors = [line for line in out.stderr.splitlines() if line.startswith("tombo-gs run: error:")]
    assert len(errors) == 1 and "preflight failed (1 check" in errors[0] and "--fix" in errors[0], errors
    assert "COM_OF_LOSS_T is 60 s" in out.stderr
    # no token configured: the one the service made is in a file of mode 600, never in the log
    line = next(x for x in out.stderr.splitlines() if "REST token is in" in x)
    token_path = Path(line.split("REST token is in ", 1)[1].split(" (mode 600)")[0])
    token = token_path.read_text().strip()
    assert len(token) >= 24 and token not in out.stderr and (token_path.stat().st_mode & 0o777) == 0o600
    con = sqlite3.connect(store)
    kinds = [r[0] for r in con.execute("SELECT link, kind FROM link_incidents ORDER BY id")]
    assert ("preflight", "failed") in [tuple(r) for r in con.execute("SELECT link, kind FROM link_incidents")], kinds
    commands = con.execute("SELECT COUNT(*) FROM link_incidents WHERE kind LIKE 'command%'").fetchone()[0]
    assert commands == 0  # nothing was commanded: no arm


def test_forwarding_lets_a_second_client_watch_and_command_the_vehicle_the_station_flies(
    tombo_gs: list[str], tmp_path: Path
) -> None:
    """`tombo-gs run --forward udpout://127.0.0.1:P`: a pymavlink client on P sees the vehicle's
    heartbeats and positions and its command (a parameter read) reaches the vehicle and is answered."""
    import os

    from pymavlink import mavutil

    from groundstation.lab.net import free_port
    from tests.test_cli import start_board

    drone_port, qgc_port, api_port = udp_port(), udp_port(), free_port()
    env = {**os.environ, "TOMBO_GS_TOKEN": "forward-test"}
    api = ["--api", f"http://127.0.0.1:{api_port}"]
    qgc = mavutil.mavlink_connection(f"udpin:127.0.0.1:{qgc_port}", source_system=255, source_component=190)
    drone = start_drone(tombo_gs, drone_port)
    board, path = start_board(tombo_gs, "--profile", "hover", "--rate", "100", "--duration", "60")
    service = subprocess.Popen(
        [
            *tombo_gs, "run", "--serial", path, "--mavlink", f"udpin://0.0.0.0:{drone_port}", "--no-bus",
            "--api-port", str(api_port), "--store", str(tmp_path / "gs.sqlite"), "--forward", f"udpout://127.0.0.1:{qgc_port}",
            "--duration", "30",
        ],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        seen: dict[str, int] = {}
        answer = None
        deadline = time.monotonic() + 40
        asked = False
        while time.monotonic() < deadline and not (answer and seen.get("LOCAL_POSITION_NED", 0) > 10):
            msg = qgc.recv_match(blocking=True, timeout=0.5)
            if msg is None:
                continue
            kind = msg.get_type()
            if msg.get_srcSystem() == 1:
                seen[kind] = seen.get(kind, 0) + 1
            if kind == "HEARTBEAT" and msg.get_srcSystem() == 1 and not asked:
                qgc.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
                asked = True
            if kind == "PARAM_VALUE" and msg.param_id == "COM_OF_LOSS_T":
                answer = msg
        assert seen.get("HEARTBEAT", 0) >= 1 and seen.get("LOCAL_POSITION_NED", 0) > 10, seen
        assert answer is not None and abs(answer.param_value - 1.0) < 1e-6, seen

        # The operator's commands from the CLI, through the service's REST API
        def command(*args: str) -> subprocess.CompletedProcess[str]:
            return subprocess.run([*tombo_gs, *args, *api], capture_output=True, text=True, timeout=30, env=env)

        up = time.monotonic() + 30
        while time.monotonic() < up and command("mission", "--json").returncode != 0:
            time.sleep(0.3)  # the REST API opens after the MAVLink link
        unconfirmed = command("command", "kill")
        assert unconfirmed.returncode != 0 and "confirm" in unconfirmed.stderr, unconfirmed.stderr
        assert len(unconfirmed.stderr.strip().splitlines()) == 1 and "Traceback" not in unconfirmed.stderr
        wrong_token = subprocess.run(
            [*tombo_gs, "command", "arm", *api, "--token", "nope"], capture_output=True, text=True, timeout=30
        )
        assert (
            wrong_token.returncode != 0 and "HTTP 401" in wrong_token.stderr and "TOMBO_GS_TOKEN" in wrong_token.stderr
        )
        armed = command("command", "arm")
        assert armed.returncode == 0 and json.loads(armed.stdout) == {"ok": True, "command": "arm"}, armed.stderr
        mission = command("mission", "--json")
        assert mission.returncode == 0 and json.loads(mission.stdout)["state"] == "idle", mission.stdout
    finally:
        service.terminate()
        _, err = service.communicate(timeout=30)
        for proc in (drone, board):
            proc.terminate()
            proc.wait(10)
            proc.stdout.close()  # type: ignore[union-attr]
        qgc.close()
    assert "forwarding MAVLink" in err, err[-2000:]
