"""The ports a board is served on: a pty (with a stable symlink that survives unplug and replug) or a TCP
server (``socket://``)."""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import time
import tty
from pathlib import Path


class PtyPort:
    """The board's end of a pty; the service opens ``path`` (or the stable ``link``)."""

    def __init__(self, link: str | Path | None = None) -> None:
        self.link = Path(link) if link else None
        self.master: int | None = None
        self.slave: int | None = None
        self.slave_path = ""

    @property
    def path(self) -> str:
        return str(self.link) if self.link else self.slave_path

    def open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self.slave = master, slave
        self.slave_path = os.ttyname(slave)
        if self.link:
            self.link.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.link.with_name(self.link.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.slave_path)
            tmp.replace(self.link)

    @property
    def connected(self) -> bool:
        return self.master is not None

    def write(self, data: bytes) -> bool:
        if self.master is None:
            return False
        try:
            n = os.write(self.master, data)
        except BlockingIOError:
            return False
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EAGAIN):
                return False
            raise
        if n < len(data):
            # Partial write on a full buffer: finish it so no frame is cut in half.
            rest = data[n:]
            deadline = time.monotonic() + 0.05
            while rest and time.monotonic() < deadline:
                try:
                    rest = rest[os.write(self.master, rest) :]
                except BlockingIOError:
                    time.sleep(0.0002)
        return True

    def read(self) -> bytes:
        if self.master is None:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def unplug(self) -> None:
        """Like pulling the USB cable: the device goes away, readers get an I/O error."""
        for fd in (self.master, self.slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = None
        if self.link:
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()

    def close(self) -> None:
        self.unplug()


class TcpPort:
    """A TCP server that streams to one client at a time (``socket://HOST:PORT``)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.host = host
        self.requested_port = port
        self.server: socket.socket | None = None
        self.client: socket.socket | None = None
        self.port = port

    @property
    def path(self) -> str:
        return f"socket://{self.host}:{self.port}"

    def open(self) -> None:
        srv = socket.create_server((self.host, self.requested_port or self.port), reuse_port=False)
        srv.setblocking(False)
        self.server = srv
        self.port = srv.getsockname()[1]

    @property
    def connected(self) -> bool:
        return self.server is not None

    def _accept(self) -> None:
        if self.server is None or self.client is not None:
            return
        try:
            conn, _ = self.server.accept()
        except BlockingIOError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = conn

    def write(self, data: bytes) -> bool:
        self._accept()
        if self.client is None:
            return False
        try:
            self.client.sendall(data)
        except (BlockingIOError, BrokenPipeError, ConnectionResetError):
            self._drop_client()
            return False
        return True

    def read(self) -> bytes:
        if self.client is None:
            return b""
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            self._drop_client()
            return b""
        if not data:
            self._drop_client()
        return data

    def _drop_client(self) -> None:
        if self.client is not None:
            with contextlib.suppress(OSError):
                self.client.close()
        self.client = None

    def unplug(self) -> None:
        self._drop_client()
        if self.server is not None:
            with contextlib.suppress(OSError):
                self.server.close()
        self.server = None

    def close(self) -> None:
        self.unplug()


Port = PtyPort | TcpPort
