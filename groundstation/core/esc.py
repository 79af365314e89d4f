"""ESC output protocols: PX4's motor output values (ACTUATOR_OUTPUT_STATUS, SERVO_OUTPUT_RAW) as the
throttle % the detector reads, and back for the emulated PX4.

PX4 reports what it writes to the ESCs: for DShot the throttle value 1..1999 (0 for a stopped motor),
for PWM the pulse in µs between the output's minimum and maximum (PWM_MAIN_MINx / PWM_MAIN_MAXx, or
PWM_MAIN_DISx when disarmed). A PWM output carries 1000 steps, DShot 1999, and the detector must not
read a disarmed PWM motor's 900 µs as a spinning one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class EscOutputs:
    """One output protocol and its range, as PX4's parameters set it."""

    protocol: str  # "dshot" or "pwm"
    minimum: float  # the value at zero throttle, armed
    maximum: float  # the value at full throttle
    disarmed: float  # what a stopped motor reports

    def __post_init__(self) -> None:
        if not self.maximum > self.minimum:
            raise ValueError(f"{self.protocol} output range {self.minimum}..{self.maximum} is empty")

    def to_pct(self, values: Sequence[float]) -> list[float]:
        """Throttle % of each output; 0 for a stopped motor (its disarmed value or anything below the range)."""
        span = self.maximum - self.minimum
        return [
            0.0 if v < self.minimum or v == self.disarmed else min(100.0, (v - self.minimum) / span * 100.0)
            for v in values
        ]

    def from_pct(self, throttle_pct: Sequence[float], armed: bool = True) -> list[int]:
        """The output values PX4 would report for these throttles (whole steps, as on the wire)."""
        if not armed:
            return [round(self.disarmed)] * len(throttle_pct)
        span = self.maximum - self.minimum
        lo, hi = round(self.minimum), round(self.maximum)
        return [min(hi, max(lo, round(self.minimum + float(x) / 100.0 * span))) for x in throttle_pct]


#: PX4's DShot outputs (actuator_outputs for a DShot ESC: 0 stopped, 1..1999 throttle).
DSHOT = EscOutputs("dshot", 1.0, 1999.0, 0.0)
#: PX4's PWM defaults (PWM_MAIN_MINx 1000, PWM_MAIN_MAXx 2000, PWM_MAIN_DISx 900 µs).
PWM = EscOutputs("pwm", 1000.0, 2000.0, 900.0)
ESC_PROTOCOLS: dict[str, EscOutputs] = {"dshot": DSHOT, "pwm": PWM}


def esc_outputs(protocol: str) -> EscOutputs:
    """The named protocol with PX4's default range; the error names the choices."""
    try:
        return ESC_PROTOCOLS[protocol]
    except KeyError:
        raise ValueError(f"unknown ESC protocol {protocol!r}; known: {', '.join(ESC_PROTOCOLS)}") from None
