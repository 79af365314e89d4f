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
