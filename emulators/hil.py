"""The emulated vehicle of a HIL session, run as its own process: PX4 and the encoder board on one physics.

The service reaches it only the way it reaches hardware: MAVLink over UDP and the board on a pty. The
board shares the process with the drone because on the real vehicle it is wired to the same rotors: it
samples their angles on the simulation clock, so the encoder frames and the MAVLink stream agree in
flight time whatever the host's load. Nothing here shares memory, a GIL or a clock with the service.

The parent talks to it in JSON lines: on stdout ``{"vehicle": ...}`` once the UDP socket and the pty
are up, ``{"clock": ...}`` once a wall second, and ``{"truth": ...}`` (what really happened: collisions,
strikes on each obstacle, final position, crash, clock) after the stop. It stops on SIGTERM or when its
stdin closes (the parent died or finished); SIGINT is left to the parent, which lands or holds the
vehicle first, as beside a real drone.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
from typing import Any

from emulators.encoder_board import PhysicsClockedBoard, PtyPort
from emulators.px4 import PX4Emulator, px4_params, set_params
from emulators.scenario import collisions, load, release_bars
from groundstation.core.frames import ned_to_enu

log = logging.getLogger("tombo.emulator.vehicle")


def _emit(kind: str, body: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps({kind: body}) + "\n")
    sys.stdout.flush()


def _stop_when_stdin_closes(emu: PX4Emulator) -> None:
    def watch() -> None:
        try:  # os.read, not sys.stdin: a daemon thread blocked in a buffered read aborts the interpreter's exit
            while os.read(0, 4096):
                pass
        except OSError:
            pass
        emu.stop_soon()

    threading.Thread(target=watch, name="stdin-watch", daemon=True).start()


def serve(scenario: str | None, udp_port: int, link: str, px4_param: list[str] | None = None) -> int:
    sc = load(scenario, hil=True)
    flight = sc.make_flight()
    emu = PX4Emulator(flight=flight, target_port=udp_port)
    params = px4_params()
    set_params(params, px4_param or [])
    emu.core.load_params(params)
    board = PhysicsClockedBoard(flight, PtyPort(link), rate_hz=sc.rate_hz, ppr=sc.ppr)
    board.start()
    bars = [spec.bar for spec in sc.bars]
    strikes_seen = [0] * len(flight.vehicle.props)
    obstacle_strikes: list[tuple[float, int]] = []  # (flight time, index of the bar struck)

    def world_events(core: Any) -> None:
        release_bars(sc.bars, core.t_s, flight.state.p, flight.state.v)
        for i, prop in enumerate(flight.vehicle.props):
            if len(prop.impact_times) > strikes_seen[i]:
                strikes_seen[i] = len(prop.impact_times)
                hit = flight.vehicle.disc_hits[i]
                if hit is not None and any(hit.source is b for b in bars):
                    obstacle_strikes.append(
                        (prop.impact_times[-1], next(k for k, b in enumerate(bars) if b is hit.source))
                    )
        board.on_physics_step(core.t_s)

    emu.hooks.append(world_events)
    emu.clock_listeners.append(lambda t_s, rtf: _emit("clock", {"t_s": round(t_s, 3), "rtf": round(rtf, 3)}))
    signal.signal(signal.SIGTERM, lambda *_: emu.stop_soon())
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _stop_when_stdin_closes(emu)
    _emit(
        "vehicle",
        {
            "scenario": sc.name,
            "mavlink": f"udp://127.0.0.1:{emu.port}",
            "sends_to": udp_port,
            "encoder_board": board.path,
            "boot_t_us": board.sim.boot_t_us,
            "rate_hz": sc.rate_hz,
            "pid": os.getpid(),
        },
    )
    try:
        emu.run()
    finally:
        board.stop()
        emu.sock.close()
        _emit(
            "truth",
            {
                "collisions": [[t, p] for t, p in collisions(flight)],
                "obstacle_strikes": [[t, k] for t, k in obstacle_strikes],
                "final_position_enu": [float(v) for v in ned_to_enu(flight.state.p)],
                "crashed": bool(any(getattr(p, "broken", False) for p in flight.vehicle.props)),
                "frames_written": board.stats.frames_written,
                "t_s": flight.t_s,
                "clock": emu.clock.as_dict(),
            },
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m emulators.hil", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", help="scenario TOML (default: the built-in HIL scenario)")
    parser.add_argument("--udp", type=int, required=True, help="send MAVLink to 127.0.0.1:PORT")
    parser.add_argument("--link", required=True, help="path of the board's pty symlink")
    parser.add_argument("--px4-param", action="append", metavar="NAME=VALUE")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return serve(args.scenario, args.udp, args.link, args.px4_param)


if __name__ == "__main__":
    raise SystemExit(main())
