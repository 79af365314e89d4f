"""PX4 flight logs (ULog, through pyulog): the motor outputs PX4 logged and the parameters that say how
to read them, for ``tombo-gs replay --ulog`` of a flight whose commands the station did not record."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.core.errors import ConfigError


@dataclass(frozen=True)
class LoggedOutputs:
    """``actuator_outputs`` (instance 0: the main outputs) as PX4 logged them."""

    t_s: np.ndarray  # PX4's boot time
    outputs: np.ndarray  # (n, 4) the first four outputs, in the ESC protocol's units
    params: dict[str, float]  # the log's initial parameters


def read_actuator_outputs(path: str | Path) -> LoggedOutputs:
    """The first four motor outputs of a ULog; a file pyulog cannot read, or one without
    ``actuator_outputs``, is a ConfigError that says so."""
    try:
        from pyulog import ULog
    except ModuleNotFoundError:
        raise ConfigError("reading a ULog needs pyulog: pip install pyulog") from None
    try:
        log = ULog(str(path), ["actuator_outputs"])
    except (OSError, ValueError, IndexError, TypeError) as exc:  # pyulog's errors on a file that is not a ULog
        raise ConfigError(f"{path}: not a readable ULog ({type(exc).__name__}: {exc})") from None
    sets = [d for d in log.data_list if d.name == "actuator_outputs"]
    if not sets:
        raise ConfigError(f"{path}: no actuator_outputs in this log (PX4 logs them in its default profile)")
    data = min(sets, key=lambda d: d.multi_id).data
    missing = [f"output[{i}]" for i in range(4) if f"output[{i}]" not in data]
    if missing:
        raise ConfigError(f"{path}: actuator_outputs without {', '.join(missing)}")
    outputs = np.stack([np.asarray(data[f"output[{i}]"], dtype=float) for i in range(4)], axis=1)
    params = {k: float(v) for k, v in log.initial_parameters.items()}
    return LoggedOutputs(np.asarray(data["timestamp"], dtype=float) / 1e6, outputs, params)
