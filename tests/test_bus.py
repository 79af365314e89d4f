"""The Zenoh bus: a second process subscribed to tombo/** sees every detection and the speeds at >= 50 Hz."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys

import pytest

from emulators.encoder_board import BoardSim, EncoderBoardServer, ProfileAngles, PtyPort, make_profile
from groundstation.bus import Bus, BusConfig, BusSink, decode, encode, key
from groundstation.config import Config
from groundstation.service import EncoderService

SUBSCRIBER = r"""
import json, sys, time, zenoh
from groundstation.bus import decode
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(conf)
seen = {"encoders": [], "events": [], "bad": 0, "vehicles": set()}
def on(sample):
    try:
        vehicle, topic, body = decode(str(sample.key_expr), sample.payload.to_bytes())
    except ValueError:
        seen["bad"] += 1
        return
    seen["vehicles"].add(vehicle)
    if topic == "encoders":
        seen["encoders"].append(body["t_s"])
    elif topic == "detector/event":
        seen["events"].append([body["t_s"], body["propeller"]])
sub = s.declare_subscriber("tombo/**", on)
print("ready", flush=True)
time.sleep(float(sys.argv[2]))
sub.undeclare(); s.close()
seen["vehicles"] = sorted(seen["vehicles"])
print(json.dumps(seen))
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, endpoint, "9"], stdout=subprocess.PIPE, text=True)
    assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
    await asyncio.sleep(1.0)
    boards, services = [], []
    for i, bus in enumerate(buses):
        prof = make_profile("collision", 7.0)
        board = EncoderBoardServer(
            BoardSim(ProfileAngles(prof, seed=i), rate_hz=1000), PtyPort(), duration_s=7.0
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
    t = sorted(seen["encoders"])
    assert len(t) / 2 / 6.5 >= 50.0  # per vehicle, per second: one speed per 20 ms window
    assert seen["bad"] == 0
