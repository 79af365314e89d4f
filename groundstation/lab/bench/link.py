"""Link benchmark: frames from the emulated board in another process, through a real pty, into the service.

Prints frames sent / received / lost, the service's processing time per frame
(decode + speed + detect, p50/p99) and the service process's CPU share.
Targets (foundation issue): 0 lost, p99 <= 100 µs, <= 10 % of a core at 1 kHz.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from groundstation.config import Config
from groundstation.service import EncoderService


@dataclass
class LinkBenchResult:
    rate_hz: int
    duration_s: float
    frames_sent: int
    frames_received: int
    frames_lost: int
    bad_frames: int
    p50_us: float
    p99_us: float
    max_us: float
    cpu_share: float
    bus: bool = False
    api_requests: int = 0

    def render(self) -> str:
        extras = ["Zenoh bus publishing"] if self.bus else []
        if self.api_requests:
            extras.append(f"REST API served {self.api_requests} requests and stream events")
        return (
            f"link bench: {self.rate_hz} Hz for {self.duration_s:.0f} s through a pty"
            + (f" ({', '.join(extras)})" if extras else "")
            + "\n"
            f"  frames sent {self.frames_sent}, received {self.frames_received}, lost {self.frames_lost}, "
            f"bad {self.bad_frames}\n"
            f"  decode+speed+detect per frame: p50 {self.p50_us:.1f} µs, p99 {self.p99_us:.1f} µs, "
            f"max {self.max_us:.0f} µs\n"
            f"  service CPU: {self.cpu_share * 100:.1f} % of one core"
        )

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


class EncoderStatus:
    """The REST API's view of an encoder-only service (``groundstation.io.api.Controlled``): reads work,
    the detector can be retuned, flight commands are refused (there is no autopilot in this bench)."""

    def __init__(self, service: EncoderService) -> None:
        self.service = service

    def status(self) -> dict[str, object]:
        s = self.service
        return {
            "encoder_link": s.link.stats.as_dict(),
            "decoder": s.pipeline.decoder.stats.as_dict(),
            "detector": s.pipeline.detector.name,
            "detections": len(s.stats.events),
        }

    def health(self) -> dict[str, object]:
        connected = bool(self.service.link.stats.connected)
        return {"ok": connected, "checks": {"encoder_link": {"ok": connected, "detail": self.service.link.url}}}

    def events(self, since_id: int, limit: int) -> list[dict[str, object]]:
        items = [{"id": k + 1, **e.as_dict()} for k, e in enumerate(self.service.stats.events)]
        return [e for e in items if int(e["id"]) > since_id][:limit]

    def collision_map(self) -> list[dict[str, object]]:
        return []

    def detector_config(self) -> dict[str, object]:
        det = self.service.pipeline.detector
        return {"detector": det.name, **det.config()}

    def set_detector_config(self, values: dict[str, float]) -> dict[str, object]:
        self.service.pipeline.detector.reconfigure(**values)
        return self.detector_config()

    def set_mission(self, waypoints_enu: list[list[float]]) -> None:
        raise RuntimeError("no autopilot in the link bench")

    async def command(self, name: str) -> None:
        raise RuntimeError("no autopilot in the link bench")


#: A dashboard and a script at once, from another process: /status at 20 Hz and the state stream.
API_CLIENT = r"""
import sys, threading, time, httpx
base, seconds = sys.argv[1], float(sys.argv[2])
count = [0]
def stream():
    with httpx.stream("GET", base + "/stream", params={"rate_hz": 20, "max_s": seconds}, timeout=seconds + 10) as r:
        for line in r.iter_lines():
            if line.startswith("event:"):
                count[0] += 1
t = threading.Thread(target=stream); t.start()
end = time.monotonic() + seconds
with httpx.Client(base_url=base, timeout=5) as c:
    while time.monotonic() < end:
        c.get("/status"); count[0] += 1
        time.sleep(0.05)
t.join()
print(count[0])
"""


def run_link_bench(
    cfg: Config, duration_s: float = 60.0, rate_hz: int = 1000, bus: bool = False, api: bool = False
) -> LinkBenchResult:
    with tempfile.TemporaryDirectory(prefix="tombo-bench-") as tmp:
        link = Path(tmp) / "board"
        cmd = [
            sys.executable, "-m", "groundstation.cli", "emulate", "encoder",
            "--rate", str(rate_hz), "--profile", "collision", "--duration", str(duration_s),
            "--link", str(link), "--log-level", "WARNING",
        ]  # fmt: skip
        board = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        assert board.stdout is not None
        first = json.loads(board.stdout.readline())
        sinks = []
        zbus = None
        if bus:
            import socket

            from groundstation.io.bus import Bus, BusConfig, BusSink

            with socket.socket() as probe:
                probe.bind(("127.0.0.1", 0))
                port = probe.getsockname()[1]
            zbus = Bus(cfg.vehicle_id, BusConfig(listen=[f"tcp/127.0.0.1:{port}"]))
            sinks.append(BusSink(zbus))
        service = EncoderService(cfg.replace(serial=first["encoder_board"]), sinks, keep_timings=True)

        api_requests = 0

        async def go() -> tuple[float, float]:
            nonlocal api_requests
            stop = asyncio.Event()
            cpu0, wall0 = _cpu_s(), time.monotonic()
            loop = asyncio.get_running_loop()
            server = client = None
            if api:
                server, client = await _start_api(service, duration_s)

            async def stop_after_board() -> None:
                await loop.run_in_executor(None, board.wait)
                await asyncio.sleep(0.3)  # drain what is still in the pty
                stop.set()

            waiter = asyncio.create_task(stop_after_board())
            await service.run(stop)
            await waiter
            used = _cpu_s() - cpu0, time.monotonic() - wall0
            if server is not None and client is not None:
                out_, _ = await loop.run_in_executor(None, client.communicate)
                api_requests = int(out_.strip() or 0)
                from groundstation.rest import stop_api

                await stop_api(server)
            return used

        cpu, wall = asyncio.run(go())
        out = board.stdout.read()
        board.stdout.close()
        if zbus is not None:
            zbus.close()
    stats = json.loads(out.strip().splitlines()[-1])["stats"]
    ns = np.asarray(service.stats.frame_ns, dtype=float) / 1000.0
    dec = service.pipeline.decoder.stats
    # Count from the first frame the service saw (pyserial flushes what arrived before the port was open)
    # to the last one the board wrote; everything in between that did not arrive is lost.
    last = service.last_seq
    received = dec.frames
    tail = 0 if last is None else (stats["last_seq"] - last) & 0xFFFF
    expected = received + dec.frames_lost + tail
    return LinkBenchResult(
        rate_hz=rate_hz,
        duration_s=duration_s,
        frames_sent=expected,
        frames_received=received,
        frames_lost=expected - received,
        bad_frames=dec.errors,
        p50_us=float(np.percentile(ns, 50)) if ns.size else float("nan"),
        p99_us=float(np.percentile(ns, 99)) if ns.size else float("nan"),
        max_us=float(ns.max()) if ns.size else float("nan"),
        cpu_share=cpu / wall,
        bus=bus,
        api_requests=api_requests,
    )


async def _start_api(service: EncoderService, duration_s: float):
    """uvicorn in this loop, serving the service; a client process polls it for the whole run."""
    import socket

    import uvicorn

    from groundstation.io.api import create_app

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    app = create_app(EncoderStatus(service), "bench-token")  # type: ignore[arg-type]  # serves /status only
    from groundstation.rest import embedded_server

    server = embedded_server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    task = asyncio.get_running_loop().create_task(server.serve())
    while not server.started:
        await asyncio.sleep(0.02)
    client = subprocess.Popen(
        [sys.executable, "-c", API_CLIENT, f"http://127.0.0.1:{port}", str(max(1.0, duration_s - 1.0))],
        stdout=subprocess.PIPE,
        text=True,
    )
    return (server, task), client


# --- tombo-gs bench link ------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=60.0, help="seconds to stream (default 60)")
    p.add_argument("--rate", type=int, default=1000, help="frame rate in Hz (default 1000)")
    p.add_argument("--json", action="store_true", help="also print the figures as JSON")
    p.add_argument("--bus", action="store_true", help="with the Zenoh bus publishing every window and detection")
    p.add_argument("--api", action="store_true", help="with the REST API serving /status at 20 Hz and /stream")


def main(args: argparse.Namespace, cfg: Config) -> int:
    result = run_link_bench(cfg, duration_s=args.duration, rate_hz=args.rate, bus=args.bus, api=args.api)
    print(result.render())
    if args.json:
        print(json.dumps(result.as_dict()))
    return 0
