"""A second process on the bus: subscribes to tombo/** and prints what it saw as one JSON line.

Usage: python tests/zenoh_listener.py ENDPOINT SECONDS  (prints "ready" once subscribed; SIGTERM ends
it early, still printing)."""

import json
import signal
import sys
import time

import zenoh

from groundstation.io.bus import decode

conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(conf)
seen: dict = {
    "encoders": [], "by_vehicle": {}, "events": [], "state": [], "state_rx": [], "reactions": 0, "bad": 0, "rtf": [],
    "vehicles": set(),
}  # fmt: skip


def on(sample) -> None:  # type: ignore[no-untyped-def]
    try:
        vehicle, topic, body = decode(str(sample.key_expr), sample.payload.to_bytes())
    except ValueError:
        seen["bad"] += 1
        return
    seen["vehicles"].add(vehicle)
    if topic == "encoders":
        seen["encoders"].append(body["t_s"])
        seen["by_vehicle"].setdefault(vehicle, []).append(body["t_s"])
    elif topic == "detector/event":
        seen["events"].append([body["t_s"], body["propeller"]])
    elif topic == "state":
        seen["state"].append(body.get("t_s"))
        seen["state_rx"].append(time.monotonic())
    elif topic == "sim/clock":
        seen["rtf"].append(body["rtf"])
    elif topic == "reaction/setpoint":
        seen["reactions"] += 1


sub = session.declare_subscriber("tombo/**", on)
print("ready", flush=True)
deadline = time.monotonic() + float(sys.argv[2])
stopped = []
signal.signal(signal.SIGTERM, lambda *_: stopped.append(True))
while time.monotonic() < deadline and not stopped:
    time.sleep(0.2)
sub.undeclare()
session.close()
seen["vehicles"] = sorted(seen["vehicles"])
print(json.dumps(seen))
