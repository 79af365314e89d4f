"""The emulated PX4's ULog: pyulog reads what it writes, and a full disk stops the log, never the flight."""

from __future__ import annotations

from pathlib import Path

from emulators.ulog import ULogWriter
from groundstation.io.ulog import read_actuator_outputs


def test_what_the_emulated_px4_logs_reads_back_with_its_parameters(tmp_path: Path) -> None:
    w = ULogWriter(tmp_path / "px4.ulg", 1000, {"DSHOT_CONFIG": (0.0, True), "MPC_XY_VEL_MAX": (2.0, False)})
    for k in range(50):
        w.actuator_outputs(1000 + k * 10_000, [1500 + k, 1400, 1300, 1200])
    w.close()
    logged = read_actuator_outputs(tmp_path / "px4.ulg")
    assert logged.params == {"DSHOT_CONFIG": 0.0, "MPC_XY_VEL_MAX": 2.0}
    assert abs(logged.t_s[1] - logged.t_s[0] - 0.01) < 1e-9
    assert logged.outputs[49].tolist() == [1549.0, 1400.0, 1300.0, 1200.0]


def test_a_full_disk_stops_the_log_and_says_why_without_raising() -> None:
    w = ULogWriter("/dev/full", 0, {"DSHOT_CONFIG": (600.0, True)})
    for k in range(2000):  # past the write buffer: the disk's refusal comes back
        w.actuator_outputs(k * 10_000, [1000.0] * 4)
    w.close()
    assert w.failed is not None and "No space left" in w.failed
