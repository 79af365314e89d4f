"""The REST token file: written once the API serves, and never over the one a live service holds.

A service started without ``TOMBO_GS_TOKEN`` makes a token and leaves it where ``tombo-gs command``
looks (``runs/<vehicle>/api-token``, mode 600). Two services of one vehicle in one folder (a second
``sim`` beside a running one, on another port) used to rewrite each other's file, and the first one's
operator was locked out of their own flight. The holder keeps an advisory lock on ``api-token.lock``
for as long as it serves (the kernel drops it when the process dies, however it dies); the lock file
says which process holds it and where it serves. A second service writes its token beside it, in
``api-token.<port>``, and says so.
"""

from __future__ import annotations

import fcntl
import logging
import os
from pathlib import Path

log = logging.getLogger("tombo.token")


def token_path_for(default: Path, port: int | None) -> Path:
    """The token file ``tombo-gs command`` reads for a service on ``port``: that port's own file when a
    second service wrote one, else the default."""
    if port is not None:
        own = default.with_name(f"{default.name}.{port}")
        if own.exists():
            return own
    return default


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` (mode 600) in one rename: a reader sees the old token or the new one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


class TokenFile:
    """This service's claim on its vehicle's token file; ``release`` (at stop) gives it up."""

    def __init__(self, path: Path, token: str, port: int, api_url: str) -> None:
        self.path = path
        self.token = token
        self.port = port
        self.api_url = api_url
        self.written: Path | None = None
        self._lock_fd: int | None = None

    @property
    def lock_path(self) -> Path:
        return self.path.with_name(self.path.name + ".lock")

    def claim(self) -> Path:
        """Write the token where ``command`` finds it; returns the file written."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            self.written = self.path.with_name(f"{self.path.name}.{self.port}")
            _write_private(self.written, self.token + "\n")
            log.warning(
                "%s belongs to a live service (%s) and is left as it is; this service's REST token is in %s "
                "(tombo-gs command --api %s finds it)",
                self.path,
                owner,
                self.written,
                self.api_url,
            )
            return self.written
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}, REST {self.api_url}\n".encode(), 0)
        self._lock_fd = fd
        _write_private(self.path, self.token + "\n")
        self.written = self.path
        log.warning("no TOMBO_GS_TOKEN set: this run's REST token is in %s (mode 600)", self.path)
        return self.path

    def release(self) -> None:
        """A second service's own file goes with it; the holder's token stays (a stale token opens
        nothing) and its lock is dropped."""
        if self.written is not None and self.written != self.path:
            self.written.unlink(missing_ok=True)
        if self._lock_fd is not None:
            os.ftruncate(self._lock_fd, 0)
            os.close(self._lock_fd)
            self._lock_fd = None
