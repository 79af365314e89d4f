from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VECTORS = ROOT / "firmware_esp32" / "core" / "vectors" / "frames.txt"
HOST_BUILD = ROOT / "firmware_esp32" / "host" / "build"

os.environ.setdefault("RERUN_ANALYTICS", "0")


@pytest.fixture
def tombo_gs() -> list[str]:
    """The CLI as a subprocess command, from this checkout's interpreter."""
    return [sys.executable, "-m", "groundstation.cli"]


def rrd_entities(path: Path) -> set[str]:
    """Entity paths in a Rerun recording, read back through the rerun CLI (`rerun rrd stats`)."""
    import subprocess

    rerun = Path(sys.executable).parent / "rerun"
    out = subprocess.run([str(rerun), "rrd", "stats", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    return {line.split(":")[0].strip() for line in out.stdout.splitlines() if line.startswith("/")}


def emulated_drone_and_board(tombo_gs: list[str], mav_port: int, seconds: float):  # type: ignore[no-untyped-def]
    """`tombo-gs emulate drone` sending to ``mav_port`` and `emulate encoder` (collision profile, 200 Hz)
    as separate processes, as beside a real drone: (drone, board, the board's pty)."""
    import json
    import subprocess

    drone = subprocess.Popen(
        [*tombo_gs, "emulate", "drone", "--udp", str(mav_port), "--log-level", "WARNING"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    board = subprocess.Popen(
        [*tombo_gs, "emulate", "encoder", "--profile", "collision", "--rate", "200", "--duration", str(seconds)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert board.stdout is not None
    return drone, board, json.loads(board.stdout.readline())["encoder_board"]
