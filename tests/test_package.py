"""The package as a companion computer installs it: the wheel, without extras, in a clean venv, runs
`tombo-gs --help`, `monitor` and `run`; a command that needs an extra names it."""

from __future__ import annotations

import subprocess
import sys
import venv
from pathlib import Path

from tests.conftest import ROOT


def test_the_wheel_without_extras_runs_monitor_and_run_and_names_missing_extras(tmp_path: Path) -> None:
    wheels = tmp_path / "wheels"
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(wheels)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr[-3000:]
    (wheel,) = wheels.glob("tombo_gs-*.whl")
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    # this checkout's pip installs into the clean venv (pip --python): no ensurepip, no byte-compiling
    installed = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-compile", str(wheel)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert installed.returncode == 0, installed.stderr[-3000:]
    listed = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "list"], capture_output=True, text=True
    ).stdout.lower()
    for heavy in ("rerun-sdk", "matplotlib", "scipy", "pymavlink"):
        assert heavy not in listed, heavy  # not pulled in by the base install
    gs = [str(env_dir / "bin" / "tombo-gs")]

    def ok(*args: str) -> subprocess.CompletedProcess[str]:
        out = subprocess.run([*gs, *args], capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert out.returncode == 0, (args, out.stderr[-3000:])
        return out

    assert "COMMAND" in ok("--help").stdout
    ok("monitor", "loop://", "--json", "--duration", "1")
    assert "stopped:" in ok("run", "--serial", "loop://", "--duration", "1").stderr
    for args, extra in ((["view", "--duration", "1"], "view"), (["emulate", "drone", "--duration", "1"], "emulators")):
        out = subprocess.run([*gs, *args], capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert out.returncode == 2 and f"pip install 'tombo-gs[{extra}]'" in out.stderr, out.stderr[-2000:]
        assert "Traceback" not in out.stderr
