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

import pytest

from groundstation.core.detector import RotorResidualDetector, SeedDetector
from groundstation.core.pipeline import EncoderPipeline
from groundstation.lab.bench.soak import damaged_stream

#: ``tombo-gs bench soak`` runs more; this keeps the test at a few seconds.
FUZZ_BYTES = 1_000_000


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


async def test_the_service_on_a_real_pty_reads_through_the_damage_and_logs_it_rate_limited(
    tmp_path, caplog: pytest.LogCaptureFixture
) -> None:  # type: ignore[no-untyped-def]
    """The same damage through a real pty into the running service: every intact frame decoded, and the
    bad input reported in a few log lines with counts by kind, not a line per corrupt byte."""
    import asyncio
    import logging
    import os

    from emulators.encoder_board import PtyPort
    from groundstation.config import Config
    from groundstation.service import EncoderService

    data, intact, _ = damaged_stream(seed=5, n_bytes=300_000)
    port = PtyPort(tmp_path / "board")
    port.open()
    service = EncoderService(Config(serial=str(tmp_path / "board")))
    stop = asyncio.Event()

    async def write_then_stop() -> None:
        await asyncio.sleep(1.0)  # the service has opened the pty
        assert port.master is not None
        os.set_blocking(port.master, True)
        for k in range(0, len(data), 4096):
            await asyncio.to_thread(os.write, port.master, data[k : k + 4096])
        await asyncio.sleep(1.0)
        stop.set()

    caplog.set_level(logging.WARNING, logger="tombo.service")
    writer = asyncio.create_task(write_then_stop())
    try:
        await service.run(stop)
        await writer
    finally:
        port.close()
    assert service.pipeline.decoder.stats.frames >= len(intact)
    assert not service.stats.events
    reports = [r for r in caplog.records if r.getMessage().startswith("bad input from the board")]
    assert 1 <= len(reports) <= 3, [r.getMessage() for r in reports]
    assert "crc_errors" in reports[0].getMessage() and "check the cable" in reports[0].getMessage()
