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


def free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rrd_entities(path: Path) -> set[str]:
    """Entity paths in a Rerun recording, read back through the rerun CLI (`rerun rrd stats`)."""
    import subprocess

    rerun = Path(sys.executable).parent / "rerun"
    out = subprocess.run([str(rerun), "rrd", "stats", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    return {line.split(":")[0].strip() for line in out.stdout.splitlines() if line.startswith("/")}
