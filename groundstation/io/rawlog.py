"""Raw frame log: the exact bytes read from the board, each chunk with its receive time.

Format: the magic line ``TOMBORAW1\\n``, then records of ``<q I`` (receive time
in ns since the epoch, length) followed by that many bytes. Append-only, so a
crash loses at most the chunk being written; ``replay`` feeds the bytes through
the same decoder as the live link.
"""

from __future__ import annotations

import contextlib
import errno
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

MAGIC = b"TOMBORAW1\n"
RECORD = struct.Struct("<qI")


class RawLogWriter:
    """Appends records; a write that fails (disk full, read-only, a quota) never raises into the reader.

    The file is unbuffered, so a record is either on disk or counted lost: a record cut short by a full
    disk is truncated away before the next good one, and the log stays readable to the end. ``failing``
    says why while writes fail; ``chunks_lost`` and ``bytes_lost`` what the log is missing."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        self._fh: BinaryIO = open(self.path, "ab", buffering=0)  # noqa: SIM115 - closed in close()
        #: a header a full disk kept out at the start goes in with the first record that fits
        self._magic = b""
        if fresh:
            try:
                if self._fh.write(MAGIC) != len(MAGIC):
                    raise OSError(errno.ENOSPC, "short write")
            except OSError:
                self._magic = MAGIC
        self._good_end = 0 if self._magic else self.path.stat().st_size
        self.bytes_written = 0
        self.failing: str | None = None
        self.failed_since_s: float | None = None  # wall clock
        self.chunks_lost = 0
        self.bytes_lost = 0
        self.failures = 0  # how many times writes started failing

    def write(self, t_rx_ns: int, data: bytes) -> bool:
        """Append one chunk; False (and counted) when it could not be written."""
        record = self._magic + RECORD.pack(t_rx_ns, len(data)) + data
        try:
            if self.failing is not None or self._magic:
                self._fh.truncate(self._good_end)  # drop a record a full disk cut short
            written = self._fh.write(record)
            if written != len(record):
                raise OSError(errno.ENOSPC, f"short write ({written} of {len(record)} bytes)")
        except OSError as exc:
            if self.failing is None:
                self.failures += 1
                self.failed_since_s = time.time()
            self.failing = f"{type(exc).__name__}: {exc.strerror or exc}"
            self.chunks_lost += 1
            self.bytes_lost += len(data)
            return False
        self._good_end += len(record)
        self._magic = b""
        self.bytes_written += len(data)
        if self.failing is not None:
            self.failing = None
            self.failed_since_s = None
        return True

    def close(self) -> None:
        with contextlib.suppress(OSError):  # a full disk at close loses nothing more than it already has
            self._fh.truncate(self._good_end)
        self._fh.close()


def read_raw_log(path: str | Path) -> Iterator[tuple[int, bytes]]:
    """Yield (t_rx_ns, bytes); a record cut short by a crash ends the log cleanly."""
    with open(path, "rb") as fh:
        if fh.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{path} is not a Tombo raw frame log (missing {MAGIC!r} header)")
        while True:
            head = fh.read(RECORD.size)
            if len(head) < RECORD.size:
                return
            t_ns, n = RECORD.unpack(head)
            data = fh.read(n)
            if len(data) < n:
                return
            yield t_ns, data
