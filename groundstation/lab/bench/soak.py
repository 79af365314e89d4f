"""``tombo-gs bench soak``: the reliability suite at full counts, in rounds until the time is up.

Each round: damaged serial bytes through the decoder and pipeline; an emulated HIL flight whose encoder
board is unplugged for 0.1 s after every 0.15 s plugged (about 100 times a flight) while the REST API is fuzzed
(schemathesis, no token: reads and the Guard) and a stranger's Zenoh session tries to publish fake
detections on the station's keys; and a `tombo-gs run` killed with SIGKILL at random moments beside the
emulated drone and board, restarted each time. The table: bytes fuzzed, frames recovered, replugs
survived and the worst recovery, kills survived, events lost (must be 0), server errors (must be 0),
strangers' publications refused.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import sqlite3
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from groundstation.config import Config
from groundstation.core.detector import RotorResidualDetector
from groundstation.core.pipeline import EncoderPipeline
from groundstation.core.protocol import Counts, Frame, cobs_encode, crc16, encode_frame, encode_payload
from groundstation.lab.net import free_port

RATE_HZ = 1000
COUNTS_PER_REV = 8192
CLI = [sys.executable, "-m", "groundstation.cli"]
#: take off, hover 20 s, land: each killed `run` was flying it, and the next one goes on from the air
HOVER_MISSION = Path(__file__).resolve().parents[3] / "scenarios" / "hover_mission.toml"


# --- damaged serial bytes --------------------------------------------------------------------


def _wrapped(counts: Sequence[int], jump: int) -> tuple[int, int, int, int]:
    """Four counts moved by ``jump``, wrapped to int32 as the board's counters wrap."""
    a, b, c, d = ((((x + jump) + 2**31) % 2**32) - 2**31 for x in counts)
    return a, b, c, d


def _reframe(payload: bytes) -> bytes:
    body = payload[:-2]
    return cobs_encode(body + struct.pack("<H", crc16(body))) + b"\x00"


def damaged_stream(seed: int, n_bytes: int) -> tuple[bytes, list[Frame], dict[str, int]]:
    """A steady board at 1 kHz (four rotors near 4000 rpm, board time wrapping past 2^32 us 2 s in) with
    faults between its frames, each ending in the delimiter as a line glitch does: random bytes, frames
    cut short, bit flips, frames with a valid CRC but a wrong version, type or length, and CRC-valid
    frames with absurd counts or timestamps. Returns the bytes, the intact frames, the faults by kind."""
    rng = random.Random(seed)
    t_us = (1 << 32) - 2_000_000
    counts = [rng.randrange(-(2**31), 2**31) for _ in range(4)]
    speed = [4000.0 + rng.uniform(-30, 30) for _ in range(4)]
    seq = 0
    out = bytearray()
    intact: list[Frame] = []
    faults = {"garbage": 0, "cut": 0, "flip": 0, "fields": 0, "absurd": 0}
    while len(out) < n_bytes:
        t_us = (t_us + 1_000_000 // RATE_HZ) & 0xFFFF_FFFF
        for i in range(4):
            counts[i] = ((counts[i] + round(speed[i] / 60.0 * COUNTS_PER_REV / RATE_HZ) + 2**31) % 2**32) - 2**31
        frame = Frame(seq & 0xFFFF, t_us, Counts((counts[0], counts[1], counts[2], counts[3])))
        seq += 1
        out += encode_frame(frame)
        intact.append(frame)
        if rng.random() > 0.3:
            continue
        kind = rng.choice(list(faults))
        faults[kind] += 1
        wire = encode_frame(Frame(seq & 0xFFFF, t_us, Counts((counts[0], counts[1], counts[2], counts[3]))))
        if kind == "garbage":
            out += bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 120))) + b"\x00"
        elif kind == "cut":
            out += wire[: rng.randrange(1, len(wire) - 1)] + b"\x00"
        elif kind == "flip":
            bad = bytearray(wire[:-1])
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
            out += bytes(bad).replace(b"\x00", b"\x01") + b"\x00"  # a flip to zero would only split the frame
        elif kind == "fields":
            payload = bytearray(encode_payload(Frame(seq & 0xFFFF, t_us, Counts((0, 0, 0, 0)))))
            which = rng.randrange(3)
            if which == 0:
                payload[0] = rng.choice([0, 2, 7, 255])  # version
            elif which == 1:
                payload[1] = rng.choice([0, 9, 0x20, 255])  # type
            else:
                payload = payload[: rng.randrange(4, len(payload) - 3)] + payload[-2:]  # length
            out += _reframe(bytes(payload))
        else:  # absurd: a CRC-valid counts frame from a corrupted board, then the real stream goes on
            jump_t = rng.choice([10_000_000, -5_000_000, 1 << 31])
            jump_c = rng.choice([0, 1 << 30, -(1 << 29)])
            bogus = Frame(
                seq & 0xFFFF,
                (t_us + (jump_t if jump_c == 0 else 500)) & 0xFFFF_FFFF,
                Counts(_wrapped(counts, jump_c)),
            )
            out += encode_frame(bogus)
            seq += 1
    return bytes(out), intact, faults


@dataclass
class SoakTotals:
    rounds: int = 0
    bytes_fuzzed: int = 0
    frames_intact: int = 0
    frames_recovered: int = 0
    bad_counted: int = 0
    bad_sent: int = 0
    false_detections: int = 0
    replugs: int = 0
    replugs_recovered: int = 0
    worst_recovery_s: float = 0.0
    kills: int = 0
    kills_survived: int = 0
    events_reported: int = 0
    events_lost: int = 0
    integrity_failures: int = 0
    api_cases: int = 0
    server_errors: int = 0
    stranger_puts: int = 0
    stranger_puts_received: int = 0
    notes: list[str] = field(default_factory=list)


def soak_serial(totals: SoakTotals, seed: int, n_bytes: int) -> None:
    data, intact, faults = damaged_stream(seed, n_bytes)
    pipe = EncoderPipeline(RotorResidualDetector())
    results = pipe.feed(data)
    wanted = set(intact)
    totals.bytes_fuzzed += len(data)
    totals.frames_intact += len(intact)
    totals.frames_recovered += sum(1 for r in results if r.frame in wanted)
    totals.bad_sent += faults["garbage"] + faults["cut"] + faults["flip"] + faults["fields"]
    totals.bad_counted += pipe.decoder.stats.errors
    totals.false_detections += sum(1 for r in results if r.event is not None)


# --- a HIL flight with replugs, REST fuzzing and a stranger on the bus -----------------------------


def soak_flight(totals: SoakTotals, workdir: Path) -> None:
    import zenoh

    api_port, zport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    sim = subprocess.Popen(
        [*CLI, "sim", "--quiet", "--api-port", str(api_port), "--zenoh-listen", endpoint, "--viewer", "none",
         "--replug-every", "0.15", "--replug-down", "0.1"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=workdir,
    )  # fmt: skip
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # the service's REST API is up: the flight is under way
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{api_port}/health", timeout=1).close()
            break
        except OSError:
            time.sleep(0.3)
    stranger = zenoh.open(conf)
    seen: list[str] = []
    # A dashboard as the docs tell a lab to attach one: a Zenoh client of the station, so that what it
    # hears passes the station's access control (peers also meet one another directly).
    conf.insert_json5("mode", '"client"')
    watcher = zenoh.open(conf)
    sub = watcher.declare_subscriber("tombo/tombo1/detector/event", lambda s: seen.append(s.payload.to_string()))
    fuzz = subprocess.run(
        [str(Path(sys.executable).parent / "schemathesis"), "run", f"http://127.0.0.1:{api_port}/openapi.json",
         "--checks", "not_a_server_error", "--max-examples", "30", "--exclude-path", "/stream",
         # /health answers 503 by design while the board is unplugged (a load balancer's "not ready")
         "--exclude-path", "/health", "--request-timeout", "10"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    for _ in range(50):
        stranger.put("tombo/tombo1/detector/event", json.dumps({"v": 1, "fake": True}))
        totals.stranger_puts += 1
        time.sleep(0.02)
    out, _ = sim.communicate(timeout=240)
    sub.undeclare()
    watcher.close()
    stranger.close()
    totals.stranger_puts_received += sum(1 for s in seen if '"fake"' in s)
    cases = [line for line in fuzz.stdout.splitlines() if "generated" in line]
    if cases:
        numbers = [int(w) for w in cases[-1].replace(",", " ").split() if w.isdigit()]
        totals.api_cases += numbers[0] if numbers else 0
    if fuzz.returncode != 0:
        totals.server_errors += max(1, fuzz.stdout.count("Server error"))
        totals.notes.append("schemathesis: " + fuzz.stdout[-600:])
    for line in out.splitlines():
        if "unplugged" in line and "times" in line:
            words = line.replace(",", " ").split()
            n = int(words[words.index("unplugged") + 1])
            done = int(words[words.index("reconnected") + 1])
            totals.replugs += n
            totals.replugs_recovered += done
            if "worst" in words:
                totals.worst_recovery_s = max(totals.worst_recovery_s, int(words[words.index("worst") + 1]) / 1e3)


# --- kill -9 of the service ----------------------------------------------------------------------


def reported_events(api_port: int) -> list[dict[str, object]] | None:
    """The events a running service's REST API reports (None while it is not answering)."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{api_port}/events?limit=1000", timeout=1.0) as r:
            return list(json.loads(r.read())["events"])
    except OSError:
        return None


def soak_kills(totals: SoakTotals, workdir: Path, kills: int, seed: int) -> None:
    rng = random.Random(seed)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        mav_port = s.getsockname()[1]
    drone = subprocess.Popen([*CLI, "emulate", "drone", "--udp", str(mav_port), "--log-level", "WARNING"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    board = subprocess.Popen([*CLI, "emulate", "encoder", "--profile", "collision", "--rate", "200", "--duration",
                              "3600"], stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert board.stdout is not None
    pty = json.loads(board.stdout.readline())["encoder_board"]
    store = workdir / "gs.sqlite"
    reported: dict[int, tuple[float, int]] = {}
    try:
        for _ in range(kills):
            api_port = free_port()
            run = subprocess.Popen(
                [*CLI, "run", "--serial", pty, "--mavlink", f"udpin://0.0.0.0:{mav_port}", "--store", str(store),
                 "--api-port", str(api_port), "--no-bus", "--viewer", "none", "--no-preflight", "--mission",
                 str(HOVER_MISSION)],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
            before = len(reported)
            deadline = time.monotonic() + 40
            while time.monotonic() < deadline and len(reported) == before:
                for e in reported_events(api_port) or []:
                    reported[int(str(e["id"]))] = (float(str(e["t_s"])), int(str(e["propeller"])))
                time.sleep(0.1)
            time.sleep(rng.uniform(0.0, 2.0))
            os.kill(run.pid, signal.SIGKILL)
            run.wait(10)
            totals.kills += 1
            with sqlite3.connect(store) as db:
                ok = db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
                stored = {i: (t, p) for i, t, p in db.execute("SELECT id, t_s, propeller FROM events")}
            lost = sum(1 for i, e in reported.items() if stored.get(i) != e)
            totals.integrity_failures += 0 if ok else 1
            totals.kills_survived += 1 if ok and lost == 0 and len(reported) > before else 0
        totals.events_reported += len(reported)
        with sqlite3.connect(store) as db:
            stored = {i: (t, p) for i, t, p in db.execute("SELECT id, t_s, propeller FROM events")}
        totals.events_lost += sum(1 for i, e in reported.items() if stored.get(i) != e)
    finally:
        for proc in (drone, board):
            proc.terminate()
            proc.wait(10)
        board.stdout.close()


def table(t: SoakTotals, wall_s: float) -> str:
    def mark(ok: bool) -> str:
        return "ok" if ok else "FAIL"

    rows = [
        f"Soak: {t.rounds} rounds in {wall_s / 60:.1f} min",
        f"{'what':<34} {'count':>12}  result",
        f"{'bytes fuzzed (serial)':<34} {t.bytes_fuzzed:>12}",
        f"{'intact frames recovered':<34} {f'{t.frames_recovered}/{t.frames_intact}':>12}  "
        f"{mark(t.frames_recovered == t.frames_intact)}",
        f"{'damaged frames counted':<34} {f'{t.bad_counted}/{t.bad_sent}':>12}  "
        f"{mark(t.bad_counted >= t.bad_sent * 0.99)}",
        f"{'false detections on bad bytes':<34} {t.false_detections:>12}  {mark(t.false_detections == 0)}",
        f"{'board replugs in flight':<34} {f'{t.replugs_recovered}/{t.replugs}':>12}  "
        f"{mark(t.replugs_recovered == t.replugs and t.worst_recovery_s <= 0.5)} "
        f"(worst {t.worst_recovery_s * 1e3:.0f} ms after the device came back)",
        f"{'kill -9 of the service survived':<34} {f'{t.kills_survived}/{t.kills}':>12}  "
        f"{mark(t.kills_survived == t.kills and t.integrity_failures == 0)}",
        f"{'events lost (of those reported)':<34} {f'{t.events_lost}/{t.events_reported}':>12}  "
        f"{mark(t.events_lost == 0)}",
        f"{'REST server errors':<34} {f'{t.server_errors} in {t.api_cases}':>12}  {mark(t.server_errors == 0)}",
        f"{'strangers fake detections refused':<34} "
        f"{f'{t.stranger_puts - t.stranger_puts_received}/{t.stranger_puts}':>12}  "
        f"{mark(t.stranger_puts_received == 0)}",
    ]
    return "\n".join(rows + t.notes)


def run(minutes: float, serial_bytes: int = 10_000_000, kills_per_round: int = 20, seed: int = 0) -> str:
    totals = SoakTotals()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="tombo-soak-") as tmp:
        while True:
            k = totals.rounds
            work = Path(tmp) / f"round{k}"
            work.mkdir()
            print(f"round {k + 1}: serial fuzz ({serial_bytes} bytes)", file=sys.stderr, flush=True)
            soak_serial(totals, seed + k, serial_bytes)
            print(f"round {k + 1}: HIL flight with replugs, REST fuzz and a stranger", file=sys.stderr, flush=True)
            soak_flight(totals, work)
            print(f"round {k + 1}: {kills_per_round} kills of the service", file=sys.stderr, flush=True)
            soak_kills(totals, work, kills_per_round, seed + k)
            totals.rounds += 1
            if time.monotonic() - t0 >= minutes * 60.0:
                break
    return table(totals, time.monotonic() - t0)


# --- tombo-gs bench soak ------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=10.0, help="rounds until this many minutes (default 10)")
    p.add_argument("--serial-bytes", type=int, default=10_000_000, help="damaged bytes per round (default 1e7)")
    p.add_argument("--kills", type=int, default=20, help="kill -9 of the service per round (default 20)")


def main(args: argparse.Namespace, cfg: Config) -> int:
    text = run(args.minutes, args.serial_bytes, args.kills)
    print(text)
    return 0 if "FAIL" not in text else 1
