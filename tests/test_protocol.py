"""The Python codec against the shared vectors, known answers, and properties of the stream decoder."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.core.protocol import (
    MAX_WIRE,
    Counts,
    DecodeError,
    Frame,
    FrameDecoder,
    FrameError,
    FrameType,
    Hello,
    HelloRequest,
    Index,
    IndexEnable,
    Ping,
    SetPpr,
    SetRate,
    Status,
    cobs_decode,
    cobs_encode,
    crc16,
    decode_frame,
    encode_frame,
)
from tests.conftest import VECTORS


def load_vectors() -> tuple[list[tuple[str, list[int], bytes]], list[tuple[str, int, bytes]]]:
    good, bad = [], []
    for line in VECTORS.read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        left, _, hexpart = line.partition(":")
        wire = bytes.fromhex(hexpart.strip())
        parts = left.split()
        if parts[0].startswith("!"):
            bad.append((parts[0][1:], int(parts[1]), wire))
        else:
            good.append((parts[0], [int(x) for x in parts[1:]], wire))
    return good, bad


GOOD, BAD = load_vectors()


def frame_from_fields(fields: list[int]) -> Frame:
    ftype, seq, t_us, *rest = fields
    body = {
        FrameType.COUNTS: lambda r: Counts((r[0], r[1], r[2], r[3]), r[4]),
        FrameType.HELLO: lambda r: Hello(
            fw_major=r[0], fw_minor=r[1], ppr=r[2], rate_hz=r[3], n_rotors=r[4], flags=r[5]
        ),
        FrameType.STATUS: lambda r: Status(r[0], r[1], r[2]),
        FrameType.SET_RATE: lambda r: SetRate(r[0]),
        FrameType.SET_PPR: lambda r: SetPpr(r[0]),
        FrameType.PING: lambda r: Ping(r[0]),
        FrameType.HELLO_REQUEST: lambda r: HelloRequest(),
        FrameType.INDEX: lambda r: Index((r[0], r[1], r[2], r[3]), r[4]),
        FrameType.INDEX_ENABLE: lambda r: IndexEnable(r[0]),
    }[FrameType(ftype)](rest)
    return Frame(seq, t_us, body)


def test_vector_file_covers_every_frame_type_and_the_edge_cases() -> None:
    types = {FrameType(fields[0]) for _, fields, _ in GOOD}
    assert types == set(FrameType)
    names = {name for name, _, _ in GOOD}
    assert {"counts_int32_extremes", "counts_after_seq_wrap", "counts_all_zero"} <= names
    assert {err for _, err, _ in BAD} >= {DecodeError.CRC, DecodeError.LENGTH, DecodeError.VERSION, DecodeError.TYPE}


@pytest.mark.parametrize(("name", "fields", "wire"), GOOD, ids=[g[0] for g in GOOD])
def test_python_encodes_and_decodes_every_shared_vector(name: str, fields: list[int], wire: bytes) -> None:
    frame = frame_from_fields(fields)
    assert encode_frame(frame) == wire
    assert decode_frame(wire) == frame
    assert wire.count(0) == 1 and wire.endswith(b"\x00")


@pytest.mark.parametrize(("name", "error", "wire"), BAD, ids=[b[0] for b in BAD])
def test_python_rejects_every_bad_vector_with_the_c_error_code(name: str, error: int, wire: bytes) -> None:
    with pytest.raises(FrameError) as info:
        decode_frame(wire)
    assert info.value.kind == error


def test_crc_and_cobs_known_answers() -> None:
    assert crc16(b"123456789") == 0x29B1
    assert cobs_encode(b"\x00") == b"\x01\x01"
    assert cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert cobs_encode(b"\x11\x00\x00\x00") == b"\x02\x11\x01\x01\x01"
    run = bytes(range(1, 255))
    assert cobs_encode(run) == b"\xff" + run + b"\x01"


@given(st.binary(max_size=600))
def test_cobs_round_trip_has_no_zero_bytes(data: bytes) -> None:
    enc = cobs_encode(data)
    assert 0 not in enc
    assert cobs_decode(enc) == data


i32 = st.integers(-(2**31), 2**31 - 1)
counts_frames = st.builds(
    Frame,
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFFFFFF),
    st.builds(Counts, st.tuples(i32, i32, i32, i32), st.integers(0, 0xFF)),
)
any_frames = st.one_of(
    counts_frames,
    st.builds(Frame, st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF), st.builds(Hello, st.sampled_from([48, 2048]))),
    st.builds(
        Frame,
        st.integers(0, 0xFFFF),
        st.integers(0, 0xFFFFFFFF),
        st.builds(Status, st.integers(0, 255), st.integers(0, 255), st.integers(0, 0xFFFFFFFF)),
    ),
    st.builds(Frame, st.integers(0, 0xFFFF), st.just(0), st.builds(SetRate, st.integers(0, 0xFFFF))),
    st.builds(Frame, st.integers(0, 0xFFFF), st.just(0), st.builds(Ping, st.integers(0, 0xFFFFFFFF))),
    st.builds(
        Frame,
        st.integers(0, 0xFFFF),
        st.integers(0, 0xFFFFFFFF),
        st.builds(Index, st.tuples(i32, i32, i32, i32), st.integers(0, 0x0F)),
    ),
    st.builds(Frame, st.integers(0, 0xFFFF), st.just(0), st.builds(IndexEnable, st.integers(0, 1))),
)


@given(any_frames)
def test_every_frame_round_trips(frame: Frame) -> None:
    wire = encode_frame(frame)
    assert len(wire) <= MAX_WIRE
    assert decode_frame(wire) == frame


@given(st.lists(counts_frames, min_size=1, max_size=20), st.data())
def test_decoder_gives_the_same_frames_however_the_stream_is_cut(frames: list[Frame], data: st.DataObject) -> None:
    stream = b"".join(encode_frame(f) for f in frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    dec = FrameDecoder()
    out: list[Frame] = []
    prev = 0
    for cut in [*cuts, len(stream)]:
        out += dec.feed(stream[prev:cut])
        prev = cut
    assert out == frames
    assert dec.stats.errors == 0


def test_decoder_recovers_at_every_single_split_point() -> None:
    frames = [Frame(i, 1000 * i, Counts((i, -i, 2**31 - 1, -(2**31)))) for i in range(3)]
    stream = b"".join(encode_frame(f) for f in frames)
    for split in range(len(stream) + 1):
        dec = FrameDecoder()
        assert dec.feed(stream[:split]) + dec.feed(stream[split:]) == frames


@given(st.lists(st.tuples(st.binary(max_size=80), counts_frames), min_size=1, max_size=15))
@settings(max_examples=200)
def test_garbage_between_frames_never_loses_an_intact_frame(pieces: list[tuple[bytes, Frame]]) -> None:
    dec = FrameDecoder()
    got: list[Frame] = []
    for junk, frame in pieces:
        # Garbage is terminated by a zero, as it is when the line glitches between two frames.
        got += dec.feed(junk + b"\x00" + encode_frame(frame))
    assert [f for f in got if f in {p[1] for p in pieces}] == [p[1] for p in pieces]


def test_random_bytes_interleaved_with_frames_recover_every_frame() -> None:
    rng = random.Random(7)
    dec = FrameDecoder()
    sent: list[Frame] = []
    got: list[Frame] = []
    n_random = 0
    for i in range(2000):
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(60)))
        n_random += len(junk)
        frame = Frame(i & 0xFFFF, i * 1000, Counts((rng.randrange(-(2**31), 2**31),) * 4, rng.randrange(256)))
        sent.append(frame)
        got += dec.feed(junk + b"\x00" + encode_frame(frame))
    assert n_random > 50_000
    recovered = [f for f in got if f in set(sent)]
    assert recovered == sent
    assert dec.stats.errors > 0  # the garbage was seen and counted, not silently ignored


def test_decoder_counts_each_kind_of_error() -> None:
    good = encode_frame(Frame(1, 2, Counts((1, 2, 3, 4))))
    bad_crc = bytearray(good)
    bad_crc[5] ^= 0x01
    dec = FrameDecoder()
    assert dec.feed(bytes(bad_crc)) == []
    assert dec.stats.crc_errors == 1
    assert dec.feed(b"\x09\x01\x00") == []
    assert dec.stats.cobs_errors == 1
    assert dec.feed(b"\x07" * 500 + b"\x00" + good) == [decode_frame(good)]
    assert dec.stats.overlong == 1
    assert dec.feed(b"\x00\x00\x00") == []  # idle line
    assert dec.stats.errors == 3


def test_decoder_counts_sequence_gaps_across_the_wrap() -> None:
    dec = FrameDecoder()
    seqs = [65533, 65534, 65535, 0, 1, 4, 5]  # 2 and 3 lost after the wrap
    out = dec.feed(b"".join(encode_frame(Frame(s, 0, Counts((0, 0, 0, 0)))) for s in seqs))
    assert [f.seq for f in out] == seqs
    assert dec.stats.seq_gaps == 1
    assert dec.stats.frames_lost == 2


def test_board_reset_is_not_counted_as_sixty_thousand_lost_frames() -> None:
    dec = FrameDecoder()
    dec.feed(b"".join(encode_frame(Frame(s, 0, Counts((0, 0, 0, 0)))) for s in (500, 501, 0, 1)))
    assert dec.stats.frames_lost == 0
