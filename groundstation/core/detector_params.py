"""The detectors' parameters, declared like PX4's (default, unit, bounds, meaning): one table per detector."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Param:
    """A detector parameter declared like a PX4 parameter: unit, bounds, default, meaning."""

    default: float
    unit: str
    minimum: float
    maximum: float
    doc: str

    def check(self, name: str, value: float) -> float:
        value = float(value)
        if not math.isfinite(value) or not self.minimum <= value <= self.maximum:
            raise ValueError(f"{name}={value} {self.unit} is outside [{self.minimum}, {self.maximum}]")
        return value


SEED_PARAMS: dict[str, Param] = {
    "n_min_rpm": Param(3800.0, "rpm", 0.0, 20000.0, "mean speed that must be exceeded (eq. 4.40; 0.8 of the weight)"),
    "r_collision": Param(0.9, "1", 0.05, 0.999, "ratio v_now/v_previous at or below which a rotor has collided"),
    "holdoff_s": Param(1.0, "s", 0.0, 10.0, "no detection for this long after one (section 4.2.5.4)"),
}


OURS_PARAMS: dict[str, Param] = {
    "n_min_rpm": Param(3300.0, "rpm", 0.0, 20000.0, "mean speed (now and at the reference) that must be exceeded"),
    "drop_threshold": Param(0.05, "1", 0.01, 0.9, "single-rotor drop (relative, one rotor's worth) that fires"),
    "drop_threshold_commands": Param(0.035, "1", 0.01, 0.9, "the same while the autopilot's commands come in"),
    "horizon_s": Param(0.02, "s", 0.005, 0.5, "how far back the reference speed is taken"),
    "rotor_holdoff_s": Param(0.6, "s", 0.0, 5.0, "per-rotor refractory time after a detection"),
    "own_drop_share": Param(0.6, "1", 0.0, 1.0, "share of the estimated drop the struck rotor must itself show"),
    "pattern_share": Param(0.5, "1", 0.0, 1.0, "yaw-mode estimate over the rotor's own drop (one rotor alone: 1)"),
    "mode_share": Param(0.33, "1", 0.0, 1.0, "yaw-mode share of all four rotors' change (one rotor alone: 0.5)"),
    "max_spread": Param(0.15, "1", 0.01, 5.0, "how far (relative) from the mean the rotor may have been running"),
    "speed_window_s": Param(0.002, "s", 0.0005, 0.5, "speed window it reads (the frame period if longer)"),
    "reaction_window_s": Param(0.5, "s", 0.0, 5.0, "after a detection, the diagonal rotor needs 3x the drop"),
    "motor_tau_s": Param(0.04, "s", 0.005, 0.5, "lag from a motor command to the rotor's speed (first order)"),
    "command_exponent": Param(0.45, "1", 0.1, 1.0, "steady speed ~ command^this (thrust linear in the command)"),
    "command_floor_pct": Param(10.0, "%", 0.0, 50.0, "a command below this still spins the rotor like this"),
    "command_ceiling_pct": Param(95.0, "%", 50.0, 100.0, "a command above this saturates the ESC"),
    "autopilot_delay_s": Param(0.008, "s", 0.0, 0.2, "how much older a command is than its receipt (link)"),
    "autopilot_stale_s": Param(0.3, "s", 0.02, 5.0, "commands older than this: speeds alone decide"),
    "uncovered_share": Param(
        1.0, "1", 0.0, 5.0, "threshold added per recent command-driven change, times the share still in flight"
    ),
    "max_defer_s": Param(0.12, "s", 0.0, 0.5, "longest a detection waits for the commands of its moment"),
    # Chosen: braking at 0 V is physically under 1/lag; on the identification flights (seeds 900-901) of
    # every ``bench detector`` variant the fastest was 0.65-1.0 times it (a heavy rotor braking from its
    # ESC's floor), and 1.25 leaves the identified lag's error (up to +-16 %) on top.
    "brake_speedup": Param(
        1.25, "1", 0.0, 10.0, "how much faster than its lag a motor may brake itself (0: no such check)"
    ),
}


#: The parameters of ``ours``' command model: what the station identifies in flight unless they are given.
COMMAND_MODEL_PARAMS = ("motor_tau_s", "command_exponent", "autopilot_delay_s")
