"""Wire format v1 of the Tombo encoder board, byte for byte as firmware_esp32/core.

A frame is a header (version, type, seq, t_us), a body that depends on the
type, and a CRC-16/CCITT-FALSE; the payload is COBS-encoded and ends in one
0x00 so that a reader resynchronises on the next zero after any garbage.
Both implementations are held together by ``firmware_esp32/core/vectors``.
"""

from __future__ import annotations

import binascii
import enum
import struct
from dataclasses import dataclass, field

PROTOCOL_VERSION = 1
NUM_ROTORS = 4
HEADER = struct.Struct("<BBHI")
CRC = struct.Struct("<H")
MAX_PAYLOAD = 64
#: A run of bytes longer than this without a delimiter cannot be a frame.
MAX_WIRE = MAX_PAYLOAD + MAX_PAYLOAD // 254 + 2

#: AMT10E3 DIP-switch settings (pulses per revolution per channel).
AMT10E3_PPR = (48, 96, 100, 125, 192, 200, 250, 256, 384, 400, 500, 512, 800, 1000, 1024, 2048)
DEFAULT_PPR = 2048
DEFAULT_RATE_HZ = 50
RATE_MIN_HZ = 1
RATE_MAX_HZ = 5000
#: x4 quadrature decoding: four counts per encoder pulse.
COUNTS_PER_PULSE = 4


def counts_per_rev(ppr: int) -> int:
    return COUNTS_PER_PULSE * ppr


class FrameType(enum.IntEnum):
    COUNTS = 1
    HELLO = 2
    STATUS = 3
    #: An extension of v1 (the v1 frames above are unchanged): the count each rotor's encoder had at its
    #: last index pulse. Sent only after the station asked for it (INDEX_ENABLE), so a station that does
    #: not know the type never receives one; a board without index channels refuses the request.
    INDEX = 4
    SET_RATE = 0x10
    SET_PPR = 0x11
    PING = 0x12
    HELLO_REQUEST = 0x13
    INDEX_ENABLE = 0x14


#: Hello flags: bit 0 x4 quadrature decoding, bit 1 the encoders' index channels are wired (INDEX frames
#: can be asked for).
HELLO_FLAG_X4 = 0x01
HELLO_FLAG_INDEX = 0x02


class StatusCode(enum.IntEnum):
    OK = 0
    PONG = 1
    ACK = 2
    NACK = 3
    ENCODER_FAULT = 4
    TX_OVERRUN = 5


class Flag(enum.IntFlag):
    ROTOR1_ERROR = 0x01
    ROTOR2_ERROR = 0x02
    ROTOR3_ERROR = 0x04
    ROTOR4_ERROR = 0x08
    OVERFLOW = 0x10
    CONFIG_CHANGED = 0x20
    SAMPLE_LATE = 0x40


class DecodeError(enum.IntEnum):
    """Same numbers as ``enum tombo_error`` in the C core."""

    COBS = 1
    LENGTH = 2
    CRC = 3
    VERSION = 4
    TYPE = 5
    RANGE = 6
    BUFFER = 7
    #: a SET_RATE the board's UART cannot carry (core: tombo_max_rate_hz, 3072 Hz at 921600 baud)
    BAUD = 8


class FrameError(ValueError):
    def __init__(self, kind: DecodeError, message: str) -> None:
        super().__init__(message)
        self.kind = kind


# Body layout per type: struct format after the header.
_BODY: dict[FrameType, struct.Struct] = {
    FrameType.COUNTS: struct.Struct("<4iB"),
    FrameType.HELLO: struct.Struct("<BBHHBB"),
    FrameType.STATUS: struct.Struct("<BBI"),
    FrameType.SET_RATE: struct.Struct("<H"),
    FrameType.SET_PPR: struct.Struct("<H"),
    FrameType.PING: struct.Struct("<I"),
    FrameType.HELLO_REQUEST: struct.Struct("<"),
    FrameType.INDEX: struct.Struct("<4iB"),
    FrameType.INDEX_ENABLE: struct.Struct("<B"),
}


@dataclass(frozen=True, slots=True)
class Counts:
    counts: tuple[int, int, int, int]
    flags: int = 0


@dataclass(frozen=True, slots=True)
class Hello:
    ppr: int = DEFAULT_PPR
    rate_hz: int = DEFAULT_RATE_HZ
    fw_major: int = 1
    fw_minor: int = 0
    n_rotors: int = NUM_ROTORS
    flags: int = 0x01  # bit 0: x4 quadrature decoding


@dataclass(frozen=True, slots=True)
class Status:
    code: int
    arg: int = 0
    value: int = 0


@dataclass(frozen=True, slots=True)
class SetRate:
    rate_hz: int


@dataclass(frozen=True, slots=True)
class SetPpr:
    ppr: int


@dataclass(frozen=True, slots=True)
class Ping:
    token: int


@dataclass(frozen=True, slots=True)
class HelloRequest:
    pass


@dataclass(frozen=True, slots=True)
class Index:
    """Per rotor, the cumulative count (same counter as COUNTS) latched at its encoder's last index pulse;
    ``valid`` has bit i set once rotor i's index has been seen. A blade's angle is then the counts since
    the latch, modulo a revolution, plus where the index sits on the blade (a mounting constant)."""

    latched: tuple[int, int, int, int]
    valid: int = 0x0F


@dataclass(frozen=True, slots=True)
class IndexEnable:
    on: int = 1


Body = Counts | Hello | Status | SetRate | SetPpr | Ping | HelloRequest | Index | IndexEnable

_TYPE_OF: dict[type, FrameType] = {
    Counts: FrameType.COUNTS,
    Hello: FrameType.HELLO,
    Status: FrameType.STATUS,
    SetRate: FrameType.SET_RATE,
    SetPpr: FrameType.SET_PPR,
    Ping: FrameType.PING,
    HelloRequest: FrameType.HELLO_REQUEST,
    Index: FrameType.INDEX,
    IndexEnable: FrameType.INDEX_ENABLE,
}


@dataclass(frozen=True, slots=True)
class Frame:
    seq: int
    t_us: int
    body: Body
    version: int = PROTOCOL_VERSION

    @property
    def type(self) -> FrameType:
        return _TYPE_OF[type(self.body)]


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xor-out).

    ``binascii.crc_hqx`` is this very CRC (the XMODEM polynomial, unreflected) with a
    chosen initial value, computed in C.
    """
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """COBS without the delimiter; a full 254-byte block is followed by a code byte, as in the C core."""
    out = bytearray(b"\x00")
    code_at = 0
    code = 1
    for byte in data:
        if byte == 0:
            out[code_at] = code
            code_at = len(out)
            out.append(0)
            code = 1
        else:
            out.append(byte)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at = len(out)
                out.append(0)
                code = 1
    out[code_at] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    n = len(data)
    if n and data[0] == n and n < 0xFF:
        # One block, no zero inside the payload: the common case, a single slice.
        block = data[1:]
        if 0 in block:
            raise FrameError(DecodeError.COBS, "zero inside a COBS block")
        return block
    out = bytearray()
    i = 0
    while i < n:
        code = data[i]
        i += 1
        if code == 0 or i + code - 1 > n:
            raise FrameError(DecodeError.COBS, "malformed COBS block")
        block = data[i : i + code - 1]
        if 0 in block:
            raise FrameError(DecodeError.COBS, "zero inside a COBS block")
        out += block
        i += code - 1
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def _pack_body(body: Body) -> bytes:
    fmt = _BODY[_TYPE_OF[type(body)]]
    match body:
        case Counts(counts=c, flags=f):
            return fmt.pack(*(_to_i32(x) for x in c), f)
        case Hello():
            return fmt.pack(body.fw_major, body.fw_minor, body.ppr, body.rate_hz, body.n_rotors, body.flags)
        case Status(code=code, arg=arg, value=value):
            return fmt.pack(code, arg, value)
        case SetRate(rate_hz=r):
            return fmt.pack(r)
        case SetPpr(ppr=p):
            return fmt.pack(p)
        case Ping(token=t):
            return fmt.pack(t)
        case HelloRequest():
            return b""
        case Index(latched=c, valid=v):
            return fmt.pack(*(_to_i32(x) for x in c), v)
        case IndexEnable(on=on):
            return fmt.pack(on)
    raise TypeError(f"not a frame body: {body!r}")


def _to_i32(value: int) -> int:
    """Cumulative counts wrap modulo 2^32 like the board's; keep them in int32 range."""
    return ((value + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000


def encode_payload(frame: Frame) -> bytes:
    """Header + body + CRC, before COBS."""
    raw = HEADER.pack(frame.version, frame.type, frame.seq & 0xFFFF, frame.t_us & 0xFFFF_FFFF)
    raw += _pack_body(frame.body)
    return raw + CRC.pack(crc16(raw))


def encode_frame(frame: Frame) -> bytes:
    """Wire bytes of one frame: COBS(payload) followed by the 0x00 delimiter."""
    return cobs_encode(encode_payload(frame)) + b"\x00"


#: A whole counts payload in one unpack: the frame that arrives 50-1000+ times a second.
_COUNTS_PAYLOAD = struct.Struct("<BBHI4iBH")
_BOARD_TYPES = frozenset({FrameType.COUNTS, FrameType.HELLO, FrameType.STATUS, FrameType.INDEX})


def decode_payload(payload: bytes) -> Frame:
    if len(payload) == _COUNTS_PAYLOAD.size and payload[1] == FrameType.COUNTS and payload[0] == PROTOCOL_VERSION:
        _, _, seq, t_us, c0, c1, c2, c3, flags, crc = _COUNTS_PAYLOAD.unpack(payload)
        if crc16(payload[:-2]) != crc:
            raise FrameError(DecodeError.CRC, "CRC mismatch")
        return Frame(seq, t_us, Counts((c0, c1, c2, c3), flags))
    if len(payload) < HEADER.size + CRC.size:
        raise FrameError(DecodeError.LENGTH, f"payload of {len(payload)} bytes is shorter than a header")
    (crc,) = CRC.unpack_from(payload, len(payload) - CRC.size)
    if crc16(payload[: -CRC.size]) != crc:
        raise FrameError(DecodeError.CRC, "CRC mismatch")
    version, ftype, seq, t_us = HEADER.unpack_from(payload)
    if version != PROTOCOL_VERSION:
        raise FrameError(DecodeError.VERSION, f"protocol version {version}, this station speaks {PROTOCOL_VERSION}")
    try:
        kind = FrameType(ftype)
    except ValueError:
        raise FrameError(DecodeError.TYPE, f"unknown frame type {ftype}") from None
    fmt = _BODY[kind]
    if len(payload) != HEADER.size + fmt.size + CRC.size:
        raise FrameError(DecodeError.LENGTH, f"type {kind.name} with {len(payload)} bytes")
    v = fmt.unpack_from(payload, HEADER.size)
    body: Body
    match kind:
        case FrameType.COUNTS:
            body = Counts(counts=(v[0], v[1], v[2], v[3]), flags=v[4])
        case FrameType.HELLO:
            body = Hello(fw_major=v[0], fw_minor=v[1], ppr=v[2], rate_hz=v[3], n_rotors=v[4], flags=v[5])
        case FrameType.STATUS:
            body = Status(code=v[0], arg=v[1], value=v[2])
        case FrameType.SET_RATE:
            body = SetRate(rate_hz=v[0])
        case FrameType.SET_PPR:
            body = SetPpr(ppr=v[0])
        case FrameType.PING:
            body = Ping(token=v[0])
        case FrameType.INDEX:
            body = Index(latched=(v[0], v[1], v[2], v[3]), valid=v[4])
        case FrameType.INDEX_ENABLE:
            body = IndexEnable(on=v[0])
        case _:
            body = HelloRequest()
    return Frame(seq=seq, t_us=t_us, body=body, version=version)


def decode_frame(wire: bytes) -> Frame:
    """One frame from its wire bytes (the trailing zero is optional)."""
    if wire.endswith(b"\x00"):
        wire = wire[:-1]
    if not wire:
        raise FrameError(DecodeError.COBS, "empty frame")
    return decode_payload(cobs_decode(wire))


@dataclass(slots=True)
class DecoderStats:
    frames: int = 0
    bytes_in: int = 0
    cobs_errors: int = 0
    crc_errors: int = 0
    length_errors: int = 0
    version_errors: int = 0
    type_errors: int = 0
    overlong: int = 0
    seq_gaps: int = 0
    frames_lost: int = 0

    @property
    def errors(self) -> int:
        return (
            self.cobs_errors
            + self.crc_errors
            + self.length_errors
            + self.version_errors
            + self.type_errors
            + self.overlong
        )

    def as_dict(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.__slots__} | {"errors": self.errors}


_ERROR_FIELD = {
    DecodeError.COBS: "cobs_errors",
    DecodeError.CRC: "crc_errors",
    DecodeError.LENGTH: "length_errors",
    DecodeError.VERSION: "version_errors",
    DecodeError.TYPE: "type_errors",
}


@dataclass(slots=True)
class FrameDecoder:
    """Incremental decoder: feed any byte chunks, get whole frames.

    Holds no port and no clock. Garbage is dropped up to the next zero; a
    frame that fails COBS, CRC, version, type or length checks is counted and
    skipped. Sequence gaps (frames lost on the link) are counted from the
    board's ``seq``, which all board frames share.
    """

    stats: DecoderStats = field(default_factory=DecoderStats)
    _buf: bytearray = field(default_factory=bytearray)
    _discarding: bool = False
    _last_seq: int | None = None
    last_error: FrameError | None = None

    def feed(self, data: bytes) -> list[Frame]:
        self.stats.bytes_in += len(data)
        frames: list[Frame] = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._append(data[start:])
                return frames
            if not self._buf and not self._discarding:
                # A whole frame inside this chunk: decode it in place, no buffering.
                wire = data[start:end]
                start = end + 1
                if not wire:
                    continue  # back-to-back delimiters: an idle line, not an error
                if len(wire) > MAX_WIRE:
                    self.stats.overlong += 1
                    continue
            else:
                self._append(data[start:end])
                start = end + 1
                if self._discarding:
                    self._discarding = False
                    self._buf.clear()
                    continue
                wire = bytes(self._buf)
                self._buf.clear()
            frame = self._decode(wire)
            if frame is not None:
                frames.append(frame)

    def _append(self, chunk: bytes) -> None:
        if self._discarding or not chunk:
            return
        self._buf += chunk
        if len(self._buf) > MAX_WIRE:
            self.stats.overlong += 1
            self._buf.clear()
            self._discarding = True

    def _decode(self, wire: bytes) -> Frame | None:
        try:
            frame = decode_payload(cobs_decode(wire))
        except FrameError as exc:
            setattr(self.stats, _ERROR_FIELD[exc.kind], getattr(self.stats, _ERROR_FIELD[exc.kind]) + 1)
            self.last_error = exc
            return None
        self.stats.frames += 1
        if isinstance(frame.body, Counts | Hello | Status | Index):  # the board's frames share one sequence
            self._track_seq(frame.seq)
        return frame

    def _track_seq(self, seq: int) -> None:
        if self._last_seq is not None:
            missing = (seq - self._last_seq - 1) & 0xFFFF
            # A huge jump backwards is a board reset, not 65000 lost frames.
            if 0 < missing < 0x8000:
                self.stats.seq_gaps += 1
                self.stats.frames_lost += missing
        self._last_seq = seq

    def reset_sequence(self) -> None:
        """Forget the last seq, e.g. after a reconnect (the board may have rebooted)."""
        self._last_seq = None
        self._buf.clear()
        self._discarding = False
