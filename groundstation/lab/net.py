"""A free port on this machine for an emulated session's sockets (the one copy the benches and tests share)."""

from __future__ import annotations

import socket


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port nothing listens on now (TCP by default; ``socket.SOCK_DGRAM`` for UDP). Another process may take
    it before ours binds it, which on one test machine is rare enough; a fixed port would collide always."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_port() -> int:
    return free_port(socket.SOCK_DGRAM)
