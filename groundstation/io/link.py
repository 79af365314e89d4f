"""Serial link to the encoder board, chosen by URL like pyserial.

``/dev/ttyUSB0`` (a real board), a pty path (the emulated board),
``socket://127.0.0.1:5760`` (the emulator over TCP), ``loop://`` (tests),
``rfc2217://host:port``. Each received chunk is written to the raw frame log
and queued for the service as it arrives. When the port goes away the
supervisor reports it and reopens the same URL with exponential back-off, so
an unplugged board comes back without restarting the service.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import asdict, dataclass
from typing import Literal
from urllib.parse import urlsplit

import serial

from groundstation.core.errors import ConfigError, LinkIOError, UnavailableError
from groundstation.io.rawlog import RawLogWriter

log = logging.getLogger("tombo.link")

#: URL schemes pyserial's serial_for_url knows; a bare path has none.
SCHEMES = frozenset({"socket", "loop", "rfc2217", "spy", "alt", "hwgrep", "cp2110"})
DEFAULT_BAUD = 921600
#: How often a gone device path is looked for [s]: a replugged board is read again within about this
#: long of its device node coming back (an exponential back-off left the detector blind up to 0.7 s)
DEVICE_POLL_S = 0.02


def check_url(url: str) -> str:
    """Reject unknown schemes up front, naming the scheme (pyserial's own message is vaguer)."""
    if "://" in url:
        scheme = urlsplit(url).scheme.lower()
        if scheme not in SCHEMES:
            raise ConfigError(
                f"unknown serial URL scheme {scheme!r} in {url!r}; use a device path (/dev/ttyUSB0) "
                f"or one of {', '.join(s + '://' for s in sorted(SCHEMES))}"
            )
    elif not url:
        raise ConfigError("empty serial port; give a device path such as /dev/ttyUSB0 or a URL like socket://HOST:PORT")
    return url


def open_port(url: str, baudrate: int = DEFAULT_BAUD, timeout_s: float = 0.1) -> serial.SerialBase:
    """Open a port, turning the usual failures into errors that say what to do."""
    check_url(url)
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout_s, write_timeout=1.0)
    except serial.SerialException as exc:
        code = getattr(exc, "errno", None)
        text = str(exc)
        if code == errno.EACCES or "Permission denied" in text:
            hint = (
                "permission denied — add yourself to the dialout group "
                "(sudo usermod -aG dialout $USER) and log in again"
            )
        elif code == errno.ENOENT or "No such file" in text:
            hint = "no such device — is the board plugged in? (ls /dev/ttyUSB* /dev/ttyACM*)"
        elif code == errno.EBUSY or "busy" in text.lower():
            hint = "port busy — another program (a serial monitor, ModemManager) has it open"
        elif "refused" in text.lower():
            hint = "connection refused — is the emulator (tombo-gs emulate encoder --tcp PORT) running?"
        else:
            hint = text
        raise UnavailableError(f"cannot open {url}: {hint}") from exc
    except (OSError, ValueError) as exc:
        raise UnavailableError(f"cannot open {url}: {exc}") from exc


@dataclass(frozen=True, slots=True)
class Chunk:
    t_rx_ns: int  # wall clock, as in the raw log
    data: bytes
    t_mono_ns: int = 0  # monotonic clock at the read: the first stage timestamp of the hot path


@dataclass(frozen=True, slots=True)
class LinkEvent:
    kind: Literal["connected", "disconnected", "open_failed", "stalled", "resumed"]
    detail: str
    t_rx_ns: int


@dataclass(slots=True)
class LinkStats:
    url: str
    connected: bool = False
    bytes_rx: int = 0
    chunks_rx: int = 0
    bytes_tx: int = 0
    connects: int = 0
    disconnects: int = 0
    open_failures: int = 0
    last_error: str | None = None

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _fileno(port: serial.SerialBase) -> int | None:
    """The port's file descriptor, if it has one asyncio can watch (tty, pty, socket://)."""
    try:
        fd = port.fileno()
    except (AttributeError, NotImplementedError, OSError, serial.SerialException):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


class SerialLink:
    """Async reader of one serial URL with reconnects; use as ``async with``.

    Ports with a file descriptor (device paths, ptys, ``socket://``) are read
    on the event loop itself (``add_reader`` + one non-blocking ``os.read`` per
    readiness): no thread, no GIL hand-off, one chunk per wake-up. Ports
    without one (``loop://``, ``rfc2217://``) are read by a thread with
    ``read(max(1, in_waiting))``, whose chunks reach the loop through
    ``call_soon_threadsafe``.
    """

    def __init__(
        self,
        url: str,
        baudrate: int = DEFAULT_BAUD,
        *,
        reconnect: bool = True,
        backoff_min_s: float = 0.05,
        backoff_max_s: float = 2.0,
        raw_log: RawLogWriter | None = None,
        on_chunk: Callable[[Chunk], None] | None = None,
    ) -> None:
        """``on_chunk``, if given, is called on the event loop with each chunk as it arrives (the
        service's hot path: no queue hop); otherwise chunks come out of ``events()`` too."""
        self.url = check_url(url)
        self.on_chunk = on_chunk
        self.baudrate = baudrate
        self.reconnect = reconnect
        self.backoff_min_s = backoff_min_s
        self.backoff_max_s = backoff_max_s
        self.raw_log = raw_log
        self.stats = LinkStats(url=url)
        self._queue: asyncio.Queue[Chunk | LinkEvent | BaseException] = asyncio.Queue()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closing: asyncio.Future[str] | None = None
        self._supervisor: asyncio.Task[None] | None = None
        self._stop = threading.Event()
        self._port: serial.SerialBase | None = None
        self._port_lock = threading.Lock()

    async def __aenter__(self) -> SerialLink:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._closing = self._loop.create_future()
        first: serial.SerialBase | None = None
        if not self.reconnect:
            # Without reconnects the first open must work, and its error goes to the caller.
            first = await asyncio.to_thread(open_port, self.url, self.baudrate)
            self._attach(first)
        self._supervisor = asyncio.create_task(self._supervise(first), name=f"link:{self.url}")

    async def close(self) -> None:
        self._stop.set()
        if self._closing is not None and not self._closing.done():
            self._closing.set_result("closed")
        with self._port_lock:
            if self._port is not None:
                with contextlib.suppress(AttributeError, OSError, serial.SerialException):
                    self._port.cancel_read()
        if self._supervisor is not None:
            try:
                await asyncio.wait_for(self._supervisor, 3.0)
            except (TimeoutError, asyncio.CancelledError):
                self._supervisor.cancel()
        if self.raw_log is not None:
            self.raw_log.close()

    def unread_bytes(self) -> int:
        """Bytes the OS holds for us that this process has not read yet (0 when unknown or closed)."""
        with self._port_lock:
            port = self._port
            if port is None:
                return 0
            try:
                return int(port.in_waiting)
            except (serial.SerialException, OSError, AttributeError, NotImplementedError, TypeError):
                return 0

    def write(self, data: bytes) -> bool:
        """Send bytes to the board (commands); False when it is not connected."""
        with self._port_lock:
            port = self._port
            if port is None:
                return False
            try:
                port.write(data)
            except (serial.SerialException, OSError) as exc:
                log.warning("write to %s failed: %s", self.url, exc)
                return False
        self.stats.bytes_tx += len(data)
        return True

    async def events(self) -> AsyncIterator[Chunk | LinkEvent]:
        """Received chunks and connection changes, in order, until ``close``."""
        while True:
            item = await self._queue.get()
            if isinstance(item, BaseException):
                raise item
            yield item

    # --- connection supervisor ---------------------------------------------------

    def _received(self, data: bytes) -> Chunk:
        t_mono = time.monotonic_ns()
        t = time.time_ns()
        self.stats.bytes_rx += len(data)
        self.stats.chunks_rx += 1
        return Chunk(t, data, t_mono)

    def _keep(self, chunk: Chunk) -> None:
        """The chunk into the raw log, after the pipeline has had it: a full disk costs the log that chunk
        (counted in the writer) and never the detector its frames."""
        if self.raw_log is not None:
            self.raw_log.write(chunk.t_rx_ns, chunk.data)

    def _attach(self, port: serial.SerialBase) -> None:
        with self._port_lock:
            self._port = port
        self.stats.connected = True
        self.stats.connects += 1
        log.info("link %s connected", self.url, extra={"url": self.url})
        self._queue.put_nowait(LinkEvent("connected", self.url, time.time_ns()))

    async def _sleep_unless_closed(self, seconds: float) -> bool:
        """Sleep; True if the link was closed meanwhile."""
        assert self._closing is not None
        try:
            await asyncio.wait_for(asyncio.shield(self._closing), seconds)
        except TimeoutError:
            return False
        return True

    async def _wait_to_retry(self, backoff_s: float) -> bool:
        """Before the next open: a device path that is gone (a board unplugged) is watched every
        ``DEVICE_POLL_S`` and retried the moment it is back, however long it was away; anything else
        (a path that is there but would not open, a socket://) waits out the back-off. True if the link
        was closed meanwhile."""
        path = self.url if "://" not in self.url else None
        if path is None or os.path.exists(path):
            return await self._sleep_unless_closed(backoff_s)
        while not os.path.exists(path):
            if await self._sleep_unless_closed(DEVICE_POLL_S):
                return True
        return False

    def _open_failure(self, error: str) -> str:
        """A device that was open and is gone went away (unplugged, reset, its emulator stopped): not
        the "is it plugged in?" of a port that never opened."""
        path = self.url if "://" not in self.url else None
        if self.stats.connects and path is not None and not os.path.exists(path):
            return (
                f"the port {path} went away after {self.stats.connects} connection(s): the board was unplugged "
                "or reset, or its emulator stopped — waiting for it to come back"
            )
        return error

    async def _supervise(self, first: serial.SerialBase | None) -> None:
        backoff = self.backoff_min_s
        port = first
        attached = first is not None
        while not self._stop.is_set():
            if port is None:
                try:
                    port = await asyncio.to_thread(open_port, self.url, self.baudrate)
                except UnavailableError as exc:
                    self.stats.open_failures += 1
                    why = self._open_failure(str(exc))
                    self.stats.last_error = why
                    if self.stats.open_failures == 1 or self.stats.open_failures % 20 == 0:
                        log.warning("%s (retrying every %.2f s at most)", why, self.backoff_max_s)
                    self._queue.put_nowait(LinkEvent("open_failed", why, time.time_ns()))
                    if await self._wait_to_retry(backoff):
                        return
                    backoff = min(backoff * 2.0, self.backoff_max_s)
                    continue
            if not attached:
                self._attach(port)
            attached = False
            backoff = self.backoff_min_s
            fd = _fileno(port)
            if fd is None:
                reason = await asyncio.to_thread(self._read_in_thread, port)
            else:
                reason = await self._read_on_loop(fd)
            with self._port_lock:
                self._port = None
            with contextlib.suppress(OSError, serial.SerialException):
                port.close()
            port = None
            self.stats.connected = False
            if self._stop.is_set():
                return
            self.stats.disconnects += 1
            self.stats.last_error = reason
            log.warning("link %s lost: %s — reconnecting", self.url, reason, extra={"url": self.url})
            self._queue.put_nowait(LinkEvent("disconnected", reason, time.time_ns()))
            if not self.reconnect:
                self._queue.put_nowait(LinkIOError(f"link {self.url} lost: {reason}"))
                return
            if await self._sleep_unless_closed(self.backoff_min_s):
                return

    async def _read_on_loop(self, fd: int) -> str:
        loop = asyncio.get_running_loop()
        lost: asyncio.Future[str] = loop.create_future()
        os.set_blocking(fd, False)
        put = self.on_chunk or self._queue.put_nowait

        def on_readable() -> None:
            try:
                data = os.read(fd, 65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if not lost.done():
                    lost.set_result(exc.strerror or str(exc))
                return
            if not data:
                if not lost.done():
                    lost.set_result("end of file: the device or peer closed the connection")
                return
            chunk = self._received(data)
            put(chunk)
            self._keep(chunk)

        loop.add_reader(fd, on_readable)
        try:
            assert self._closing is not None
            done, _ = await asyncio.wait({lost, self._closing}, return_when=asyncio.FIRST_COMPLETED)
            return lost.result() if lost in done else "closed"
        finally:
            loop.remove_reader(fd)
            if not lost.done():
                lost.cancel()

    def _read_in_thread(self, port: serial.SerialBase) -> str:
        assert self._loop is not None
        loop = self._loop
        while not self._stop.is_set():
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError) as exc:
                return str(exc) or type(exc).__name__
            if data:
                chunk = self._received(data)
                try:
                    loop.call_soon_threadsafe(self.on_chunk or self._queue.put_nowait, chunk)
                except RuntimeError:
                    return "event loop closed"
                self._keep(chunk)
        return "closed"
