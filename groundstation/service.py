"""The encoder service: link -> decoder -> speed -> detector, the hot hand-off, then the sinks.

Each detection, and each obstacle bearing, goes to ``on_detection`` (the flight service's reaction
path) the moment the pipeline returns it, with its stage timestamps; the sinks (store tap, bus,
console, JSON lines, live table) are fed afterwards from a queue drained on the next turn of the
loop, so nothing they do delays a reaction. Sinks are null objects when off, never ``if enabled``
checks in the hot path. The first SIGINT/SIGTERM drains (stops reading, flushes the raw log, closes
the port); the second forces exit.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import multiprocessing
import os
import signal
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Protocol, TypeVar

import numpy as np

from groundstation.config import Config
from groundstation.core.detector import COMMAND_MODEL_PARAMS, CollisionEvent, RotorResidualDetector, make_detector
from groundstation.core.identify import MIN_SAMPLES, MotorFit, fit_snapshot
from groundstation.core.pipeline import EncoderPipeline, FrameResult, ObstacleBearing
from groundstation.core.protocol import (
    HELLO_FLAG_INDEX,
    Counts,
    Frame,
    FrameType,
    Hello,
    HelloRequest,
    IndexEnable,
    SetPpr,
    SetRate,
    Status,
    StatusCode,
    encode_frame,
)
from groundstation.io.link import Chunk, LinkEvent, SerialLink
from groundstation.io.rawlog import RawLogWriter

T = TypeVar("T")

log = logging.getLogger("tombo.service")

#: How often the command model is fitted until it converges, then how often it is tracked [s], and how
#: long one fit may take (chosen: a fit of 30 s of data takes about a second of one core).
IDENTIFY_EVERY_S = 3.0
IDENTIFY_TRACK_EVERY_S = 20.0
IDENTIFY_TIMEOUT_S = 30.0
#: the fit's worker runs this much nicer than the service; a fit this poor means the speeds follow no command
IDENTIFY_NICE = 10
UNRELATED_R2 = 0.1
#: ... once the commands moved this much (std of a motor's %, over the fit's data): hovering alone excites
#: too little to tell, and is no reason to wait
MANOEUVRE_STD_PCT = 3.0


class Sink(Protocol):
    def on_frame(self, result: FrameResult) -> None: ...

    def on_event(self, event: CollisionEvent) -> None: ...

    def on_link(self, event: LinkEvent) -> None: ...


class NullSink:
    def on_frame(self, result: FrameResult) -> None:
        pass

    def on_event(self, event: CollisionEvent) -> None:
        pass

    def on_link(self, event: LinkEvent) -> None:
        pass


@dataclass(slots=True)
class StageStamps:
    """Monotonic-clock timestamps (ns) of one detection on its way to the autopilot. ``planned`` and
    ``handed`` (the setpoint given to the transport) are filled in by the flight service."""

    received_ns: int
    decoded_ns: int
    detected_ns: int
    planned_ns: int | None = None
    handed_ns: int | None = None

    def as_ms(self) -> dict[str, float | None]:
        """Each stage after ``received``, in ms from it."""
        t0 = self.received_ns
        out: dict[str, float | None] = {"received_mono_ns": t0}
        for name in ("decoded", "detected", "planned", "handed"):
            v = getattr(self, name + "_ns")
            out[name] = None if v is None else round((v - t0) / 1e6, 4)
        return out


#: The hot hand-off: a detection, its frame's result and its timestamps, before any sink sees them.
DetectionHandler = Callable[[FrameResult, StageStamps], None]


@dataclass
class ServiceStats:
    chunks: int = 0
    frames: int = 0
    events: list[CollisionEvent] = field(default_factory=list)
    #: each detection's obstacle bearing, when the board sends INDEX frames
    bearings: list[ObstacleBearing] = field(default_factory=list)
    #: processing time per frame in ns (decode + speed + detect), for the link benchmark
    frame_ns: list[int] = field(default_factory=list)
    reconnects: int = 0
    sink_errors: int = 0
    started_wall_s: float = field(default_factory=time.time)


#: Damaged input from the board is logged at most this often [s], with counts by kind.
BAD_INPUT_LOG_S = 5.0
#: The automatic stall threshold: this many frame periods at the board's rate, and never less than
#: STALL_MIN_S (this host's own event-loop stalls reach tens of ms under load; a board is not hung then).
STALL_PERIODS = 10
STALL_MIN_S = 0.05
#: How often the stall watch looks at the age of the newest frame [s]: a frozen board is noticed within
#: the threshold plus this.
STALL_CHECK_S = 0.005
#: The board's rate assumed before its hello says (the seed's 50 Hz: the longest automatic threshold).
ASSUMED_RATE_HZ = 50
#: Before the first frame of a connection the silence may last this long [s]: opening the port resets an
#: ESP32 through DTR, and it boots for a few hundred ms before its first frame.
BOOT_GRACE_S = 2.0


def stall_threshold_s(encoder_stall_ms: float, rate_hz: float | None) -> float:
    """The silence [s] after which an open port counts as a lost board: the configured one, or the larger
    of STALL_PERIODS frame periods and STALL_MIN_S."""
    if encoder_stall_ms > 0.0:
        return encoder_stall_ms / 1000.0
    return max(STALL_PERIODS / float(rate_hz or ASSUMED_RATE_HZ), STALL_MIN_S)


class EncoderService:
    """Link + pipeline + sinks for one vehicle's encoder board."""

    def __init__(
        self,
        cfg: Config,
        sinks: Sequence[Sink] = (),
        *,
        keep_timings: bool = False,
        on_detection: DetectionHandler | None = None,
        on_link: Callable[[LinkEvent], None] | None = None,
    ) -> None:
        """``on_detection`` and ``on_link`` are the hot hand-offs: a detection, and a lost or stalled board,
        reach them before any sink (the store, the bus) hears of it."""
        self.cfg = cfg
        self.pipeline = EncoderPipeline(
            make_detector(cfg.detector, **cfg.detector_params), window_s=cfg.window_ms / 1000.0, ppr=cfg.ppr
        )
        raw_log = RawLogWriter(cfg.raw_log) if cfg.raw_log else None
        self.link = SerialLink(cfg.serial, cfg.baud, raw_log=raw_log, on_chunk=self._handle_chunk)
        detector = self.pipeline.detector
        #: the command model identified in flight (``core.identify``): the newest fit that came back, and who
        #: hears of each model the detector takes (the flight service records and publishes it)
        self.identified: MotorFit | None = None
        self.on_model_change: Callable[[dict[str, object]], None] | None = None
        self.identify_every_s = IDENTIFY_EVERY_S
        if isinstance(detector, RotorResidualDetector) and not set(cfg.detector_params) & set(COMMAND_MODEL_PARAMS):
            # The defaults are the emulated vehicle's motors and link: a real one is identified first.
            detector.distrust_model("not identified yet: the motors are fitted once commands and manoeuvres come in")
        if raw_log is not None and isinstance(detector, RotorResidualDetector):
            raw_log.write_model(time.time_ns(), 0, detector.model())
        self.sinks = list(sinks) or [NullSink()]
        self.stats = ServiceStats()
        self.keep_timings = keep_timings
        self._seq = 0
        self.first_seq: int | None = None  # board seq of the first and last frame seen (benchmarks count loss)
        self.last_seq: int | None = None
        self.on_detection = on_detection
        self.on_link = on_link
        #: monotonic time [s] of the newest chunk that held frames (None: none on this connection yet)
        self.last_frame_mono_s: float | None = None
        self._connected_mono_s: float | None = None
        #: when the board went silent on an open port (monotonic s), while it is
        self.stalled_since_s: float | None = None
        self.stalls = 0
        #: the board's frame rate from its hello (None until one arrives)
        self.board_rate_hz: int | None = None
        self._board_asked = False  # a SET_RATE/SET_PPR went out on this connection
        self._index_asked = False  # an INDEX_ENABLE went out on this connection
        #: results waiting for the sinks; drained by ``drain`` after the hot path of their chunk
        self._for_sinks: deque[FrameResult] = deque()
        self._bad_reported = (0.0, 0, 0)  # (monotonic time, decoder errors, speed restarts) last logged
        self._drain_scheduled = False
        #: (board time s, monotonic time s) of the newest counts frame: puts autopilot data on the board's clock
        self._clock_pair: tuple[float, float] | None = None
        #: receive time (ns since the epoch) of the last chunk handled: where a command goes in the raw log
        self._last_chunk_ns = 0

    def send(self, body: HelloRequest | SetRate | SetPpr | IndexEnable) -> bool:
        self._seq = (self._seq + 1) & 0xFFFF
        return self.link.write(encode_frame(Frame(self._seq, 0, body)))

    def autopilot_commands(self, t_rx_mono_s: float, command_pct: list[float]) -> None:
        """The autopilot's motor commands, received at ``t_rx_mono_s`` (monotonic), for a detector that
        reads them: their receipt time goes onto the board's clock through the newest frame's receipt
        (both links' delays are the detector's ``autopilot_delay_s`` to allow for)."""
        feed = getattr(self.pipeline.detector, "autopilot_sample", None)
        if feed is None or self._clock_pair is None:
            return
        board_s, mono_s = self._clock_pair
        t_board_s = board_s + (t_rx_mono_s - mono_s)
        feed(t_board_s, command_pct)
        raw = self.link.raw_log
        if raw is not None:  # after the detector has it: replay feeds it back at the same place
            raw.write_commands(time.time_ns(), self._last_chunk_ns, t_board_s, command_pct)

    def _handle_chunk(self, chunk: Chunk) -> None:
        t0 = time.perf_counter_ns()
        self._last_chunk_ns = chunk.t_rx_ns
        frames = self.pipeline.decoder.feed(chunk.data)
        decoded_ns = time.monotonic_ns()
        self.stats.chunks += 1
        if frames:
            if self.stalled_since_s is not None:
                self._resumed(decoded_ns / 1e9)
            self.last_frame_mono_s = decoded_ns / 1e9
        newest_board_s: float | None = None
        for frame in frames:
            if type(frame.body) is not Counts:
                self._board_frame(frame.body)
            result = self.pipeline.process(frame)
            if result.speed is not None and result.speed.t_s is not None:
                newest_board_s = result.speed.t_s
            if (result.event is not None or result.bearing is not None) and self.on_detection is not None:
                stamps = StageStamps(chunk.t_mono_ns or decoded_ns, decoded_ns, time.monotonic_ns())
                self.on_detection(result, stamps)
            self._for_sinks.append(result)
        if newest_board_s is not None:
            self._clock_pair = (newest_board_s, (chunk.t_mono_ns or decoded_ns) / 1e9)
        if frames and self.keep_timings:
            per = (time.perf_counter_ns() - t0) // len(frames)
            self.stats.frame_ns.extend([per] * len(frames))
        self.stats.frames += len(frames)
        if frames and not self._drain_scheduled:
            self._drain_scheduled = True
            try:
                asyncio.get_running_loop().call_soon(self.drain)
            except RuntimeError:  # no loop (a replay feeding chunks by hand): feed the sinks now
                self.drain()

    # --- a board that goes silent with its port open ------------------------------------------

    def stall_threshold_s(self) -> float:
        return stall_threshold_s(self.cfg.encoder_stall_ms, self.board_rate_hz)

    def silence_s(self, now_s: float | None = None) -> float | None:
        """How long the open port has sent no frame [s] (None: not connected)."""
        if not self.link.stats.connected or self._connected_mono_s is None:
            return None
        now_s = time.monotonic() if now_s is None else now_s
        return now_s - (self.last_frame_mono_s or self._connected_mono_s)

    def check_stall(self, now_s: float | None = None) -> None:
        """A connected board that has sent no frame for the stall threshold is an encoder loss: a
        ``stalled`` link event, to the hot hand-off first and then the sinks. (The port raises nothing:
        a hung ESP32 behind an enumerated USB bridge just stops talking.)"""
        silence = self.silence_s(now_s)
        if self.stalled_since_s is not None or silence is None:
            return
        threshold = self.stall_threshold_s()
        if self.last_frame_mono_s is None:
            threshold = max(threshold, BOOT_GRACE_S)
        if silence < threshold or self.link.unread_bytes() > 0:  # bytes waiting: this loop is late, not the board
            return
        now = time.monotonic() if now_s is None else now_s
        self.stalled_since_s = now - silence
        self.stalls += 1
        detail = f"no encoder frames for {silence * 1e3:.0f} ms (stall threshold {threshold * 1e3:.0f} ms)"
        log.warning("board on %s stopped sending with its port open: %s", self.link.url, detail,
                    extra={"url": self.link.url})  # fmt: skip
        self._handle_link(LinkEvent("stalled", detail, time.time_ns()))

    def _resumed(self, now_s: float) -> None:
        """Frames again after a stall: the board's hello asked for and its settings checked again, as
        after a replug. The speed windows go on: the frames say themselves whether the board rebooted
        (its clock starts again: a time reversal) or lost frames (a gap), and the speed estimator
        restarts on either; a board that only paused loses nothing."""
        assert self.stalled_since_s is not None
        silent = now_s - self.stalled_since_s
        self.stalled_since_s = None
        self._board_asked = False
        self._index_asked = False
        log.info("board on %s sends again after %.0f ms", self.link.url, silent * 1e3, extra={"url": self.link.url})
        self._handle_link(LinkEvent("resumed", f"frames again after {silent * 1e3:.0f} ms of silence", time.time_ns()))
        self.send(HelloRequest())

    async def _watch_stall(self) -> None:
        while True:
            await asyncio.sleep(STALL_CHECK_S)
            self.check_stall()

    def _report_bad_input(self) -> None:
        """Damaged frames and speed restarts, logged at most once per BAD_INPUT_LOG_S with what kind: a
        noisy line must be visible without a log line per corrupt byte."""
        now = time.monotonic()
        at, errors_before, restarts_before = self._bad_reported
        if now - at < BAD_INPUT_LOG_S:
            return
        dec, speed = self.pipeline.decoder.stats, self.pipeline.speed
        restarts = speed.gaps + speed.time_reversals + speed.implausible
        if dec.errors == errors_before and restarts == restarts_before:
            return
        self._bad_reported = (now, dec.errors, restarts)
        kinds = {k: v for k, v in dec.as_dict().items() if k.endswith(("_errors", "overlong")) and v}
        log.warning(
            "bad input from the board: %d damaged frames and %d speed restarts since the last report (totals %s; "
            "gaps %d, time reversals %d, implausible steps %d) — check the cable and the baud rate",
            dec.errors - errors_before,
            restarts - restarts_before,
            kinds,
            speed.gaps,
            speed.time_reversals,
            speed.implausible,
            extra={"url": self.link.url},
        )

    def drain(self) -> None:
        """Feed the sinks every result the hot path has finished with, in order."""
        self._drain_scheduled = False
        self._report_bad_input()
        while self._for_sinks:
            result = self._for_sinks.popleft()
            if self.first_seq is None:
                self.first_seq = result.frame.seq
            self.last_seq = result.frame.seq
            for sink in self.sinks:
                self._feed(sink.on_frame, result)
            if result.bearing is not None:
                self.stats.bearings.append(result.bearing)
                b = result.bearing
                log.info(
                    "obstacle of propeller %d at %.0f deg from its hub (body frame, +-%.0f deg)%s",
                    b.propeller,
                    math.degrees(b.bearing_body_rad),
                    math.degrees(b.sigma_rad),
                    " (wing ambiguous)" if b.ambiguous else "",
                )
            if result.event is not None:
                self.stats.events.append(result.event)
                log.info(
                    "collision on propeller %d (ratio %.3f)",
                    result.event.propeller,
                    result.event.ratio,
                    extra={"t_s": round(result.event.t_s, 4), "detector": result.event.detector},
                )
                for sink in self.sinks:
                    self._feed(sink.on_event, result.event)

    def _feed(self, handler: Callable[[T], None], item: T) -> None:
        """One sink's failure is logged (the first and then every 1000th) and counted, and the other
        sinks still get the item: a broken viewer must not keep a detection from the store or the bus."""
        try:
            handler(item)
        except Exception:
            self.stats.sink_errors += 1
            if self.stats.sink_errors % 1000 == 1:
                log.exception("a sink failed (%d so far); the other sinks go on", self.stats.sink_errors)

    def _board_frame(self, body: object) -> None:
        """The board's hello and answers: set its rate and PPR to the configured ones (once per
        connection), and confirm them from the hello that follows."""
        cfg = self.cfg
        if isinstance(body, Hello) and body.flags & HELLO_FLAG_INDEX and not self._index_asked:
            # Encoders with index channels: ask for the latches, so each detection gets its obstacle's
            # bearing (core.bearing). An old board never says so and is never asked.
            self._index_asked = True
            self.send(IndexEnable(1))
        if isinstance(body, Status) and body.arg == FrameType.INDEX_ENABLE:
            if body.code == StatusCode.NACK:
                log.warning(
                    "the board refused INDEX frames: detections keep the hub rule", extra={"url": self.link.url}
                )
            return
        if isinstance(body, Hello):
            self.board_rate_hz = body.rate_hz or None
            wrong = [
                (name, want, have)
                for name, want, have in (("rate", cfg.board_rate, body.rate_hz), ("PPR", cfg.board_ppr, body.ppr))
                if want and want != have
            ]
            if not wrong:
                if self._board_asked:
                    log.info("board configured: %d Hz, %d PPR", body.rate_hz, body.ppr, extra={"url": self.link.url})
                self._board_asked = False
                return
            if self._board_asked:
                log.error(
                    "the board still reports %s after being told; it keeps its setting",
                    ", ".join(f"{n} {h} (asked {w})" for n, w, h in wrong),
                    extra={"url": self.link.url},
                )
                return
            self._board_asked = True
            for name, want, have in wrong:
                log.info("board %s is %s: setting %s", name, have, want, extra={"url": self.link.url})
                self.send(SetRate(want) if name == "rate" else SetPpr(want))
        elif isinstance(body, Status) and body.code in (StatusCode.ACK, StatusCode.NACK) and self._board_asked:
            if body.code == StatusCode.NACK:
                from groundstation.io.board import nack_reason

                log.error("the board refused the command %#x: %s", body.arg, nack_reason(body))
            self.send(HelloRequest())  # the hello after it says what the board runs now

    def _handle_link(self, event: LinkEvent) -> None:
        if self.on_link is not None and event.kind in ("disconnected", "stalled"):
            self.on_link(event)  # the failsafe's command before any sink records anything
        self.drain()  # the frames before a link change reach the sinks before the change does
        if event.kind == "disconnected":
            self._connected_mono_s = None
            self.last_frame_mono_s = None
            self.stalled_since_s = None
        if event.kind == "connected":
            self._connected_mono_s = time.monotonic()
            self.last_frame_mono_s = None
            self.stalled_since_s = None
            self._board_asked = False
            self._index_asked = False
            if self.link.stats.connects > 1:
                self.stats.reconnects += 1
                self.pipeline.reset_stream()
                self._clock_pair = None  # the board may have rebooted: its clock starts again
                if self.link.raw_log is not None:
                    self.link.raw_log.write_restart(time.time_ns(), self._last_chunk_ns)
                log.info("link back: speed windows restarted", extra={"url": self.link.url})
            self.send(HelloRequest())  # learn the board's PPR and rate
        for sink in self.sinks:
            sink.on_link(event)

    async def _identify(self) -> None:
        """Fit the command model to the detector's recent speeds and commands every ``identify_every_s``
        (in a worker process: a fit is a second of numpy, never on this loop) and hand a converged one to
        the detector; each change goes into the raw log where it took effect, for replay."""
        detector = self.pipeline.detector
        if not isinstance(detector, RotorResidualDetector):
            return
        pool = self._fit_pool()
        seen = 0
        try:
            while True:
                await asyncio.sleep(self.identify_every_s)
                try:
                    seen = await self._identify_once(detector, pool, seen)
                except BrokenProcessPool:  # the worker died (killed, out of memory): a new one next time
                    log.warning("motor identification's worker died: starting another")
                    pool.shutdown(wait=False, cancel_futures=True)
                    pool = self._fit_pool()
                except Exception:  # not the flight path: the detector keeps its model, the log says why
                    log.exception("motor identification failed: the detector keeps its model")
        finally:
            pool.shutdown(wait=False, cancel_futures=True)

    @staticmethod
    def _fit_pool() -> ProcessPoolExecutor:
        """One worker, niced: the fit takes what the hot path leaves of the other core."""
        return ProcessPoolExecutor(
            1, mp_context=multiprocessing.get_context("spawn"), initializer=os.nice, initargs=(IDENTIFY_NICE,)
        )

    async def _identify_once(self, detector: RotorResidualDetector, pool: ProcessPoolExecutor, seen: int) -> int:
        """One fit, if new commands came in since ``seen`` of them; the count of them now."""
        data = detector.motor_data
        if data.commands_added == seen:
            return seen  # no autopilot, or it went quiet: nothing new to fit
        seen = data.commands_added
        snapshot = data.snapshot()
        if snapshot is None:
            return seen
        loop = asyncio.get_running_loop()
        fit = await asyncio.wait_for(loop.run_in_executor(pool, fit_snapshot, snapshot), IDENTIFY_TIMEOUT_S)
        if fit is None:
            return seen
        self.identified = fit
        manoeuvred = float(np.max(np.std(snapshot[3], axis=0))) >= MANOEUVRE_STD_PCT
        if fit.r2 < UNRELATED_R2 and fit.samples >= MIN_SAMPLES and manoeuvred:
            # The speeds follow no command (a board that is not this vehicle's rotors, a bench profile): try
            # again now and then, not every few seconds.
            self.identify_every_s = IDENTIFY_TRACK_EVERY_S
        if detector.model_source != "configured" and detector.apply_fit(fit):  # the operator's model stands
            model = detector.model()
            if self.link.raw_log is not None:
                self.link.raw_log.write_model(time.time_ns(), self._last_chunk_ns, model)
            if self.on_model_change is not None:
                self.on_model_change({**model, "fit": fit.as_dict()})
            log.log(
                logging.DEBUG if self._identified_logged else logging.INFO,
                "motors identified: lag %.0f ms, commands %.1f ms late, exponent %.2f (R2 %.2f)",
                fit.tau_s * 1e3, fit.delay_s * 1e3, fit.exponent, fit.r2,
            )  # fmt: skip
            self._identified_logged = True
            self.identify_every_s = IDENTIFY_TRACK_EVERY_S  # then tracked slowly
        return seen

    _identified_logged = False

    async def run(self, stop: asyncio.Event) -> ServiceStats:
        async with self.link:
            reader = asyncio.create_task(self._read(), name="encoder reader")
            stall_watch = asyncio.create_task(self._watch_stall(), name="encoder stall watch")
            stopper = asyncio.create_task(stop.wait(), name="encoder stop")
            identify = asyncio.create_task(self._identify(), name="motor identification")
            done: set[asyncio.Task[object]] = set()
            try:
                done, _ = await asyncio.wait({reader, stall_watch, stopper}, return_when=asyncio.FIRST_COMPLETED)
            finally:  # cancelled too: the reader and the stall watch never outlive the port
                for task in (reader, stall_watch, stopper, identify):
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await task
                self.drain()  # nothing decoded is lost at shutdown
            for task in (reader, stall_watch):
                if task in done and (error := task.exception()) is not None:
                    raise error
        return self.stats

    async def _read(self) -> None:
        async for item in self.link.events():
            if isinstance(item, Chunk):
                self._handle_chunk(item)
            else:
                self._handle_link(item)


def install_signal_handlers(stop: asyncio.Event) -> None:
    """First signal drains, second forces exit (like uvicorn)."""
    loop = asyncio.get_running_loop()

    def handler(signum: int) -> None:
        if stop.is_set():
            log.warning("second signal: forcing exit")
            os._exit(128 + signum)
        log.info("signal %s: shutting down (again to force)", signal.Signals(signum).name)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, handler, sig)
