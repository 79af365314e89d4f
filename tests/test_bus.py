"""The Zenoh bus: a second process subscribed to tombo/** sees every detection and the speeds at >= 50 Hz."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import pytest

from emulators.encoder_board import BoardSim, EncoderBoardServer, ProfileAngles, PtyPort, make_profile
from groundstation.config import Config
from groundstation.io.bus import Bus, BusConfig, BusSink, decode, encode, key
from groundstation.lab.net import free_port
from groundstation.service import EncoderService

LISTENER = str(Path(__file__).parent / "zenoh_listener.py")


def test_payloads_are_versioned_and_validated() -> None:
    raw = encode("tombo1", "detector/event", {"t_s": 1.0, "propeller": 3, "ratio": 0.86, "detector": "seed"})
    vehicle, topic, body = decode(key("tombo1", "detector/event"), raw)
    assert (vehicle, topic, body["v"], body["propeller"]) == ("tombo1", "detector/event", 1, 3)
    for bad_key, bad in (
        ("tombo/x/encoders", b"{nope"),
        ("tombo/x/encoders", json.dumps({"v": 2, "t_s": 0, "rpm": []}).encode()),
        ("tombo/x/encoders", json.dumps({"v": 1}).encode()),
        ("tombo/x/unknown", json.dumps({"v": 1}).encode()),
        ("other/x/encoders", raw),
    ):
        with pytest.raises(ValueError):
            decode(bad_key, bad)
    with pytest.raises(ValueError, match="lacks"):
        encode("x", "state", {"position": [0, 0, 0]})


async def test_a_second_process_receives_every_detection_and_the_speeds_at_1khz_frames(tmp_path) -> None:  # type: ignore[no-untyped-def]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    buses = [
        Bus(v, BusConfig(listen=[endpoint] if i == 0 else [], connect=[] if i == 0 else [endpoint]))
        for i, v in enumerate(("tombo1", "tombo2"))
    ]
    sub = subprocess.Popen([sys.executable, LISTENER, endpoint, "9"], stdout=subprocess.PIPE, text=True)
    assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
    await asyncio.sleep(1.0)
    boards, services = [], []
    for i, bus in enumerate(buses):
        prof = make_profile("collision", 7.0)
        board = EncoderBoardServer(
            BoardSim(ProfileAngles(prof, seed=i), rate_hz=1000), PtyPort(tmp_path / f"board{i}"), duration_s=7.0
        ).start()
        boards.append(board)
        services.append(EncoderService(Config(serial=board.path, vehicle_id=bus.vehicle_id), [BusSink(bus)]))
    stop = asyncio.Event()
    asyncio.get_running_loop().call_later(7.3, stop.set)
    results = await asyncio.gather(*(s.run(stop) for s in services))
    for b in boards:
        b.stop()
    out, _ = sub.communicate(timeout=20)
    for bus in buses:
        bus.close()
    seen = json.loads(out.strip().splitlines()[-1])
    published = sorted((round(e.t_s, 6), e.propeller) for r in results for e in r.events)
    received = sorted((round(t, 6), p) for t, p in seen["events"])
    assert published and received == published  # every detection of both vehicles, none lost
    assert seen["vehicles"] == ["tombo1", "tombo2"]  # two vehicles, separate keys
    # One speed per 20 ms window per vehicle, none missing, over the span each service read (when a
    # loaded machine let it open its pty is not what this pins: pyserial drops what came before; a CI
    # run once opened one 2.1 s late, so the span asked for is 3 s of the 7 s streamed).
    # A window is missing only if the board could not write its frames (a starved machine leaves the pty
    # full and the emulated board drops what does not fit, as a UART would): every frame written is read.
    dropped = {bus.vehicle_id: b.stats.frames_dropped_tx_full for bus, b in zip(buses, boards, strict=True)}
    for vehicle, times in seen["by_vehicle"].items():
        t = sorted(times)
        windows = round((t[-1] - t[0]) / 0.02) + 1
        missing = windows - len(t)
        # (a run of dropped frames longer than the speed estimator's gap limit also restarts it: a window
        # or two more)
        allowed = dropped[vehicle] // 10 + 3 if dropped[vehicle] else 0
        assert windows > 150 and 0 <= missing <= allowed, (vehicle, len(t), windows, dropped)
    assert seen["bad"] == 0


def test_router_command_joins_publishers_and_subscribers_that_only_know_the_router(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A fleet layout: nobody listens but the router (`tombo-gs router`); the service and a subscriber
    both connect to it."""
    import time

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "groundstation.cli", "router", "--listen", endpoint, "--duration", "20"],
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(2.0)
        sub = subprocess.Popen([sys.executable, LISTENER, endpoint, "6"], stdout=subprocess.PIPE, text=True)
        assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
        bus = Bus("tombo3", BusConfig(listen=[], connect=[endpoint]))
        time.sleep(1.0)
        for k in range(50):
            bus.publish("encoders", {"t_s": k * 0.02, "rpm": [1.0, 2.0, 3.0, 4.0]})
            time.sleep(0.01)
        out, _ = sub.communicate(timeout=20)
        bus.close()
    finally:
        router.terminate()
        router.wait(10)
    seen = json.loads(out.strip().splitlines()[-1])
    assert seen["vehicles"] == ["tombo3"] and len(seen["encoders"]) == 50


def test_two_vehicles_in_one_sim_publish_under_their_own_keys(tombo_gs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`tombo-gs sim --profile collision --vehicles 2`: two boards at 1 kHz, two services, one bus; a
    second process sees both vehicles and every detection of each."""
    import signal

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sub = subprocess.Popen([sys.executable, LISTENER, endpoint, "60"], stdout=subprocess.PIPE, text=True)
    assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
    try:
        out = subprocess.run(
            [*tombo_gs, "sim", "--profile", "collision", "--duration", "6", "--vehicles", "2", "--quiet",
             "--log-level", "INFO",
             "--zenoh-listen", endpoint],
            capture_output=True, text=True, timeout=60, cwd=tmp_path,
        )  # fmt: skip
    finally:
        sub.send_signal(signal.SIGTERM)
        seen = json.loads(sub.communicate(timeout=20)[0].strip().splitlines()[-1])
    assert out.returncode == 0, out.stderr[-2000:]
    assert "=== tombo1:" in out.stdout and "=== tombo2:" in out.stdout
    detections = sum(int(part.split()[0]) for part in out.stdout.split("detections: ")[1:])
    assert seen["vehicles"] == ["tombo1", "tombo2"]
    assert detections >= 2 and len(seen["events"]) == detections and seen["bad"] == 0
