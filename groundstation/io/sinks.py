"""Where the service's results go: JSON lines for scripts, a live table and a console log for people."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from groundstation.core.protocol import DecoderStats

if TYPE_CHECKING:
    from rich.table import Table

import json
import logging
import os
import sys
import time
from collections.abc import Callable
from typing import TextIO

from groundstation.core.detector import CollisionEvent
from groundstation.core.pipeline import FrameResult
from groundstation.core.protocol import Counts
from groundstation.io.link import LinkEvent

log = logging.getLogger("tombo.sinks")


def frame_json(result: FrameResult) -> dict[str, object] | None:
    """The DESIGN.md monitor line of one counts frame; None for other frame types."""
    frame = result.frame
    if not isinstance(frame.body, Counts):
        return None
    rpm = result.speed.rpm if result.speed is not None else None
    return {
        "seq": frame.seq,
        "t_us": frame.t_us,
        "rpm": [round(v, 2) for v in rpm] if rpm is not None else [0.0, 0.0, 0.0, 0.0],
        "rpm_valid": rpm is not None,
        "counts": list(frame.body.counts),
        "flags": frame.body.flags,
    }


def event_json(event: CollisionEvent) -> dict[str, object]:
    return {
        "event": "collision",
        "propeller": event.propeller,
        "t_s": round(event.t_s, 6),
        "ratio": round(event.ratio, 4),
        "rpm": [round(v, 2) for v in event.rpm],
        "ratios": [None if r is None else round(r, 4) for r in event.as_dict()["ratios"]],
        "detector": event.detector,
        "confidence": round(event.confidence, 3),
        "thresholds": event.thresholds,
    }


def quiet_closed_stdout() -> None:
    """stdout's reader went away (``| head``): point fd 1 at /dev/null, so that nothing written after
    this, nor the interpreter's last flush, fails again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # no fd 1 (an embedded stream): nothing to quiet
        pass


class _LineWriter:
    """Lines to a stream that may close under us. A closed pipe is not an error of the flight: the
    sink goes silent (logged once) and ``on_closed`` runs, e.g. to end a monitor whose reader quit."""

    def __init__(self, out: TextIO | None = None, on_closed: Callable[[], None] | None = None) -> None:
        self.out = sys.stdout if out is None else out
        self.on_closed = on_closed
        self.closed = False

    def _write(self, text: str) -> None:
        if self.closed:
            return
        try:
            self.out.write(text)
            self.out.flush()
        except BrokenPipeError:
            self.closed = True
            if self.out is sys.stdout:
                quiet_closed_stdout()
            log.info("stdout closed by its reader: %s writes no more", type(self).__name__)
            if self.on_closed is not None:
                self.on_closed()


class JsonLinesSink(_LineWriter):
    """One JSON object per line on stdout: every counts frame and every detection."""

    def on_frame(self, result: FrameResult) -> None:
        doc = frame_json(result)
        if doc is not None:
            self._write(json.dumps(doc, separators=(",", ":")) + "\n")

    def on_event(self, event: CollisionEvent) -> None:
        self._write(json.dumps(event_json(event), separators=(",", ":")) + "\n")

    def on_link(self, event: LinkEvent) -> None:
        pass  # link changes are logged on stderr; stdout carries frames and detections only


class ConsoleSink(_LineWriter):
    """Human lines: rotor speeds a few times a second, every detection at once."""

    def __init__(
        self, out: TextIO | None = None, period_s: float = 0.5, on_closed: Callable[[], None] | None = None
    ) -> None:
        super().__init__(out, on_closed)
        self.period_s = period_s
        self._last = 0.0

    def on_frame(self, result: FrameResult) -> None:
        if result.speed is None or result.speed.rpm is None:
            return
        now = time.monotonic()
        if now - self._last < self.period_s:
            return
        self._last = now
        rpm = "  ".join(f"P{i + 1} {v:6.0f}" for i, v in enumerate(result.speed.rpm))
        self._write(f"t={result.speed.t_s:8.3f} s  rpm  {rpm}\n")

    def on_event(self, event: CollisionEvent) -> None:
        self._write(
            f"t={event.t_s:8.3f} s  COLLISION on propeller {event.propeller}  ratio {event.ratio:.3f}  "
            f"({event.detector}, confidence {event.confidence:.2f})\n"
        )

    def on_link(self, event: LinkEvent) -> None:
        if event.kind != "open_failed":
            self._write(f"link {event.kind}: {event.detail}\n")


class TableSink:
    """A live table (rich): rpm and ratio per rotor, frame rate, errors, last detection."""

    def __init__(
        self, service_stats_getter: Callable[[], DecoderStats], on_closed: Callable[[], None] | None = None
    ) -> None:
        from rich.console import Console
        from rich.live import Live

        self._get = service_stats_getter
        self.on_closed = on_closed
        self.closed = False
        # Drawn from on_frame (10 a second at most), not from rich's own thread: a closed pipe then
        # surfaces here, where it ends the monitor, and not as a thread's traceback.
        self._live = Live(console=Console(), auto_refresh=False, transient=False)
        self._rpm: tuple[float, ...] = (0.0,) * 4
        self._prev: tuple[float, ...] = (0.0,) * 4
        self._ratio: tuple[float, ...] = (1.0,) * 4
        self._times: list[float] = []  # arrival of the last counts frames (the rate shown)
        self._counts_frames = 0
        self._last_event: CollisionEvent | None = None
        self._link = "connecting"
        self._last_draw = 0.0
        self._live.start()

    def close(self) -> None:
        try:
            self._live.stop()
        except BrokenPipeError:
            quiet_closed_stdout()

    def _draw(self) -> None:
        if self.closed:
            return
        try:
            self._live.update(self._render(), refresh=True)
        except BrokenPipeError:
            self.closed = True
            quiet_closed_stdout()
            log.info("stdout closed by its reader: the table draws no more")
            if self.on_closed is not None:
                self.on_closed()

    def _render(self) -> Table:
        from rich.table import Table

        dec = self._get()
        t = Table(title=f"tombo-gs monitor — {self._link}", min_width=90)
        t.add_column("rotor")
        t.add_column("rpm", justify="right")
        t.add_column("ratio", justify="right")
        for i in range(4):
            t.add_row(f"P{i + 1}", f"{self._rpm[i]:.0f}", f"{self._ratio[i]:.3f}")
        rate = 0.0
        if len(self._times) > 1:
            rate = (len(self._times) - 1) / max(1e-9, self._times[-1] - self._times[0])
        t.caption = (
            f"{rate:.0f} counts frames/s · counts frames {self._counts_frames} · "
            f"other frames {max(0, dec.frames - self._counts_frames)} (index, hello) · "
            f"lost {dec.frames_lost} · crc {dec.crc_errors} · "
            f"cobs {dec.cobs_errors} · other {dec.length_errors + dec.type_errors + dec.version_errors + dec.overlong}"
        )
        if self._last_event is not None:
            e = self._last_event
            t.caption += f"\nlast collision: propeller {e.propeller} at t={e.t_s:.3f} s, ratio {e.ratio:.3f}"
        return t

    def on_frame(self, result: FrameResult) -> None:
        now = time.monotonic()
        if not isinstance(result.frame.body, Counts):
            return  # an INDEX frame comes with each revolution: counted by the decoder, not as the rate
        self._counts_frames += 1
        self._times.append(now)
        if len(self._times) > 200:
            del self._times[:100]
        sp = result.speed
        if sp is not None and sp.block_rpm is not None:
            self._prev, self._rpm = self._rpm, sp.block_rpm
            self._ratio = tuple(c / p if p > 0 else 1.0 for c, p in zip(self._rpm, self._prev, strict=True))
        if now - self._last_draw > 0.1:
            self._last_draw = now
            self._draw()

    def on_event(self, event: CollisionEvent) -> None:
        self._last_event = event

    def on_link(self, event: LinkEvent) -> None:
        self._link = f"{event.kind}: {event.detail}"
        self._draw()
