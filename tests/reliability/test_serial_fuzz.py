"""The serial boundary at volume: a million bytes of every kind of damage into the decoder and the pipeline.

The stream is what a steady board at 1 kHz sends (four rotors at ~4000 rpm, board time wrapping past
2^32 us on the way), with faults between its frames: random bytes, frames cut short, bit flips, frames
with a valid CRC but a wrong version, type or length, and CRC-valid frames whose counts or timestamps are
absurd. A fault always ends in the delimiter, as a glitch on the line does before the next frame starts.
Nothing may raise; every intact frame must come out; every damaged one must be counted; and no speed
computed across a gap, a reversal or an absurd step may reach a detector (none fires on a steady rotor).
"""

from __future__ import annotations

import random
import struct

import pytest

from groundstation.core.detector import RotorResidualDetector, SeedDetector
from groundstation.core.pipeline import EncoderPipeline
from groundstation.core.protocol import Counts, Frame, cobs_encode, crc16, encode_frame, encode_payload

#: ``tombo-gs bench soak`` runs more; this keeps the test at a few seconds.
FUZZ_BYTES = 1_000_000
RATE_HZ = 1000
COUNTS_PER_REV = 8192


def _reframe(payload: bytes) -> bytes:
    """A payload with its CRC recomputed: only its fields are wrong."""
    body = payload[:-2]
    return cobs_encode(body + struct.pack("<H", crc16(body))) + b"\x00"


def damaged_stream(seed: int, n_bytes: int) -> tuple[bytes, list[Frame], dict[str, int]]:
    rng = random.Random(seed)
    t_us = (1 << 32) - 2_000_000  # board time wraps 2 s in
    counts = [rng.randrange(-(2**31), 2**31) for _ in range(4)]
    speed = [4000.0 + rng.uniform(-30, 30) for _ in range(4)]  # rpm, steady
    seq = 0
    out = bytearray()
    intact: list[Frame] = []
    faults = {"garbage": 0, "cut": 0, "flip": 0, "fields": 0, "absurd": 0}
    while len(out) < n_bytes:
        t_us = (t_us + 1_000_000 // RATE_HZ) & 0xFFFF_FFFF
        for i in range(4):
            counts[i] = ((counts[i] + round(speed[i] / 60.0 * COUNTS_PER_REV / RATE_HZ) + 2**31) % 2**32) - 2**31
        frame = Frame(seq & 0xFFFF, t_us, Counts((counts[0], counts[1], counts[2], counts[3])))
        seq += 1
        out += encode_frame(frame)
        intact.append(frame)
        if rng.random() > 0.3:
            continue
        kind = rng.choice(list(faults))
        faults[kind] += 1
        wire = encode_frame(Frame(seq & 0xFFFF, t_us, Counts((counts[0], counts[1], counts[2], counts[3]))))
        if kind == "garbage":
            junk = bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 120)))
            out += junk + b"\x00"
        elif kind == "cut":
            out += wire[: rng.randrange(1, len(wire) - 1)] + b"\x00"
        elif kind == "flip":
            bad = bytearray(wire[:-1])
            k = rng.randrange(len(bad))
            bad[k] ^= 1 << rng.randrange(8)
            out += bytes(bad).replace(b"\x00", b"\x01") + b"\x00"  # a flip to zero would only split the frame
        elif kind == "fields":
            payload = bytearray(encode_payload(Frame(seq & 0xFFFF, t_us, Counts((0, 0, 0, 0)))))
            which = rng.randrange(3)
            if which == 0:
                payload[0] = rng.choice([0, 2, 7, 255])  # version
            elif which == 1:
                payload[1] = rng.choice([0, 9, 0x20, 255])  # type
            else:
                payload = payload[: rng.randrange(4, len(payload) - 3)] + payload[-2:]  # length
            out += _reframe(bytes(payload))
        else:  # absurd: a CRC-valid counts frame from a corrupted board, then the real stream goes on
            jump_t = rng.choice([10_000_000, -5_000_000, 1 << 31])
            jump_c = rng.choice([0, 1 << 30, -(1 << 29)])
            bogus = Frame(
                seq & 0xFFFF,
                (t_us + (jump_t if jump_c == 0 else 500)) & 0xFFFF_FFFF,
                Counts(tuple((((c + jump_c) + 2**31) % 2**32) - 2**31 for c in counts)),  # type: ignore[arg-type]
            )
            out += encode_frame(bogus)
            seq += 1
    return bytes(out), intact, faults


@pytest.mark.parametrize("detector", ["seed", "ours"])
def test_a_million_damaged_bytes_lose_no_intact_frame_and_feed_no_detector_a_false_speed(detector: str) -> None:
    data, intact, faults = damaged_stream(seed=11, n_bytes=FUZZ_BYTES)
    assert len(data) >= FUZZ_BYTES and all(faults.values())
    pipe = EncoderPipeline(SeedDetector() if detector == "seed" else RotorResidualDetector())
    rng = random.Random(3)
    results = []
    pos = 0
    while pos < len(data):  # reads of every size, as the serial port delivers them
        step = rng.choice([1, 7, 64, 512, 4096])
        results += pipe.feed(data[pos : pos + step])
        pos += step
    decoded = [r.frame for r in results]
    wanted = set(intact)
    assert [f for f in decoded if f in wanted] == intact, "an intact frame was lost"
    stats = pipe.decoder.stats
    broken = faults["garbage"] + faults["cut"] + faults["flip"] + faults["fields"]
    assert stats.errors >= 0.99 * broken, (stats.as_dict(), faults)
    # Every absurd frame was caught by the speed estimator (a jump in time or counts), never computed across.
    restarts = pipe.speed.gaps + pipe.speed.time_reversals + pipe.speed.implausible
    assert restarts >= faults["absurd"], (restarts, faults)
    speeds = [rpm for r in results if r.speed is not None and r.speed.rpm is not None for rpm in r.speed.rpm]
    assert speeds and min(speeds) > 3900.0 and max(speeds) < 4100.0
    assert not [r.event for r in results if r.event is not None], "a detector fired on a steady rotor"
