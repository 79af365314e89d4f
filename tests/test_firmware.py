"""The C core on the host: its own unit tests, the SIL binary decoded by Python, and a 32-bit build."""

from __future__ import annotations

import importlib.util
import itertools
import shutil
import subprocess
import sys

import pytest

from groundstation.core.pipeline import EncoderPipeline
from groundstation.core.protocol import Counts, FrameDecoder, Hello, Ping, SetRate, Status, StatusCode, encode_frame
from groundstation.core.protocol import Frame as PyFrame
from tests.conftest import HOST_BUILD, ROOT, VECTORS

HOST = ROOT / "firmware_esp32" / "host"


@pytest.fixture(scope="module")
def host_build() -> None:
    subprocess.run(["make", "-s", "-C", str(HOST), "all"], check=True)


def test_c_unit_tests_pass_on_the_shared_vectors(host_build: None) -> None:
    out = subprocess.run([str(HOST_BUILD / "test_core"), str(VECTORS)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    passed, failed = (int(x.split()[0]) for x in out.stdout.strip().split(", "))
    assert failed == 0 and passed > 100


def _sil(lines: list[str]) -> list[PyFrame]:
    out = subprocess.run(
        [str(HOST_BUILD / "tombo_sil")], input=("\n".join(lines) + "\n").encode(), capture_output=True, check=True
    )
    dec = FrameDecoder()
    frames = dec.feed(out.stdout)
    assert dec.stats.errors == 0
    return frames


def test_sil_board_accumulates_16_bit_counters_across_their_wrap(host_build: None) -> None:
    # Rotor 1 forward 20480 counts per 20 ms (7500 rpm at 2048 PPR), rotor 2 backwards, 3 still, 4 slow.
    lines = []
    raw = [0, 0, 0, 0]
    for k in range(60):
        lines.append(f"{k * 20000} " + " ".join(str(((r + 32768) % 65536) - 32768) for r in raw))
        raw = [raw[0] + 20480, raw[1] - 20480, raw[2], raw[3] + 7]
    frames = _sil(lines)
    assert isinstance(frames[0].body, Hello) and frames[0].body.ppr == 2048 and frames[0].body.rate_hz == 50
    counts = [f for f in frames if isinstance(f.body, Counts)]
    assert len(counts) == 60
    assert counts[-1].body.counts == (59 * 20480, -59 * 20480, 0, 59 * 7)
    assert [f.seq for f in frames] == list(range(61))
    pipe = EncoderPipeline()
    rpm = [r.speed.rpm for r in (pipe.process(f) for f in frames) if r.speed is not None and r.speed.rpm]
    assert rpm[-1][0] == pytest.approx(7500.0)
    assert rpm[-1][1] == pytest.approx(7500.0)


def test_sil_board_reads_pcnt_units_without_a_spike_when_the_overflow_interrupt_is_late(host_build: None) -> None:
    """The board's PCNT units reset to 0 at +-30000 and the overflow interrupt can run after the next
    read (masked by the sampler's critical section): the counts still advance by exactly the motion,
    rotor 1 forwards at 7000 counts a read with its interrupt one read late, rotor 2 backwards with it
    on time. (Read and accumulate apart, one such overflow added 30000 counts: a one-frame spike.)"""
    limit, step = 30000, 7000
    lines, hw, late = ["limit 30000"], [0, 0, 0, 0], []
    for k in range(60):
        hw[0] += step
        if hw[0] >= limit:
            hw[0] -= limit
            late.append(k + 1)  # the interrupt arrives one read later
        hw[1] -= step
        if hw[1] <= -limit:
            hw[1] += limit
            lines.append("isr 1 -1")
        lines += ["isr 0 1" for due in late if due == k]
        lines.append(f"{k * 1000} {hw[0]} {hw[1]} 0 0")
    frames = [f for f in _sil(lines) if isinstance(f.body, Counts)]
    assert len(frames) == 60
    counts = [f.body.counts for f in frames]
    for a, b in itertools.pairwise(counts):
        assert (b[0] - a[0], b[1] - a[1]) == (step, -step)


def test_sil_board_answers_commands_and_rejects_corrupt_ones(host_build: None) -> None:
    good = encode_frame(PyFrame(1, 0, SetRate(1000))).hex()
    ping = encode_frame(PyFrame(2, 0, Ping(0xCAFEF00D))).hex()
    corrupt = bytearray(encode_frame(PyFrame(3, 0, SetRate(7))))
    corrupt[4] ^= 0xFF
    out = _sil([f"cmd {good}", f"cmd {ping}", f"cmd {bytes(corrupt).hex()}", "0 0 0 0 0"])
    statuses = [f.body for f in out if isinstance(f.body, Status)]
    assert statuses[0].code == StatusCode.ACK and statuses[0].arg == 0x10
    assert statuses[1].code == StatusCode.PONG and statuses[1].value == 0xCAFEF00D
    assert len(statuses) == 2  # the corrupt command got no answer and changed nothing
    counts = [f.body for f in out if isinstance(f.body, Counts)]
    assert counts[0].flags & 0x20  # config changed by the accepted set-rate


def test_core_compiles_for_a_32_bit_freestanding_target() -> None:
    # zig's clang from the dev extra's ziglang wheel, or a riscv64-linux-gnu-gcc on the PATH if there is one.
    assert importlib.util.find_spec("ziglang") or shutil.which("riscv64-linux-gnu-gcc"), "pip install -e '.[dev]'"
    zig = f"{sys.executable} -m ziglang"
    out = subprocess.run(["make", "-s", "-C", str(HOST), "cross-rv32", f"ZIG={zig}"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    obj = HOST_BUILD / "tombo_proto.rv32.o"
    header = obj.read_bytes()[:5]
    assert header[:4] == b"\x7fELF" and header[4] == 1  # ELFCLASS32
