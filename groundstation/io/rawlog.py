"""Raw frame log: the exact bytes read from the board, each chunk with its receive time, and the
autopilot's motor commands as the detector was fed them, so that ``replay`` decides as the flight did.

Format 2 (written today): the magic line ``TOMBORAW2\\n``, then records of ``<q B I`` (receive time in
ns since the epoch, kind, length) followed by that many bytes. Kind 0 is a chunk from the board; kind 1
is one motor-command sample: ``<q d B`` (receive time of the last board chunk handled before it, the
board-clock time the detector was given, the number of motors) and that many float64 throttle %;
kind 2 is a restart of the speed windows after a reconnect: ``<q`` (the last chunk handled before it);
kind 3 is the detector's command model as it changed (at the start, when identified in flight):
``<q`` (the last chunk handled before it) and a UTF-8 JSON object.
Format 1 (``TOMBORAW1\\n``, ``<q I`` records of board bytes only) still reads. Append-only, so a
crash loses at most the record being written; ``replay`` feeds the bytes through the same decoder as
the live link and the commands to the detector where the live service fed them.
"""

from __future__ import annotations

import contextlib
import errno
import json
import struct
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from groundstation.core.errors import ConfigError

MAGIC = b"TOMBORAW2\n"
MAGIC_V1 = b"TOMBORAW1\n"
RECORD = struct.Struct("<qBI")
RECORD_V1 = struct.Struct("<qI")
COMMANDS_HEAD = struct.Struct("<qdB")
KIND_CHUNK = 0
KIND_COMMANDS = 1
KIND_RESTART = 2
KIND_MODEL = 3
AFTER = struct.Struct("<q")


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """One motor-command sample as the live detector got it."""

    t_rx_ns: int  # receive time, ns since the epoch
    after_chunk_ns: int  # receive time of the last board chunk handled before it (0: none yet)
    t_board_s: float  # the board-clock time the detector was given
    command_pct: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class ModelRecord:
    """The detector's command model changed here (``RotorResidualDetector.model()``)."""

    t_rx_ns: int
    after_chunk_ns: int
    model: dict[str, Any]


@dataclass(frozen=True, slots=True)
class RestartRecord:
    """The live service restarted its speed windows here (the board reconnected)."""

    t_rx_ns: int
    after_chunk_ns: int


Record = tuple[int, bytes] | CommandRecord | RestartRecord | ModelRecord


class RawLogWriter:
    """Appends records; a write that fails (disk full, read-only, a quota) never raises into the reader.

    The file is unbuffered, so a record is either on disk or counted lost: a record cut short by a full
    disk is truncated away before the next good one, and the log stays readable to the end. ``failing``
    says why while writes fail; ``chunks_lost`` and ``bytes_lost`` what the log is missing."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        if not fresh:
            with open(self.path, "rb") as fh:
                head = fh.read(len(MAGIC))
            if head != MAGIC:  # appending format-2 records to another file would corrupt it
                raise ConfigError(
                    f"raw log {self.path} exists and is not a format-2 Tombo raw log ({head[:10]!r}): "
                    "appending would corrupt it — give a new --raw-log path"
                )
        self._fh: BinaryIO = open(self.path, "ab", buffering=0)  # noqa: SIM115 - closed in close()
        #: the link's reader thread writes chunks while the event loop writes commands
        self._lock = threading.Lock()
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
        with self._lock:
            return self._append(t_rx_ns, KIND_CHUNK, data)

    def write_commands(self, t_rx_ns: int, after_chunk_ns: int, t_board_s: float, command_pct: Sequence[float]) -> bool:
        """Append one motor-command sample as the detector was fed it."""
        body = COMMANDS_HEAD.pack(after_chunk_ns, t_board_s, len(command_pct)) + struct.pack(
            f"<{len(command_pct)}d", *command_pct
        )
        with self._lock:
            return self._append(t_rx_ns, KIND_COMMANDS, body)

    def write_restart(self, t_rx_ns: int, after_chunk_ns: int) -> bool:
        """Append the point where the service restarted its speed windows (a reconnect)."""
        with self._lock:
            return self._append(t_rx_ns, KIND_RESTART, AFTER.pack(after_chunk_ns))

    def write_model(self, t_rx_ns: int, after_chunk_ns: int, model: dict[str, Any]) -> bool:
        """Append the detector's command model where it changed."""
        with self._lock:
            return self._append(t_rx_ns, KIND_MODEL, AFTER.pack(after_chunk_ns) + json.dumps(model).encode())

    def _append(self, t_rx_ns: int, kind: int, data: bytes) -> bool:
        if self._fh.closed:
            return False  # the session is closing: a command or a chunk after the log's end has no place in it
        record = self._magic + RECORD.pack(t_rx_ns, kind, len(data)) + data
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
        with self._lock:
            if self._fh.closed:
                return
            with contextlib.suppress(OSError):  # a full disk at close loses nothing more than it already has
                self._fh.truncate(self._good_end)
            self._fh.close()


def read_raw_records(path: str | Path) -> Iterator[Record]:
    """Yield each board chunk as (t_rx_ns, bytes), each command sample as a ``CommandRecord`` and each
    restart as a ``RestartRecord``, in the file's order; a record cut short by a crash ends the log
    cleanly, an unknown kind is skipped."""
    with open(path, "rb") as fh:
        magic = fh.read(len(MAGIC))
        if magic not in (MAGIC, MAGIC_V1):
            raise ValueError(f"{path} is not a Tombo raw frame log (missing {MAGIC!r} header)")
        head_format = RECORD if magic == MAGIC else RECORD_V1
        while True:
            head = fh.read(head_format.size)
            if len(head) < head_format.size:
                return
            if magic == MAGIC:
                t_ns, kind, n = RECORD.unpack(head)
            else:
                (t_ns, n), kind = RECORD_V1.unpack(head), KIND_CHUNK
            data = fh.read(n)
            if len(data) < n:
                return
            if kind == KIND_CHUNK:
                yield t_ns, data
            elif kind == KIND_COMMANDS and n >= COMMANDS_HEAD.size:
                after, t_board, count = COMMANDS_HEAD.unpack_from(data)
                if n == COMMANDS_HEAD.size + 8 * count:
                    values = struct.unpack_from(f"<{count}d", data, COMMANDS_HEAD.size)
                    yield CommandRecord(t_ns, after, t_board, values)
            elif kind == KIND_RESTART and n == AFTER.size:
                yield RestartRecord(t_ns, AFTER.unpack(data)[0])
            elif kind == KIND_MODEL and n > AFTER.size:
                try:
                    model = json.loads(data[AFTER.size :].decode())
                except (UnicodeDecodeError, ValueError):
                    continue  # a record the log cannot read is skipped, as an unknown kind
                if isinstance(model, dict):
                    yield ModelRecord(t_ns, AFTER.unpack_from(data)[0], model)


#: how many records ``in_live_order`` holds back: a reader thread writes a chunk a few chunks ahead of
#: the event loop that handles it (and writes the commands)
LOOKAHEAD_RECORDS = 256


def in_live_order(records: Iterable[Record], lookahead: int = LOOKAHEAD_RECORDS) -> Iterator[Record]:
    """The records in the order the live service handled them: each command, restart or model change
    right after the last chunk handled before it (and after any placed there before it). The file may
    hold it a few chunks later (the board read on a thread writes a chunk after handing it on), or before
    its chunk (the loop handled the chunk and wrote the command while the thread was still writing): such
    a record waits for its chunk, or goes before the first later one if its chunk never came (a full
    disk). ``after`` 0: before any chunk of its session, where the file has it."""
    held: deque[Record] = deque()
    waiting: list[Record] = []  # records whose chunk has not come yet

    def _after(record: Record) -> int:
        return 0 if isinstance(record, tuple) else record.after_chunk_ns

    newest = -1  # receive time of the newest chunk read

    def place(record: Record) -> None:
        after = 0 if isinstance(record, tuple) else record.after_chunk_ns
        at = len(held) if after <= 0 else 0
        if after > 0:
            for i in range(len(held) - 1, -1, -1):
                item = held[i]
                if isinstance(item, tuple) and item[0] <= after:
                    at = i + 1
                    break
        while at < len(held) and not isinstance(held[at], tuple):
            at += 1
        held.insert(at, record)

    for record in records:
        if isinstance(record, tuple):
            for w in [w for w in waiting if _after(w) < record[0]]:
                waiting.remove(w)
                held.append(w)  # its chunk never came: before this later one
            held.append(record)
            newest = max(newest, record[0])
            for w in [w for w in waiting if _after(w) == record[0]]:
                waiting.remove(w)
                held.append(w)
        elif record.after_chunk_ns > newest and record.after_chunk_ns > 0:
            waiting.append(record)
        else:
            place(record)
        while len(held) > lookahead:
            yield held.popleft()
    yield from held
    yield from waiting


def read_raw_log(path: str | Path) -> Iterator[tuple[int, bytes]]:
    """Yield (t_rx_ns, bytes) of the board's chunks alone."""
    for record in read_raw_records(path):
        if isinstance(record, tuple):
            yield record
