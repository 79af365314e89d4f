"""MAVLink's ESC_INFO (290) and ESC_STATUS (291) for pymavlink, which generates no code for them.

PX4 streams both (since v1.12: its mavlink module's ESC_INFO and ESC_STATUS streams, 10 Hz on an onboard
link), but MAVLink's common.xml still marks them work-in-progress and pymavlink's dialects leave such
messages out. Written here from their definitions in common.xml -- field names, types and array lengths
in declaration order -- with the wire order (largest type first) and the CRC extra byte derived from
them; import checks the derived bytes against the published ones (251, 10), so a field typed wrong here
fails loudly instead of producing messages that MAVSDK or QGroundControl silently drop. Importing this
module also registers both with pymavlink's common dialect for decoding.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from typing import ClassVar

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

MAVLINK_MSG_ID_ESC_INFO = 290
MAVLINK_MSG_ID_ESC_STATUS = 291
ESC_CONNECTION_TYPE_PPM = 0  # MAVLink's ESC_CONNECTION_TYPE: PWM (PPM) ESCs
ESC_CONNECTION_TYPE_DSHOT = 5
TEMPERATURE_UNKNOWN = 32767  # INT16_MAX: "not supplied by the ESC"

#: (type, name, array length or 0) in common.xml's declaration order
_ESC_INFO_FIELDS = (
    ("uint8_t", "index", 0),
    ("uint64_t", "time_usec", 0),
    ("uint16_t", "counter", 0),
    ("uint8_t", "count", 0),
    ("uint8_t", "connection_type", 0),
    ("uint8_t", "info", 0),
    ("uint16_t", "failure_flags", 4),
    ("uint32_t", "error_count", 4),
    ("int16_t", "temperature", 4),
)
_ESC_STATUS_FIELDS = (
    ("uint8_t", "index", 0),
    ("uint64_t", "time_usec", 0),
    ("int32_t", "rpm", 4),
    ("float", "voltage", 4),
    ("float", "current", 4),
)
#: MAVLink type -> (size in bytes, struct code)
_TYPES = {
    "uint8_t": (1, "B"), "int16_t": (2, "h"), "uint16_t": (2, "H"), "int32_t": (4, "i"), "uint32_t": (4, "I"),
    "float": (4, "f"), "uint64_t": (8, "Q"),
}  # fmt: skip


def _crc_extra(name: str, wire: Sequence[tuple[str, str, int]]) -> int:
    """MAVLink's CRC extra: a checksum of the message's name and its fields' types and names in wire order."""
    crc = x25crc()
    crc.accumulate_str(name + " ")
    for kind, field, length in wire:
        crc.accumulate_str(kind + " ")
        crc.accumulate_str(field + " ")
        if length:
            crc.accumulate([length])
    return (crc.crc & 0xFF) ^ (crc.crc >> 8)


def _message_class(msg_id: int, name: str, fields: Sequence[tuple[str, str, int]], published_crc: int) -> type:
    wire = sorted(fields, key=lambda f: -_TYPES[f[0]][0])  # stable: declaration order within a size
    crc_extra = _crc_extra(name, wire)
    if crc_extra != published_crc:
        raise RuntimeError(f"{name}: CRC extra {crc_extra} from these fields, MAVLink publishes {published_crc}")
    names = [f[1] for f in fields]
    wire_names = [f[1] for f in wire]
    unpacker = struct.Struct("<" + "".join(f"{n or ''}{_TYPES[k][1]}" for k, _, n in wire))

    class Message(mavlink.MAVLink_message):
        # What pymavlink's decoder reads off a generated message class (read-only tables).
        id = msg_id
        msgname = name
        fieldnames: ClassVar[list[str]] = names
        ordered_fieldnames: ClassVar[list[str]] = wire_names
        fieldtypes: ClassVar[list[str]] = [f[0] for f in fields]
        fielddisplays_by_name: ClassVar[dict[str, str]] = {}
        fieldenums_by_name: ClassVar[dict[str, str]] = {}
        fieldunits_by_name: ClassVar[dict[str, str]] = {}
        orders: ClassVar[list[int]] = [wire_names.index(n) for n in names]
        lengths: ClassVar[list[int]] = [max(1, f[2]) for f in wire]
        array_lengths: ClassVar[list[int]] = [f[2] for f in wire]
        instance_field = None
        instance_offset = -1

        def __init__(self, *values: object) -> None:
            mavlink.MAVLink_message.__init__(self, msg_id, name)
            self._fieldnames = names
            self._instance_field = None
            self._instance_offset = -1
            for field, value in zip(names, values, strict=True):
                setattr(self, field, value)

        def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
            flat: list[object] = []
            for _, field, length in wire:
                value = getattr(self, field)
                flat.extend(value if length else [value])
            return self._pack(mav, crc_extra, unpacker.pack(*flat), force_mavlink1=force_mavlink1)

    Message.crc_extra = crc_extra
    Message.unpacker = unpacker
    Message.native_format = bytearray(("<" + "".join(_TYPES[k][1] for k, _, _ in wire)).encode())
    Message.__name__ = Message.__qualname__ = f"MAVLink_{name.lower()}_message"
    mavlink.mavlink_map[msg_id] = Message
    return Message


EscInfo = _message_class(MAVLINK_MSG_ID_ESC_INFO, "ESC_INFO", _ESC_INFO_FIELDS, 251)
EscStatus = _message_class(MAVLINK_MSG_ID_ESC_STATUS, "ESC_STATUS", _ESC_STATUS_FIELDS, 10)
