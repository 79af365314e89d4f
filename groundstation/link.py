"""Serial link to the encoder board, chosen by URL like pyserial.

``/dev/ttyUSB0`` (a real board), a pty path (the emulated board),
``socket://127.0.0.1:5760`` (the emulator over TCP), ``loop://`` (tests),
``rfc2217://host:port``. A reader thread does the blocking reads with
``read(max(1, in_waiting))`` (a plain large read with a timeout batches bytes
and adds ~100 ms), writes each chunk to the raw frame log, and hands it to
asyncio with ``call_soon_threadsafe``. When the port goes away the thread
reports it and reopens the same URL with exponential back-off, so an
unplugged board comes back without restarting the service.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import asdict, dataclass
from typing import Literal
from urllib.parse import urlsplit

import serial

from groundstation.errors import ConfigError, LinkIOError, UnavailableError
from groundstation.rawlog import RawLogWriter

log = logging.getLogger("tombo.link")

#: URL schemes pyserial's serial_for_url knows; a bare path has none.
SCHEMES = frozenset({"socket", "loop", "rfc2217", "spy", "alt", "hwgrep", "cp2110"})
DEFAULT_BAUD = 921600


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
    t_rx_ns: int
    data: bytes


@dataclass(frozen=True, slots=True)
class LinkEvent:
    kind: Literal["connected", "disconnected", "open_failed"]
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


class SerialLink:
    """Async reader of one serial URL with reconnects; use as ``async with``."""

    def __init__(
        self,
        url: str,
        baudrate: int = DEFAULT_BAUD,
        *,
        reconnect: bool = True,
        backoff_min_s: float = 0.05,
        backoff_max_s: float = 2.0,
        raw_log: RawLogWriter | None = None,
    ) -> None:
        self.url = check_url(url)
        self.baudrate = baudrate
        self.reconnect = reconnect
        self.backoff_min_s = backoff_min_s
        self.backoff_max_s = backoff_max_s
        self.raw_log = raw_log
        self.stats = LinkStats(url=url)
        self._queue: asyncio.Queue[Chunk | LinkEvent | BaseException] = asyncio.Queue()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: serial.SerialBase | None = None
        self._port_lock = threading.Lock()

    async def __aenter__(self) -> SerialLink:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        if not self.reconnect:
            # Without reconnects the first open must work, and its error goes to the caller.
            port = await asyncio.to_thread(open_port, self.url, self.baudrate)
            self._attach(port)
        self._thread = threading.Thread(target=self._run, name=f"link:{self.url}", daemon=True)
        self._thread.start()

    async def close(self) -> None:
        self._stop.set()
        with self._port_lock:
            if self._port is not None:
                with contextlib.suppress(AttributeError, OSError, serial.SerialException):
                    self._port.cancel_read()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 2.0)
        if self.raw_log is not None:
            self.raw_log.close()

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

    # --- reader thread -------------------------------------------------------

    def _post(self, item: Chunk | LinkEvent | BaseException) -> None:
        assert self._loop is not None
        try:
            self._loop.call_soon_threadsafe(self._queue.put_nowait, item)
        except RuntimeError:
            self._stop.set()  # the loop is gone: nobody is listening any more

    def _attach(self, port: serial.SerialBase) -> None:
        with self._port_lock:
            self._port = port
        self.stats.connected = True
        self.stats.connects += 1
        log.info("link %s connected", self.url, extra={"url": self.url})

    def _run(self) -> None:
        backoff = self.backoff_min_s
        while not self._stop.is_set():
            if self._port is None:
                try:
                    port = open_port(self.url, self.baudrate)
                except UnavailableError as exc:
                    self.stats.open_failures += 1
                    self.stats.last_error = str(exc)
                    if self.stats.open_failures == 1 or self.stats.open_failures % 20 == 0:
                        log.warning("%s (retrying every %.2f s at most)", exc, self.backoff_max_s)
                    self._post(LinkEvent("open_failed", str(exc), time.time_ns()))
                    if not self.reconnect:
                        self._post(exc)
                        return
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2.0, self.backoff_max_s)
                    continue
                self._attach(port)
            backoff = self.backoff_min_s
            self._post(LinkEvent("connected", self.url, time.time_ns()))
            reason = self._read_until_error()
            with self._port_lock:
                port, self._port = self._port, None
            if port is not None:
                with contextlib.suppress(OSError, serial.SerialException):
                    port.close()
            self.stats.connected = False
            if self._stop.is_set():
                return
            self.stats.disconnects += 1
            self.stats.last_error = reason
            log.warning("link %s lost: %s — reconnecting", self.url, reason, extra={"url": self.url})
            self._post(LinkEvent("disconnected", reason, time.time_ns()))
            if not self.reconnect:
                self._post(LinkIOError(f"link {self.url} lost: {reason}"))
                return
            self._stop.wait(self.backoff_min_s)

    def _read_until_error(self) -> str:
        port = self._port
        assert port is not None
        while not self._stop.is_set():
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError) as exc:
                return str(exc) or type(exc).__name__
            if data:
                t = time.time_ns()
                self.stats.bytes_rx += len(data)
                self.stats.chunks_rx += 1
                if self.raw_log is not None:
                    self.raw_log.write(t, data)
                self._post(Chunk(t, data))
        return "closed"
