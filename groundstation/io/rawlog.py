"""Raw frame log: the exact bytes read from the board, each chunk with its receive time.

Format: the magic line ``TOMBORAW1\\n``, then records of ``<q I`` (receive time
in ns since the epoch, length) followed by that many bytes. Append-only, so a
crash loses at most the chunk being written; ``replay`` feeds the bytes through
the same decoder as the live link.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

MAGIC = b"TOMBORAW1\n"
RECORD = struct.Struct("<qI")


class RawLogWriter:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        self._fh: BinaryIO = open(self.path, "ab")  # noqa: SIM115 - closed in close()
        if fresh:
            self._fh.write(MAGIC)
            self._fh.flush()
        self.bytes_written = 0

    def write(self, t_rx_ns: int, data: bytes) -> None:
        self._fh.write(RECORD.pack(t_rx_ns, len(data)) + data)
        self._fh.flush()
        self.bytes_written += len(data)

    def close(self) -> None:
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
