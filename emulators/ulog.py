"""A ULog writer for the emulated PX4: the motor outputs PX4 would log (``actuator_outputs``) and the
parameters that say how to read them, in PX4's own log format, so ``tombo-gs replay --ulog`` meets the
emulated flight as it meets a real one (pyulog reads both).

Only what the replay needs is written: the header, the flag bits, one format, the parameters, and
``actuator_outputs`` samples with PX4's boot-time stamps (format: PX4's ULog file format page).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import BinaryIO

HEADER = b"ULog\x01\x12\x35" + b"\x01"  # magic, version 1
ACTUATOR_OUTPUTS_FORMAT = "actuator_outputs:uint64_t timestamp;uint32_t noutputs;float[16] output;"
ACTUATOR_OUTPUTS = struct.Struct("<QI16f")
MSG_ID = 0


class ULogWriter:
    """Appends ``actuator_outputs`` samples to a new ULog file; ``close`` when the flight ends."""

    def __init__(self, path: str | Path, start_us: int, params: Mapping[str, tuple[float, bool]]) -> None:
        """``params``: name -> (value, is INT32), written as the log's initial parameters."""
        self.path = Path(path)
        #: why the log stopped (a full disk, a read-only folder): the emulated vehicle flies on without it
        self.failed: str | None = None
        self.samples = 0
        try:
            self._fh: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            self._fh = None
            self.failed = f"{type(exc).__name__}: {exc}"
            return
        self._write(HEADER + struct.pack("<Q", start_us))
        self._message("B", bytes(8) + bytes(8) + bytes(24))  # flag bits: no compat/incompat flags, no appendix
        self._message("F", ACTUATOR_OUTPUTS_FORMAT.encode())
        self._message("I", self._key_value("char[8] sys_name", b"Tombo-GS"))
        for name, (value, is_int) in sorted(params.items()):
            key = f"{'int32_t' if is_int else 'float'} {name}"
            packed = struct.pack("<i", int(value)) if is_int else struct.pack("<f", float(value))
            self._message("P", self._key_value(key, packed))
        self._message("A", struct.pack("<BH", 0, MSG_ID) + b"actuator_outputs")

    def _write(self, data: bytes) -> None:
        if self._fh is None:
            return
        try:
            self._fh.write(data)
        except OSError as exc:  # the flight is not the log's to end
            self.failed = f"{type(exc).__name__}: {exc}"
            self.close()

    @staticmethod
    def _key_value(key: str, value: bytes) -> bytes:
        k = key.encode()
        return struct.pack("<B", len(k)) + k + value

    def _message(self, kind: str, body: bytes) -> None:
        self._write(struct.pack("<HB", len(body), ord(kind)) + body)

    def actuator_outputs(self, t_us: int, outputs: Sequence[float]) -> None:
        if self._fh is None:
            return
        values = [float(v) for v in outputs][:16]
        values += [0.0] * (16 - len(values))
        self._message("D", struct.pack("<H", MSG_ID) + ACTUATOR_OUTPUTS.pack(t_us, len(outputs), *values))
        self.samples += 1

    def close(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                fh.close()  # the buffered tail may not fit on a full disk either
            except OSError as exc:
                self.failed = self.failed or f"{type(exc).__name__}: {exc}"
