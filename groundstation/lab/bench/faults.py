"""``tombo-gs bench faults``: the default HIL session flown with one fault injected per trial, each
scored on what reached the MAVLink wire.

Every trial is a whole ``tombo-gs sim`` session (the emulated vehicle in its own process, the service
in this one, MAVSDK between them over UDP, the board on a pty). A random moment after the vehicle is
first hovering, one fault happens:

* ``board frozen``: the emulated ESP32 stops sending and answering with its port open (3 s);
* ``board unplugged``: the board's pty and path gone for 1 s;
* ``downlink silent`` / ``uplink silent``: MAVLink from the vehicle (2 s) / to it (3 s) lost;
* ``rc takeover``: the pilot's mode switch to Position;
* ``gcs hold``: another ground station (system id 245) sends SET_MODE Hold over the same UDP link;
* ``low battery``: the pack's charge falls to 10 % (PX4's COM_LOW_BAT_ACT = 1: Return);
* ``store full`` / ``raw log full``: the store's (the raw log's) own tmpfs filled for 6 s, then freed;
* ``task killed``: the service's MAVLink watchdog task ended as a crash would.

A fault is answered when the station's configured action is seen by the vehicle (the encoder-loss
and the watchdog's Hold: a DO_SET_MODE to Hold after the fault), when it keeps its hands off a vehicle
someone else took (no switch back to offboard, no arm, the mission ended within 0.5 s of the mode
change), or, for a full disk, when every strike after the fault was detected and reacted to and every
detection is in the store at the end. The times are the vehicle's monotonic clock (one clock for every
process on the machine): the fault as it took effect, the command as PX4 took it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import random
import signal
import sqlite3
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.config import Config
from groundstation.core.errors import ConfigError

log = logging.getLogger("tombo.bench.faults")

FAULTS = (
    "board frozen",
    "board unplugged",
    "downlink silent",
    "uplink silent",
    "rc takeover",
    "gcs hold",
    "low battery",
    "store full",
    "raw log full",
    "task killed",
)
#: Faults the station answers by letting go of the vehicle (someone else commands it now).
HANDS_OFF = frozenset({"uplink silent", "rc takeover", "gcs hold", "low battery"})
#: Faults of the disk: answered by losing nothing and detecting on.
DISK = frozenset({"store full", "raw log full"})
#: How long after a takeover's mode change the mission must have ended [s].
HANDS_OFF_WITHIN_S = 0.5
#: The window after the vehicle first hovers in which the fault happens [s]: the scenario's first bar
#: swings into propeller 3 about 3.5 s after; a disk fault comes before it, so strikes follow it.
WINDOW_S = {"disk": (0.5, 2.5), "other": (0.5, 4.0)}
#: PX4's custom modes as DO_SET_MODE carries them (param2 main, param3 sub): Hold, Land, Offboard.
HOLD_MODE = (4.0, 3.0)
LAND_MODE = (4.0, 6.0)
MAIN_OFFBOARD = 6.0
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_NAV_LAND = 21
#: The size of the tmpfs a disk fault fills, and how long it stays full [s].
TMPFS_SIZE = "64m"
DISK_FULL_S = 6.0
#: How long a session in someone else's hands is watched after the fault, for a re-engagement [s]
#: (longer than the uplink's 3 s silence: the station hears PX4 again and must still keep off).
WATCH_AFTER_S = 5.0


@dataclass
class Trial:
    fault: str
    seed: int
    answered: bool = False
    latency_s: float | None = None  # fault -> action on the wire (or hands off)
    incidents: int = 0
    strikes_after: int = 0
    strikes_after_detected: int = 0
    strikes_after_reacted: int = 0
    events_lost: int = 0
    reengagements: int = 0
    note: str = ""
    result: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


# --- the disks --------------------------------------------------------------------------------


@contextlib.contextmanager
def tmpfs(size: str = TMPFS_SIZE) -> Iterator[Path]:
    """A small tmpfs of its own (a disk that a test can fill for real); needs root."""
    where = Path(tempfile.mkdtemp(prefix="tombo-disk-"))
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    if done.returncode != 0:
        where.rmdir()
        raise PermissionError(
            f"cannot mount a tmpfs for the disk faults ({done.stderr.decode().strip() or done.returncode}): run as "
            "root, or leave out 'store full' and 'raw log full' (--faults)"
        )
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)
        with contextlib.suppress(OSError):
            where.rmdir()


def fill(disk: Path) -> Path:
    """Fill ``disk`` to the last byte with one file; its path (remove it to free the disk)."""
    filler = disk / "filler"
    with open(filler, "wb", buffering=0) as f:
        block = b"\0" * (1 << 20)
        while True:
            try:
                f.write(block)
            except OSError:
                break
        for size in (1 << 14, 1 << 10, 64, 1):  # the last partial blocks
            with contextlib.suppress(OSError):
                while f.write(b"\0" * size) == size:
                    pass
    return filler


# --- one trial --------------------------------------------------------------------------------


def _scenario_file(rate_hz: int, folder: Path) -> Path:
    from emulators.scenario import DEFAULT_HIL_SCENARIO

    text = DEFAULT_HIL_SCENARIO.replace("rate_hz = 1000", f"rate_hz = {rate_hz}")
    path = folder / "scenario.toml"
    path.write_text(text)
    return path


def _send_gcs_mode(port: int, mode: str) -> None:
    """Another ground station's SET_MODE over the vehicle's UDP port, from system id 245."""
    from pymavlink import mavutil

    from emulators.px4 import custom_mode

    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=245, source_component=190)
    try:
        gcs.mav.set_mode_send(1, 1, custom_mode(mode))  # base mode: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    finally:
        gcs.close()


async def _wait_for_hover(service: Any, timeout_s: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if service.sequencer.state == "hover":
            return True
        await asyncio.sleep(0.02)
    return False


async def run_trial(fault: str, seed: int, rate_hz: int, folder: Path) -> Trial:
    from groundstation.lab.hil_session import run_hil_sim

    rng = random.Random(seed)
    trial = Trial(fault, seed)
    lo, hi = WINDOW_S["disk" if fault in DISK else "other"]
    after_hover_s = rng.uniform(lo, hi)
    record: dict[str, Any] = {}
    cfg = Config(
        vehicle_id=f"faults{seed}",
        data_dir=str(folder / "runs"),
        on_encoder_loss="hold",
        api_port=0,
        bus=False,
        viewer="none",
        log_level="WARNING",
    )
    px4_params = ["COM_LOW_BAT_ACT=1"] if fault == "low battery" else []
    scenario = _scenario_file(rate_hz, folder)

    async def during(vehicle: Any, service: Any) -> None:
        if not await _wait_for_hover(service):
            record["note"] = "never hovered"
            return
        await asyncio.sleep(after_hover_s)
        record["board_t_s"] = service.encoder.pipeline.speed.last_t_s
        record["mono"] = time.monotonic()
        record["service"] = service
        record["vehicle"] = vehicle
        if fault == "board frozen":
            vehicle.inject({"fault": "freeze", "for_s": 3.0})
        elif fault == "board unplugged":
            vehicle.inject({"fault": "unplug", "for_s": 1.0})
        elif fault == "downlink silent":
            vehicle.inject({"fault": "downlink", "for_s": 2.0})
        elif fault == "uplink silent":
            vehicle.inject({"fault": "uplink", "for_s": 3.0})
        elif fault == "rc takeover":
            vehicle.inject({"fault": "rc_takeover", "mode": "position"})
        elif fault == "low battery":
            vehicle.inject({"fault": "battery", "remaining": 0.1})
        elif fault == "gcs hold":
            port = int(vehicle.ready["mavlink"].rsplit(":", 1)[1])
            await asyncio.to_thread(_send_gcs_mode, port, "HOLD")
        elif fault == "task killed":
            service.supervisor.kill("mavlink watchdog")
        elif fault in DISK:
            disk = record["disk"]
            filler = await asyncio.to_thread(fill, disk)
            record["mono"] = time.monotonic()  # full from here
            await asyncio.sleep(DISK_FULL_S)
            filler.unlink()
            record["freed_mono"] = time.monotonic()
        if fault in HANDS_OFF:  # the session stays up in the pilot's hands: watch it, then Ctrl-C it
            await asyncio.sleep(WATCH_AFTER_S)
            os.kill(os.getpid(), signal.SIGINT)

    with contextlib.ExitStack() as stack:
        raw_log_dir = None
        if fault == "store full":  # the store alone on the full disk: the raw log stays on this one
            record["disk"] = stack.enter_context(tmpfs())
            cfg = cfg.replace(data_dir=str(record["disk"]))
            raw_log_dir = folder
        elif fault == "raw log full":
            record["disk"] = raw_log_dir = stack.enter_context(tmpfs())
        summary = await run_hil_sim(
            cfg,
            scenario,
            quiet=True,
            keep_running=fault in HANDS_OFF,
            px4_params=px4_params,
            raw_log_dir=raw_log_dir,
            during=during,
        )
        _score(trial, summary, record, fault)
        if raw_log_dir is not None:
            trial.extra["raw_log_readable"] = _raw_log_readable(Path(summary.raw_log))
    return trial


def _raw_log_readable(path: Path) -> bool:
    from groundstation.io.rawlog import read_raw_log

    try:
        return sum(1 for _ in read_raw_log(path)) > 0
    except (OSError, ValueError):
        return False


def _score(trial: Trial, summary: Any, record: dict[str, Any], fault: str) -> None:
    truth = json.loads(Path(summary.store).with_name("truth.json").read_text())
    trial.result = "ok" if summary.ok else summary.why_not()
    if "mono" not in record:
        trial.note = record.get("note", "the fault never happened")
        return
    service = record["service"]
    t_fault = float(record["mono"])
    vehicle = record["vehicle"]
    vehicle_fault = next((f for f in vehicle.faults if f.get("fault") != "replugged"), None)
    if vehicle_fault is not None:
        t_fault = float(vehicle_fault["mono"])
    commands = [(float(c[0]), int(c[1]), float(c[2]), float(c[3])) for c in truth["commands"]]
    after = [c for c in commands if c[0] >= t_fault]
    holds = [c[0] for c in after if c[1] == MAV_CMD_DO_SET_MODE and c[2:] in (HOLD_MODE, LAND_MODE)]
    holds += [c[0] for c in after if c[1] == MAV_CMD_NAV_LAND]
    offboard = [c[0] for c in after if c[1] == MAV_CMD_DO_SET_MODE and c[2] == MAIN_OFFBOARD]
    arms = [t for t in truth.get("arm_requests", []) if t >= t_fault]
    trial.reengagements = len(offboard) + len(arms)
    # incidents and events as the store holds them after the session
    with contextlib.closing(sqlite3.connect(f"file:{summary.store}?mode=ro", uri=True)) as db:
        trial.incidents = int(db.execute("SELECT COUNT(*) FROM link_incidents").fetchone()[0])
        stored = {round(float(r[0]), 6) for r in db.execute("SELECT t_s FROM events")}
    detections = summary.detections
    trial.events_lost = sum(1 for e in detections if round(e.t_s, 6) not in stored)
    board_t = record.get("board_t_s")
    if vehicle_fault is not None:
        board_t = float(vehicle_fault["t_s"]) + vehicle.ready["boot_t_us"] / 1e6
    last_read = service.encoder.pipeline.speed.last_t_s  # strikes after the service stopped reading do not count
    if board_t is not None and last_read is not None:
        strikes = [(t, p) for t, p in summary.collisions if board_t <= t <= last_read]
        trial.strikes_after = len(strikes)
        matched = {(round(t, 6), p): t + lat for t, p, lat in summary.matched}
        reacted = {(r.event.t_s, r.event.propeller) for r in service.reactions}
        found = [(p, matched[(round(t, 6), p)]) for t, p in strikes if (round(t, 6), p) in matched]
        trial.strikes_after_detected = len(found)
        trial.strikes_after_reacted = sum(1 for p, t_det in found if (t_det, p) in reacted)
    if fault in HANDS_OFF:
        modes = [(float(t), m) for t, m in truth.get("modes", []) if float(t) >= t_fault]
        left_offboard = next((t for t, m in modes if m != "OFFBOARD"), None)
        takeover = service.takeovers[0][0] if service.takeovers else None
        if takeover is not None and left_offboard is not None:
            trial.latency_s = takeover - left_offboard  # the mode change (PX4's, the pilot's) -> hands off
        within = takeover is not None and left_offboard is not None and takeover - left_offboard <= HANDS_OFF_WITHIN_S
        trial.answered = within and trial.reengagements == 0 and not service.sequencer.flying
        trial.note = "" if trial.answered else f"takeover {takeover}, left offboard {left_offboard}"
    elif fault in DISK:
        trial.answered = trial.events_lost == 0 and trial.strikes_after_reacted == trial.strikes_after > 0
        if not trial.answered:
            trial.note = (
                f"{trial.events_lost} events lost, {trial.strikes_after_reacted} of {trial.strikes_after} strikes "
                "after the fault reacted to"
            )
        if fault == "raw log full" and not trial.extra.get("raw_log_readable", True):
            trial.answered = False
        trial.latency_s = None
    else:
        trial.answered = bool(holds)
        trial.latency_s = (holds[0] - t_fault) if holds else None
        if not holds:
            trial.note = "no Hold or Land reached the vehicle after the fault"


# --- the table --------------------------------------------------------------------------------


def _pct(values: list[float], q: float) -> str:
    return f"{np.percentile(values, q) * 1e3:.0f} ms" if values else "-"


def render(trials: list[Trial], rate_hz: int) -> str:
    lines = [
        f"faults injected into the default HIL session at {rate_hz} Hz (on_encoder_loss hold, on_store_failure "
        "continue), one per trial at a random moment after the vehicle first hovers; p50/p99: fault -> Hold or "
        "Land taken by PX4, or for a takeover PX4's mode change -> the station's hands off",
        f"{'fault':<16} {'trials':>6} {'answered':>8} {'p50':>8} {'p99':>8} {'incidents':>9} "
        f"{'strikes after':>13} {'lost':>5} {'re-engaged':>10}",
    ]
    for fault in dict.fromkeys(t.fault for t in trials):
        ts = [t for t in trials if t.fault == fault]
        lat = [t.latency_s for t in ts if t.latency_s is not None]
        strikes = f"{sum(t.strikes_after_detected for t in ts)}/{sum(t.strikes_after for t in ts)}"
        lines.append(
            f"{fault:<16} {len(ts):>6} {sum(t.answered for t in ts):>8} {_pct(lat, 50):>8} {_pct(lat, 99):>8} "
            f"{sum(t.incidents for t in ts):>9} {strikes:>13} {sum(t.events_lost for t in ts):>5} "
            f"{sum(t.reengagements for t in ts):>10}"
        )
    for t in trials:
        if not t.answered:
            lines.append(f"  not answered: {t.fault}, seed {t.seed}: {t.note or t.result}")
    answered = sum(t.answered for t in trials)
    lost = sum(t.events_lost for t in trials)
    again = sum(t.reengagements for t in trials)
    lines.append(f"faults: {answered}/{len(trials)} answered, {lost} events lost, {again} re-engagements")
    return "\n".join(lines)


async def run_bench(faults: list[str], trials: int, rate_hz: int, first_seed: int = 1) -> list[Trial]:
    out: list[Trial] = []
    total = len(faults) * trials
    for k, fault in enumerate(faults):
        for n in range(trials):
            seed = first_seed + n
            with tempfile.TemporaryDirectory(prefix="tombo-faults-") as tmp:
                t0 = time.monotonic()
                trial = await run_trial(fault, seed, rate_hz, Path(tmp))
            out.append(trial)
            lat = "-" if trial.latency_s is None else f"{trial.latency_s * 1e3:.0f} ms"
            print(
                f"[{len(out)}/{total}] {fault}, seed {seed}: {'answered' if trial.answered else 'NOT answered'} "
                f"({lat}; {time.monotonic() - t0:.0f} s)",
                flush=True,
            )
        del k
    return out


# --- tombo-gs bench faults ----------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=int, default=10, help="sessions per fault (default 10)")
    p.add_argument("--rate-hz", type=int, default=1000, help="the encoder board's frame rate (default 1000)")
    p.add_argument("--faults", metavar="LIST", help="comma-separated subset (default all; see the module's list)")
    p.add_argument("--first-seed", type=int, default=1, help="seed of the first trial (the fault's moment)")
    p.add_argument("--json", action="store_true", help="also print every trial as JSON")


def main(args: argparse.Namespace, cfg: Config) -> int:
    chosen = [f.strip() for f in args.faults.split(",") if f.strip()] if args.faults else list(FAULTS)
    unknown = [f for f in chosen if f not in FAULTS]
    if unknown:
        raise ConfigError(f"--faults: unknown {unknown}; known: {', '.join(FAULTS)}")
    if args.trials < 1 or not 50 <= args.rate_hz <= 2000:
        raise ConfigError("--trials must be >= 1 and --rate-hz within 50..2000")
    trials = asyncio.run(run_bench(chosen, args.trials, args.rate_hz, args.first_seed))
    print(render(trials, args.rate_hz))
    if args.json:
        print(json.dumps([t.__dict__ for t in trials], default=str))
    return 0 if all(t.answered for t in trials) else 1
