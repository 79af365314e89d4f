"""The raw log's two formats, its three record kinds, and the order replay feeds them in."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.core.errors import ConfigError
from groundstation.io.rawlog import (
    MAGIC_V1,
    CommandRecord,
    RawLogWriter,
    RestartRecord,
    in_live_order,
    read_raw_log,
    read_raw_records,
)

chunks = st.tuples(st.integers(0, 2**62), st.binary(max_size=64))
commands = st.tuples(
    st.integers(0, 2**62),
    st.integers(0, 2**62),
    st.floats(-1e6, 1e6),
    st.lists(st.floats(0.0, 100.0), min_size=4, max_size=8).map(tuple),
)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.one_of(chunks, commands, st.tuples(st.integers(0, 2**62), st.integers(0, 2**62))), max_size=20))
def test_every_record_reads_back_as_written_in_order(tmp_path_factory: pytest.TempPathFactory, records: list) -> None:
    path = tmp_path_factory.mktemp("log") / "frames.tomboraw"
    w = RawLogWriter(path)
    want: list[object] = []
    for r in records:
        if len(r) == 4:
            w.write_commands(*r)
            want.append(CommandRecord(r[0], r[1], r[2], r[3]))
        elif isinstance(r[1], bytes):
            w.write(*r)
            want.append(r)
        else:
            w.write_restart(*r)
            want.append(RestartRecord(*r))
    w.close()
    assert list(read_raw_records(path)) == want
    assert list(read_raw_log(path)) == [r for r in want if isinstance(r, tuple)]


def test_a_format_1_log_still_reads_and_is_never_appended_to(tmp_path: Path) -> None:
    old = tmp_path / "old.tomboraw"
    old.write_bytes(MAGIC_V1 + struct.pack("<qI", 5, 3) + b"abc" + struct.pack("<qI", 6, 2) + b"de")
    assert list(read_raw_records(old)) == [(5, b"abc"), (6, b"de")]
    with pytest.raises(ConfigError, match="new --raw-log"):
        RawLogWriter(old)
    assert old.read_bytes().startswith(MAGIC_V1)


def test_a_record_cut_short_ends_the_log_cleanly(tmp_path: Path) -> None:
    path = tmp_path / "cut.tomboraw"
    w = RawLogWriter(path)
    w.write(1, b"abcd")
    w.write_commands(2, 1, 0.5, [10.0, 20.0, 30.0, 40.0])
    w.close()
    path.write_bytes(path.read_bytes()[:-5])
    assert list(read_raw_records(path)) == [(1, b"abcd")]


def test_a_command_written_chunks_late_goes_back_after_the_chunk_it_followed() -> None:
    # A reader thread wrote chunks 20 and 30 before the event loop, having handled chunk 10, fed (and
    # wrote) the command that followed it; a restart after chunk 30 and a command before any chunk.
    first = CommandRecord(1, 0, 0.0, (1.0,) * 4)
    late = CommandRecord(35, 10, 0.01, (2.0,) * 4)
    restart = RestartRecord(36, 30)
    records = [first, (10, b"a"), (20, b"b"), (30, b"c"), late, restart, (40, b"d")]
    assert list(in_live_order(records)) == [first, (10, b"a"), late, (20, b"b"), (30, b"c"), restart, (40, b"d")]
    # Two commands after the same chunk keep their own order.
    again = CommandRecord(37, 10, 0.02, (3.0,) * 4)
    assert list(in_live_order([(10, b"a"), (20, b"b"), late, again])) == [(10, b"a"), late, again, (20, b"b")]


def test_the_detectors_model_changes_read_back_where_they_happened(tmp_path: Path) -> None:
    path = tmp_path / "frames.tomboraw"
    w = RawLogWriter(path)
    start = {"source": "identifying", "reason": "not identified yet", "params": {"motor_tau_s": 0.04}}
    fitted = {"source": "identified", "reason": "R2 0.91", "params": {"motor_tau_s": 0.056}}
    w.write_model(1, 0, start)
    w.write(10, b"a")
    w.write(20, b"b")
    w.write_model(25, 10, fitted)  # fitted after chunk 10 was handled, written after chunk 20 arrived
    w.close()
    w.write(30, b"late")  # after close: dropped, not an error (a command arriving as the session ends)
    records = list(in_live_order(read_raw_records(path)))
    assert [type(r).__name__ if not isinstance(r, tuple) else r[1] for r in records] == [
        "ModelRecord",
        b"a",
        "ModelRecord",
        b"b",
    ]
    assert records[0].model == start and records[2].model == fitted  # type: ignore[union-attr]


def test_a_command_written_before_its_chunk_waits_for_it_and_one_whose_chunk_was_lost_goes_before_the_next() -> None:
    # The loop handled chunk 10 and wrote its command while the reader thread was still writing chunk 10.
    early = CommandRecord(11, 10, 0.01, (1.0,) * 4)
    assert list(in_live_order([(5, b"x"), early, (10, b"a"), (20, b"b")])) == [(5, b"x"), (10, b"a"), early, (20, b"b")]
    # Chunk 15 never reached the disk (full): its command goes before the next chunk that did.
    orphan = CommandRecord(16, 15, 0.02, (2.0,) * 4)
    assert list(in_live_order([(10, b"a"), orphan, (20, b"b")])) == [(10, b"a"), orphan, (20, b"b")]
