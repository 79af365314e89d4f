"""Where a service publishes: the Zenoh bus (or the null bus when it is off or cannot open), and the Rerun view in
a process of its own subscribed to it (or drawing in this process when there is no bus)."""

from __future__ import annotations

import logging
import os
import selectors
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from groundstation.config import Config
from groundstation.io.bus import Bus, BusLike, NullBus
from groundstation.io.viewer import RecordingBus, has_display, is_ready_line

log = logging.getLogger("tombo.flight")


def open_bus(cfg: Config) -> Bus | NullBus:
    """The Zenoh session for this service, or the null bus (logged) when it is off or cannot open."""
    from groundstation.core.errors import UnavailableError
    from groundstation.io.bus import BusConfig

    if not cfg.bus:
        return NullBus(cfg.vehicle_id)
    bc = BusConfig(
        listen=Config.endpoints(cfg.zenoh_listen),
        connect=Config.endpoints(cfg.zenoh_connect),
        protect_vehicle=cfg.vehicle_id if cfg.zenoh_protect else "",
        base_file=cfg.zenoh_config,
    )
    try:
        bus = Bus(cfg.vehicle_id, bc)
    except UnavailableError as exc:
        log.error("%s; running without the bus", exc)
        return NullBus(cfg.vehicle_id)
    log.info("Zenoh bus: tombo/%s/** (listen %s, connect %s)", cfg.vehicle_id, bc.listen, bc.connect)
    return bus


#: How long the view process may take to start and subscribe before the flight goes on without waiting.
VIEW_START_TIMEOUT_S = 20.0


#: Scheduling priority of the view process (the service's is 0; 19 is the lowest).
VIEW_NICE = 10


class ViewedBus:
    """The service's bus with the Rerun view in a process of its own (``tombo-gs view``), subscribed to
    this service's keys: the view's Rerun calls cost the reaction path nothing. Close stops the view,
    which flushes its recording."""

    def __init__(self, bus: Bus, proc: Any, log_path: Path) -> None:
        self.bus = bus
        self.proc = proc
        self.log_path = log_path
        self.vehicle_id = bus.vehicle_id

    @property
    def sent(self) -> int:
        return int(self.bus.sent)

    def publish(self, topic: str, body: dict[str, Any]) -> None:
        self.bus.publish(topic, body)

    def serve_status(self, status: Callable[[], dict[str, Any]]) -> None:
        self.bus.serve_status(status)

    def close(self) -> None:
        import signal
        import subprocess

        self.bus.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                log.error("the view process did not stop in 30 s; killed (its recording may be cut short)")
                self.proc.kill()
        if self.proc.returncode not in (0, None, 130, -signal.SIGINT):  # not the end our SIGINT asked for
            log.error("the view process ended with %s: see %s", self.proc.returncode, self.log_path)


def _start_view_process(cfg: Config, bus: Bus, rrd_path: Path | None) -> ViewedBus | None:
    """``tombo-gs view`` on this service's listen endpoint, once it says (its JSON ready line) that it has
    subscribed; None if it cannot."""
    import subprocess
    import sys

    listen = Config.endpoints(cfg.zenoh_listen)
    if not listen:
        return None
    log_path = (rrd_path.parent if rrd_path is not None else Path(cfg.data_dir)) / "view.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable, "-m", "groundstation.cli", "view", "--viewer", cfg.viewer, "--vehicle", cfg.vehicle_id,
        "--zenoh-connect", listen[0].replace("0.0.0.0", "127.0.0.1"), "--log-level", "INFO",
    ]  # fmt: skip
    if rrd_path is not None:
        cmd += ["--save", str(rrd_path)]
    log_path.write_bytes(b"")
    with log_path.open("ab") as out:  # appended to: the view's stderr, then the rest of its stdout
        # An observer: below the service's priority, so drawing never takes a core the reactions need.
        # Its own session: a terminal's Ctrl-C reaches the service alone, which stops the view itself
        # (SIGINT, then its recording is flushed) instead of both racing to end it.
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=out,
            preexec_fn=lambda: os.nice(VIEW_NICE),
            start_new_session=True,
        )
    assert proc.stdout is not None
    ready = _wait_for_ready(proc.stdout, time.monotonic() + VIEW_START_TIMEOUT_S)
    # The rest of its stdout (the recording's name at its end) goes to its log, read by a thread of the view's
    # own: a pipe nobody reads would stall the view once full.
    threading.Thread(target=_copy_rest, args=(proc.stdout, log_path), name="view-stdout", daemon=True).start()
    if ready:
        return ViewedBus(bus, proc, log_path)
    log.error("the view process did not start (see %s): drawing in this process instead", log_path)
    if proc.poll() is None:
        proc.kill()
    return None


def _wait_for_ready(stdout: IO[bytes], deadline: float) -> bool:
    """Reads the view's stdout until its ready line (``io.viewer.VIEW_READY``), its end, or ``deadline``."""
    with selectors.DefaultSelector() as sel:
        sel.register(stdout, selectors.EVENT_READ)
        while (left := deadline - time.monotonic()) > 0.0:
            if not sel.select(timeout=left):
                return False
            line = stdout.readline()
            if not line:
                return False  # the view ended before it was ready
            if is_ready_line(line):
                return True
    return False


def _copy_rest(stdout: IO[bytes], log_path: Path) -> None:
    with stdout, log_path.open("ab") as out:
        for line in stdout:
            out.write(line)
            out.flush()


def open_bus_with_view(cfg: Config, rrd_path: Path | None) -> BusLike:
    """The bus, with the Rerun view attached when ``cfg.viewer`` asks for one (rrd: written to
    ``rrd_path``). With the bus on, the view is a process of its own subscribed to it; without, it
    draws in this process. A view that cannot start is logged and the flight goes on without it."""
    from groundstation.io.viewer import FlightView, open_recording

    bus = open_bus(cfg)
    if cfg.viewer == "none":
        return bus
    if cfg.viewer == "native" and not has_display():
        log.warning(
            "no display here (DISPLAY and WAYLAND_DISPLAY unset): the web viewer instead of the native one "
            "(--viewer web serves it on port 9090; --viewer rrd records a file)"
        )
        cfg = cfg.replace(viewer="web")
    if isinstance(bus, Bus):
        viewed = _start_view_process(cfg, bus, rrd_path)
        if viewed is not None:
            if cfg.viewer == "rrd":
                log.info("Rerun recording: %s (open it with: rerun %s)", rrd_path, rrd_path)
            return viewed
    try:
        rec = open_recording(cfg.viewer, rrd_path)
    except Exception as exc:  # a viewer binary or port problem must not stop a flight
        log.error("Rerun view (%s) not started: %s", cfg.viewer, exc)
        return bus
    if cfg.viewer == "rrd":
        log.info("Rerun recording: %s (open it with: rerun %s)", rrd_path, rrd_path)
    return RecordingBus(bus, FlightView(rec))
