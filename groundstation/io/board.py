"""Talking to the encoder board as a device: its hello, its rate and PPR, a ping (``tombo-gs board``).

Blocking, for the command line and a first contact at the bench: the service itself configures the
board through its running link (``service.EncoderService``). Every failure comes back as an error
that says what to check.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from groundstation.core.errors import ConfigError, LinkTimeoutError
from groundstation.core.protocol import (
    AMT10E3_PPR,
    RATE_MAX_HZ,
    RATE_MIN_HZ,
    DecodeError,
    Frame,
    FrameDecoder,
    Hello,
    HelloRequest,
    Ping,
    SetPpr,
    SetRate,
    Status,
    StatusCode,
    encode_frame,
)
from groundstation.io.link import DEFAULT_BAUD, open_port

#: How long the board may take to answer [s] (it answers within one frame period; 50 Hz is 20 ms).
ANSWER_TIMEOUT_S = 3.0

_WHY = {
    DecodeError.RANGE: "the value is outside what the firmware accepts",
    DecodeError.TYPE: "the firmware does not know this command (older firmware?)",
    DecodeError.BAUD: "the UART's baud rate cannot carry that many frames (921600 baud: 3072 Hz at most)",
}


def nack_reason(status: Status) -> str:
    try:
        return _WHY.get(DecodeError(status.value), f"error {status.value}")
    except ValueError:
        return f"error {status.value}"


class Board:
    """An open connection to the board; use as a context manager."""

    def __init__(self, url: str, baud: int = DEFAULT_BAUD) -> None:
        self.url = url
        self.baud = baud
        self.port = open_port(url, baud, timeout_s=0.05)
        self.decoder = FrameDecoder()
        self._seq = 0

    def __enter__(self) -> Board:
        return self

    def __exit__(self, *exc: object) -> None:
        self.port.close()

    def _send(self, body: SetRate | SetPpr | Ping | HelloRequest) -> None:
        self._seq = (self._seq + 1) & 0xFFFF
        self.port.write(encode_frame(Frame(self._seq, 0, body)))
        self.port.flush()

    def _wait(self, want: Callable[[Frame], bool], what: str, timeout_s: float = ANSWER_TIMEOUT_S) -> Frame:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            data = self.port.read(max(1, self.port.in_waiting))
            for frame in self.decoder.feed(data):
                if want(frame):
                    return frame
        raise LinkTimeoutError(
            f"no {what} from {self.url} in {timeout_s:.0f} s — is the board running the tombo firmware, and at "
            f"{self.baud} baud? (frames seen: {self.decoder.stats.frames}, CRC errors: {self.decoder.stats.crc_errors})"
        )

    def hello(self) -> Hello:
        self._send(HelloRequest())
        frame = self._wait(lambda f: isinstance(f.body, Hello), "hello")
        assert isinstance(frame.body, Hello)
        return frame.body

    def _command(self, body: SetRate | SetPpr, name: str, accepts: str = "") -> Hello:
        self._send(body)
        frame = self._wait(
            lambda f: isinstance(f.body, Status) and f.body.code in (StatusCode.ACK, StatusCode.NACK),
            f"answer to {name}",
        )
        assert isinstance(frame.body, Status)
        if frame.body.code == StatusCode.NACK:
            why = nack_reason(frame.body)
            raise ConfigError(f"the board refused {name}: {why}{'' if 'baud' in why else accepts}")
        return self.hello()

    def set_rate(self, rate_hz: int) -> Hello:
        hello = self._command(
            SetRate(rate_hz),
            f"SET_RATE {rate_hz} Hz",
            f" (the firmware takes {RATE_MIN_HZ}..{RATE_MAX_HZ} Hz, up to what {self.baud} baud carries)",
        )
        if hello.rate_hz != rate_hz:
            raise ConfigError(f"the board acknowledged {rate_hz} Hz but reports {hello.rate_hz} Hz")
        return hello

    def set_ppr(self, ppr: int) -> Hello:
        hello = self._command(
            SetPpr(ppr), f"SET_PPR {ppr}", f" (the AMT10E3's DIP settings: {', '.join(map(str, AMT10E3_PPR))})"
        )
        if hello.ppr != ppr:
            raise ConfigError(f"the board acknowledged {ppr} PPR but reports {hello.ppr}")
        return hello

    def ping(self, token: int = 0x7B0B0) -> float:
        """Round trip in ms."""
        t0 = time.perf_counter()
        self._send(Ping(token))
        self._wait(lambda f: isinstance(f.body, Status) and f.body.code == StatusCode.PONG, "pong")
        return (time.perf_counter() - t0) * 1e3
