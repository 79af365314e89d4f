"""``tombo-gs emulate``: one emulator on its own, the encoder board on a pty or TCP, or the PX4-compatible drone
on UDP."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import tempfile
from pathlib import Path

from groundstation.cli.options import add_common, build_config
from groundstation.core.errors import ConfigError


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("emulate", help="run one emulator on its own")
    esub = p.add_subparsers(dest="device", metavar="DEVICE", required=True)
    e = esub.add_parser("encoder", help="emulated ESP32 encoder board on a pty or TCP")
    add_common(e)
    e.add_argument("--rate", type=int, default=50, help="frame rate in Hz (default 50, up to 5000)")
    e.add_argument("--ppr", type=int, default=2048, help="AMT10E3 PPR (DIP setting, 48..2048; default 2048)")
    e.add_argument("--profile", default="collision", help="hover | collision | seed-hover | arming (default collision)")
    e.add_argument(
        "--duration",
        type=float,
        help="seconds to run (default: until stopped; the profile's script plays once, then its last speeds hold)",
    )
    e.add_argument("--tcp", type=int, metavar="PORT", help="serve on socket://127.0.0.1:PORT instead of a pty")
    e.add_argument("--link", metavar="PATH", help="stable symlink to the pty that survives unplug/replug")
    e.add_argument("--drop", type=float, default=0.0, help="probability of dropping each frame")
    e.add_argument("--corrupt", type=float, default=0.0, help="probability of flipping a bit in each frame")
    e.add_argument("--stall", metavar="T:D", help="send nothing from T for D seconds")
    e.add_argument(
        "--freeze-at",
        type=float,
        metavar="S",
        help="hang at S s: no frames and no answers, the port left open (a hung ESP32 behind its USB bridge)",
    )
    e.add_argument("--freeze-for", type=float, metavar="S", help="with --freeze-at: for S s (default: for good)")
    e.add_argument("--disconnect", metavar="T:D", help="unplug at T for D seconds, then come back")
    e.add_argument("--speed", type=float, default=1.0, help="time factor (2 = twice real time)")
    e.add_argument("--seed", type=int, default=0, help="random seed (encoder phase, jitter, faults)")
    e.add_argument("--no-index", action="store_true", help="no index channels wired (a board before INDEX frames)")
    e.set_defaults(func=cmd_emulate_encoder)

    e = esub.add_parser("drone", help="PX4-compatible MAVLink vehicle with flight physics (UDP, like PX4 SITL)")
    add_common(e)
    e.add_argument("--udp", type=int, default=14540, help="send to 127.0.0.1:PORT, as PX4 SITL does (default 14540)")
    e.add_argument("--bind-port", type=int, default=0, help="local UDP port (default: any free one)")
    e.add_argument("--props", default="tombo", help="tombo | rigid (default tombo)")
    e.add_argument("--l1", choices=["on", "off"], default="on", help="L1 adaptive augmentation (default on)")
    e.add_argument("--speed", type=float, default=1.0, help="time factor (2 = twice real time)")
    e.add_argument("--duration", type=float, help="stop after this many emulated seconds")
    e.add_argument(
        "--deny-arm", action="store_true", help="refuse every arm command (as PX4 does when a preflight check fails)"
    )
    e.add_argument(
        "--px4-defaults",
        action="store_true",
        help="serve stock PX4 parameters (a freshly flashed Pixhawk), not the Tombo arena airframe's",
    )
    e.add_argument(
        "--px4-param", action="append", metavar="NAME=VALUE", help="set a PX4 parameter at start, e.g. COM_OF_LOSS_T=60"
    )
    e.add_argument(
        "--setpoint-trace",
        metavar="FILE",
        help="at exit, write every position setpoint received (flight time, sender's time_boot_ms) as JSON",
    )
    e.add_argument(
        "--rc-takeover-at",
        type=float,
        metavar="S",
        help="the pilot flips the RC mode switch at S s of flight: PX4 leaves offboard (or any mode) for --rc-mode",
    )
    e.add_argument(
        "--rc-mode", choices=["position", "altitude"], default="position", help="the RC switch's mode (position)"
    )
    e.add_argument(
        "--link-delay-ms",
        type=float,
        default=0.0,
        help="what the vehicle sends leaves this much later (a companion link; default 0, like UDP on one machine)",
    )
    e.add_argument("--esc", choices=("dshot", "pwm"), default="dshot", help="the ESCs' protocol (DSHOT_CONFIG)")
    e.add_argument("--rotor-inertia-scale", type=float, default=1.0, help="motor rotor + propeller inertia, x")
    e.add_argument("--motor-kv-scale", type=float, default=1.0, help="the motors' KV, x")
    e.set_defaults(func=cmd_emulate_drone)


def _pair(text: str | None, flag: str) -> tuple[float, float] | None:
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        return float(a), float(b) if sep else 1.0
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: expected START_S:DURATION_S") from None


def cmd_emulate_encoder(args: argparse.Namespace) -> int:
    from emulators.encoder_board import (
        BoardSim,
        EncoderBoardServer,
        FaultPlan,
        ProfileAngles,
        PtyPort,
        TcpPort,
        make_profile,
    )

    build_config(args)
    try:
        profile = make_profile(args.profile, args.duration)
        sim = BoardSim(
            ProfileAngles(profile, seed=args.seed),
            rate_hz=args.rate,
            ppr=args.ppr,
            seed=args.seed,
            index_wired=not args.no_index,
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    stall = _pair(args.stall, "--stall")
    if args.freeze_at is not None:
        if stall is not None:
            raise ConfigError("--freeze-at and --stall both stop the board's frames: give one")
        stall = (args.freeze_at, args.freeze_for if args.freeze_for is not None else math.inf)
    elif args.freeze_for is not None:
        raise ConfigError("--freeze-for needs --freeze-at S (when the board hangs)")
    unplug = _pair(args.disconnect, "--disconnect")
    faults = FaultPlan(
        drop_prob=args.drop,
        corrupt_prob=args.corrupt,
        stall_at_s=stall[0] if stall else None,
        stall_s=stall[1] if stall else 0.0,
        disconnect_at_s=unplug[0] if unplug else None,
        disconnect_s=unplug[1] if unplug else 1.0,
        seed=args.seed,
    )
    link = args.link
    port: TcpPort | PtyPort
    if args.tcp is not None:
        port = TcpPort("127.0.0.1", args.tcp)
    else:
        if link is None and unplug is not None:
            link = str(Path(tempfile.mkdtemp(prefix="tombo-enc-")) / "board")
        port = PtyPort(link)
    # Until stopped unless --duration: the profile's script plays once, then its last speeds hold.
    server = EncoderBoardServer(sim, port, faults=faults, duration_s=args.duration, speed=args.speed)
    server.start()
    print(json.dumps({"encoder_board": server.path, "rate_hz": args.rate, "ppr": args.ppr, "profile": profile.name}))
    sys.stdout.flush()
    try:
        server.wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    print(json.dumps({"stats": server.stats.as_dict(), "impacts": [[i.t_s, i.propeller] for i in profile.impacts]}))
    return 0


def cmd_emulate_drone(args: argparse.Namespace) -> int:
    from emulators.physics.params import VehicleConfig
    from emulators.physics.retune import retuned_for_rotors
    from emulators.px4 import PX4Emulator, px4_params, set_params

    build_config(args)
    if args.props not in ("tombo", "rigid"):
        raise ConfigError(f"--props {args.props!r}: choose tombo or rigid")
    if not (args.rotor_inertia_scale > 0.0 and args.motor_kv_scale > 0.0):
        raise ConfigError("--rotor-inertia-scale and --motor-kv-scale must be positive")
    config = retuned_for_rotors(
        VehicleConfig(
            propeller=args.props,
            l1=args.l1 == "on",
            rotor_inertia_scale=args.rotor_inertia_scale,
            motor_kv_scale=args.motor_kv_scale,
        )
    )
    if not 0.0 <= args.link_delay_ms <= 1000.0:
        raise ConfigError(f"--link-delay-ms {args.link_delay_ms}: choose 0..1000 ms")
    emu = PX4Emulator(
        config, target_port=args.udp, bind_port=args.bind_port, speed=args.speed, link_delay_s=args.link_delay_ms / 1e3
    )
    params = px4_params({} if args.px4_defaults else None)
    if args.esc == "pwm":
        params["DSHOT_CONFIG"].value = 0  # what selects PWM on PX4; --px4-param may still set it
    try:
        set_params(params, args.px4_param or [])
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    emu.core.load_params(params)
    if args.deny_arm:
        emu.core.deny_commands[400] = -1  # MAV_CMD_COMPONENT_ARM_DISARM
    if args.setpoint_trace:
        emu.core.setpoint_trace = []
    if args.rc_takeover_at is not None:
        rc_mode = "ALTCTL" if args.rc_mode == "altitude" else "POSCTL"
        taken = [False]

        def rc_switch(core) -> None:
            if not taken[0] and core.t_s >= args.rc_takeover_at:
                taken[0] = True
                core.rc_takeover(rc_mode)

        emu.hooks.append(rc_switch)
    print(
        json.dumps(
            {"px4_emulator": f"udp://127.0.0.1:{emu.port}", "sends_to": args.udp, "props": args.props, "l1": args.l1}
        )
    )
    sys.stdout.flush()
    signal.signal(signal.SIGTERM, lambda *_: emu.stop_soon())
    try:
        emu.run(duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        print(json.dumps({"clock": emu.clock.as_dict(), "events": emu.core.events}))
        if args.setpoint_trace:
            trace = {"setpoints": emu.core.setpoint_trace, "events": emu.core.events}
            Path(args.setpoint_trace).write_text(json.dumps(trace))
    return 0
