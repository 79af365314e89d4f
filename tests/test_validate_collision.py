"""`python -m groundstation.lab.bench.validate_collision`, the issue's validation script, run as a user runs it."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_validation_script_prints_both_comparisons_within_their_targets() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "groundstation.lab.bench.validate_collision"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
        timeout=120,
    ).stdout
    worst = [float(x) for x in re.findall(r"worst error ([0-9.]+) % \(target (?:5|15) %\)", out)]
    targets = [float(x) for x in re.findall(r"worst error [0-9.]+ % \(target ([0-9]+) %\)", out)]
    assert targets == [5.0, 15.0]
    assert worst[0] <= 5.0 and worst[1] <= 15.0
    # Seed beside ours for all three sequences and all five Table 4.3 cases.
    assert out.count("    seed: ") == 3 and out.count("    ours: ") == 3
    for w0 in ("105", "157", "209", "262", "314"):
        assert len(re.findall(rf"^\s+{w0}\s", out, flags=re.MULTILINE)) == 2
    assert "Where it misses" in out
