"""The emulated vehicle of a HIL session, run as its own process: PX4 and the encoder board on one physics.

The service reaches it only the way it reaches hardware: MAVLink over UDP and the board on a pty. The
board shares the process with the drone because on the real vehicle it is wired to the same rotors: it
samples their angles on the simulation clock, so the encoder frames and the MAVLink stream agree in
flight time whatever the host's load. Nothing here shares memory, a GIL or a clock with the service.

The parent talks to it in JSON lines: on stdout ``{"vehicle": ...}`` once the UDP socket and the pty
are up, ``{"clock": ...}`` once a wall second, ``{"fault": ...}`` as each injected fault happens (with
the monotonic time: one clock for every process on the machine), and ``{"truth": ...}`` (what really
happened: collisions, strikes on each obstacle, final position, crash, the commands PX4 received, clock)
after the stop. On stdin it takes faults to inject now, one JSON object a line (``{"fault": "freeze",
"for_s": 2}``: the kinds of ``emulators.scenario.FAULT_KINDS``). It stops on SIGTERM or when its stdin
closes (the parent died or finished); SIGINT is left to the parent, which lands or holds the vehicle
first, as beside a real drone.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20.common import MAV_PARAM_TYPE_INT32 as INT32

from emulators.encoder_board import PhysicsClockedBoard, PtyPort
from emulators.physics.retune import retuned_for_rotors
from emulators.px4 import PX4Emulator, px4_params, set_params
from emulators.scenario import FAULT_KINDS, FaultSpec, collisions, load, release_bars
from emulators.ulog import ULogWriter
from groundstation.core.frames import ned_to_enu

log = logging.getLogger("tombo.emulator.vehicle")


def _emit(kind: str, body: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps({kind: body}) + "\n")
    sys.stdout.flush()


def _stop_when_stdin_closes(emu: PX4Emulator, faults: Faults) -> None:
    """Faults from stdin, one JSON line each, until it closes; then stop."""

    def watch() -> None:
        buf = b""
        try:  # os.read, not sys.stdin: a daemon thread blocked in a buffered read aborts the interpreter's exit
            while data := os.read(0, 4096):
                buf += data
                *lines, buf = buf.split(b"\n")
                for line in lines:
                    if line.strip():
                        faults.request(line)
        except OSError:
            pass
        emu.stop_soon()

    threading.Thread(target=watch, name="stdin-watch", daemon=True).start()


class Faults:
    """Faults injected into the running vehicle: from the scenario's [[faults]] at their flight time, or
    from the parent's stdin at once. Each is applied on the physics thread (under the emulator's lock)
    and told to the parent with the monotonic time it took effect."""

    def __init__(self, emu: PX4Emulator, board: PhysicsClockedBoard, port: PtyPort, scheduled: list[FaultSpec]):
        self.emu, self.board, self.port = emu, board, port
        self.scheduled = sorted(scheduled, key=lambda f: f.at_s)
        self._requests: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._replug_at_s: float | None = None
        self.hover_since_s: float | None = None

    def request(self, line: bytes) -> None:
        try:
            body = json.loads(line)
            if body.get("fault") not in FAULT_KINDS:
                raise ValueError(f"unknown fault {body.get('fault')!r}; known: {', '.join(FAULT_KINDS)}")
        except (ValueError, AttributeError) as exc:
            log.error("fault request %r not understood: %s", line[:200], exc)
            return
        with self._lock:
            self._requests.append(body)

    def __call__(self, core: Any) -> None:
        t_s = core.t_s
        if self.hover_since_s is None and core.armed and -core.flight.state.p[2] > 0.5:
            self.hover_since_s = t_s
        with self._lock:
            now, self._requests = self._requests, []
        while self.scheduled:
            f = self.scheduled[0]
            if f.after_hover and self.hover_since_s is None:
                break
            start = f.at_s + ((self.hover_since_s or 0.0) if f.after_hover else 0.0)
            if t_s < start:
                break
            now.append(self.scheduled.pop(0).as_command())
        for body in now:
            self._apply(core, body)
        if self._replug_at_s is not None and t_s >= self._replug_at_s:
            self._replug_at_s = None
            self.port.open()
            _emit("fault", {"fault": "replugged", "t_s": round(t_s, 4), "mono": time.monotonic()})

    def _apply(self, core: Any, body: dict[str, Any]) -> None:
        mono = time.monotonic()  # before it takes effect: a mode change it causes is logged after this
        kind = body["fault"]
        for_s = float(body.get("for_s", math.inf))
        wall_s = for_s if math.isfinite(for_s) else 1e9
        if kind == "freeze":
            self.board.freeze(for_s)
        elif kind == "unplug":
            self.port.unplug()
            self._replug_at_s = core.t_s + for_s
        elif kind == "downlink":
            self.emu.mute(wall_s, downlink_only=True)
        elif kind == "uplink":
            self.emu.mute_uplink(wall_s)
        elif kind == "rc_takeover":
            core.rc_takeover("ALTCTL" if body.get("mode") == "altitude" else "POSCTL")
        elif kind == "battery":
            core.battery_drained = max(0.0, core.battery_remaining() + core.battery_drained - float(body["remaining"]))
        log.warning("fault injected at flight time %.3f s: %s", core.t_s, body)
        _emit("fault", {**body, "for_s": for_s if math.isfinite(for_s) else None, "t_s": round(core.t_s, 4),
                        "mono": mono})  # fmt: skip


class Replugs:
    """Fault injection: the board's USB cable pulled every ``every_s`` of flight time for ``down_s`` (the
    pty closed and its path gone), then plugged back (a new pty at the same path), as a loose connector
    does in flight. Each change is told to the parent with the wall time, to score the station's recovery."""

    def __init__(self, port: PtyPort, every_s: float, down_s: float, after_s: float) -> None:
        self.port, self.every_s, self.down_s = port, every_s, down_s
        self.next_s = after_s
        self.up_at_s: float | None = None

    def __call__(self, t_s: float) -> None:
        if self.every_s <= 0.0:
            return
        if self.up_at_s is None and t_s >= self.next_s:
            self.port.unplug()
            self.up_at_s = t_s + self.down_s
            _emit("replug", {"phase": "down", "t_s": round(t_s, 4), "wall": time.time()})
        elif self.up_at_s is not None and t_s >= self.up_at_s:
            self.port.open()
            self.up_at_s = None
            self.next_s = t_s + self.every_s
            _emit("replug", {"phase": "up", "t_s": round(t_s, 4), "wall": time.time()})


@dataclass(frozen=True)
class VehicleVariant:
    """Another vehicle than the scenario's and another link than UDP on one machine: the rotors' inertia
    and KV, the ESCs' protocol, and how late (and how often) what PX4 sends arrives."""

    rotor_inertia_scale: float = 1.0
    motor_kv_scale: float = 1.0
    esc: str = "dshot"
    link_delay_s: float = 0.0
    link_jitter_s: float = 0.0
    max_output_hz: float = 0.0  # 0: the motor outputs at the rate the station asks

    def args(self) -> list[str]:
        """The flags of ``python -m emulators.hil`` that make this variant."""
        return [
            "--rotor-inertia-scale", str(self.rotor_inertia_scale), "--motor-kv-scale", str(self.motor_kv_scale),
            "--esc", self.esc, "--link-delay-ms", str(self.link_delay_s * 1e3),
            "--link-jitter-ms", str(self.link_jitter_s * 1e3), "--link-rate-hz", str(self.max_output_hz),
        ]  # fmt: skip


def serve(
    scenario: str | None,
    udp_port: int,
    link: str,
    px4_param: list[str] | None = None,
    replug: tuple[float, float, float] = (0.0, 0.3, 3.0),
    truth_file: str | None = None,
    index_wired: bool = True,
    variant: VehicleVariant | None = None,
    ulog_file: str | None = None,
) -> int:
    sc = load(scenario, hil=True)
    v = variant or VehicleVariant()
    sc.vehicle = retuned_for_rotors(
        replace(sc.vehicle, rotor_inertia_scale=v.rotor_inertia_scale, motor_kv_scale=v.motor_kv_scale)
    )
    flight = sc.make_flight()
    emu = PX4Emulator(
        flight=flight, target_port=udp_port, link_delay_s=v.link_delay_s, link_jitter_s=v.link_jitter_s,
        jitter_seed=sc.seed,
    )  # fmt: skip
    emu.core.max_output_hz = v.max_output_hz
    params = px4_params()
    if v.esc == "pwm":
        params["DSHOT_CONFIG"].value = 0  # what selects PWM ESCs on PX4 (--px4-param may still set it)
    # The scenario's speed limit is the vehicle's: PX4's MPC_XY_VEL_MAX (loading the parameters below
    # applies it to the controller). Before, the default 2 m/s replaced the scenario's 0.5 m/s, and the
    # HIL flights met the heavy bar four times faster than the lock-step ones. --px4-param still wins.
    params["MPC_XY_VEL_MAX"].value = sc.max_speed_mps
    set_params(params, px4_param or [])
    emu.core.load_params(params)
    port = PtyPort(link)
    board = PhysicsClockedBoard(flight, port, rate_hz=sc.rate_hz, ppr=sc.ppr, index_wired=index_wired)
    board.start()
    replugs = Replugs(port, *replug)
    faults = Faults(emu, board, port, sc.faults)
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
        replugs(core.t_s)
        faults(core)
        board.on_physics_step(core.t_s)

    emu.hooks.append(world_events)
    ulog = None
    if ulog_file:  # what PX4 would log of its motor outputs, at its logger's default 100 Hz
        core = emu.core
        ulog = ULogWriter(
            ulog_file, int(core.t_s * 1e6), {name: (p.value, p.kind == INT32) for name, p in core.params.items()}
        )
        next_log = [0.0]

        def log_outputs(core: Any) -> None:
            if core.t_s >= next_log[0]:
                next_log[0] = core.t_s + 0.01
                ulog.actuator_outputs(int(core.t_s * 1e6), core.motor_outputs())

        emu.hooks.append(log_outputs)
    emu.clock_listeners.append(lambda t_s, rtf: _emit("clock", {"t_s": round(t_s, 3), "rtf": round(rtf, 3)}))
    signal.signal(signal.SIGTERM, lambda *_: emu.stop_soon())
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _stop_when_stdin_closes(emu, faults)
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
        if ulog is not None:
            ulog.close()
            if ulog.failed:
                log.warning("PX4's log %s stopped: %s (the flight went on)", ulog_file, ulog.failed)
        collisions_truth = [[t, p] for t, p in collisions(flight)]
        truth = {
            "collisions": collisions_truth,
            "obstacle_strikes": [[t, k] for t, k in obstacle_strikes],
            # every strike before the episodes are merged: (flight time, propeller 1..4)
            "strikes": sorted([t, i + 1] for i, prop in enumerate(flight.vehicle.props) for t in prop.impact_times),
            "final_position_enu": [float(v) for v in ned_to_enu(flight.state.p)],
            "crashed": bool(any(getattr(p, "broken", False) for p in flight.vehicle.props)),
            "frames_written": board.stats.frames_written,
            "t_s": flight.t_s,
            "clock": emu.clock.as_dict(),
            # every command PX4 took: (monotonic s, MAV_CMD, param2, param3); SET_MODE as DO_SET_MODE
            "commands": [list(c) for c in emu.core.commands_rx],
            "events": emu.core.events,
            "modes": [list(m) for m in emu.core.mode_log],
            "arm_requests": emu.core.arm_requests,
        }
        if truth_file:  # kept with the flight, and read by the parent if the pipe lost the line
            tmp = Path(truth_file).with_suffix(".tmp")
            tmp.write_text(json.dumps(truth))
            tmp.replace(truth_file)
        log.info("stopped at flight time %.2f s; %d collisions", flight.t_s, len(collisions_truth))
        _emit("truth", truth)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m emulators.hil", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", help="scenario TOML (default: the built-in HIL scenario)")
    parser.add_argument("--udp", type=int, required=True, help="send MAVLink to 127.0.0.1:PORT")
    parser.add_argument("--link", required=True, help="path of the board's pty symlink")
    parser.add_argument("--px4-param", action="append", metavar="NAME=VALUE")
    parser.add_argument("--replug-every", type=float, default=0.0, metavar="S", help="unplug the board every S s")
    parser.add_argument("--replug-down", type=float, default=0.3, metavar="S", help="for S s (default 0.3)")
    parser.add_argument("--replug-after", type=float, default=3.0, metavar="S", help="the first at S s (default 3)")
    parser.add_argument("--truth", metavar="FILE", help="also write the record of the flight here at the end")
    parser.add_argument("--no-index", action="store_true", help="a board without encoder index channels")
    parser.add_argument("--rotor-inertia-scale", type=float, default=1.0, help="motor rotor + propeller inertia, x")
    parser.add_argument("--motor-kv-scale", type=float, default=1.0, help="the motors' KV, x")
    parser.add_argument("--esc", choices=("dshot", "pwm"), default="dshot", help="the ESCs' protocol")
    parser.add_argument("--link-delay-ms", type=float, default=0.0, help="what PX4 sends arrives this much later")
    parser.add_argument("--link-jitter-ms", type=float, default=0.0, help="+- this much (uniform, in order)")
    parser.add_argument("--link-rate-hz", type=float, default=0.0, help="motor outputs at most this often (0: any)")
    parser.add_argument("--ulog", metavar="FILE", help="write PX4's log of its motor outputs here (ULog)")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return serve(
        args.scenario,
        args.udp,
        args.link,
        args.px4_param,
        (args.replug_every, args.replug_down, args.replug_after),
        args.truth,
        index_wired=not args.no_index,
        variant=VehicleVariant(
            args.rotor_inertia_scale, args.motor_kv_scale, args.esc, args.link_delay_ms / 1e3,
            args.link_jitter_ms / 1e3, args.link_rate_hz,
        ),
        ulog_file=args.ulog,
    )  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
