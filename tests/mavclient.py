"""A minimal MAVLink ground station for tests: a real UDP socket and pymavlink's codec, nothing mocked."""

from __future__ import annotations

import os
import socket
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink


class MavClient:
    """Listens where the emulator sends (like ``udpin://0.0.0.0:PORT``) and replies to it."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.peer: tuple[str, int] | None = None
        self.last: dict[str, Any] = {}

    def close(self) -> None:
        self.sock.close()

    def recv(self, timeout_s: float = 1.0) -> list[Any]:
        deadline = time.monotonic() + timeout_s
        out: list[Any] = []
        while time.monotonic() < deadline and not out:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.peer = addr
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self.last[m.get_type()] = m
                    out.append(m)
        return out

    def wait(self, kind: str, timeout_s: float = 5.0, cond=lambda m: True) -> Any:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.recv(0.2):
                if m.get_type() == kind and cond(m):
                    return m
        raise TimeoutError(f"no {kind} within {timeout_s} s")

    def send(self, msg: Any) -> None:
        if self.peer is None:
            self.recv(2.0)
        assert self.peer is not None, "emulator has not spoken yet"
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> int:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        ack = self.wait("COMMAND_ACK", timeout_s, lambda m: m.command == cmd)
        return int(ack.result)

    def mode(self) -> tuple[int, int, bool]:
        hb = self.wait("HEARTBEAT", 3.0)
        return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF, bool(hb.base_mode & 128)
