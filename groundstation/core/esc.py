"""ESC output protocols: PX4's motor output values (ACTUATOR_OUTPUT_STATUS, SERVO_OUTPUT_RAW) as the
throttle % the detector reads, and back for the emulated PX4.

PX4 reports what it writes to the ESCs: for DShot the throttle value 1..1999 (0 for a stopped motor),
for PWM the pulse in µs between the output's minimum and maximum (PWM_MAIN_MINx / PWM_MAIN_MAXx, or
PWM_MAIN_DISx when disarmed). A PWM output carries 1000 steps, DShot 1999, and the detector must not
read a disarmed PWM motor's 900 µs as a spinning one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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


#: What ``--esc-protocol`` accepts: ``auto`` reads the vehicle's parameters.
ESC_SETTINGS = ("auto", "dshot", "pwm")
#: The parameters ``choose`` reads: DShot on or off (PX4's DShot driver: 0 off, else the bit rate) and
#: the first motor output's PWM range (PWM_MAIN_MINx/MAXx/DISx, µs).
ESC_PARAMS = ("DSHOT_CONFIG", "PWM_MAIN_MIN1", "PWM_MAIN_MAX1", "PWM_MAIN_DIS1")


def choose(setting: str, params: Mapping[str, float | None]) -> tuple[EscOutputs, str]:
    """The outputs to read the motor commands with, and why: the setting if it names a protocol, else
    the vehicle's DSHOT_CONFIG (unread: DShot assumed, with the fix in the reason). A PWM range comes
    from the PWM_MAIN_* parameters read, PX4's defaults where one is missing or unset (-1)."""
    if setting not in ESC_SETTINGS:
        raise ValueError(f"esc_protocol {setting!r}: choose one of {', '.join(ESC_SETTINGS)}")

    def pwm(why: str) -> tuple[EscOutputs, str]:
        lo, hi, dis = (params.get(f"PWM_MAIN_{k}1") for k in ("MIN", "MAX", "DIS"))
        use = EscOutputs(
            "pwm",
            PWM.minimum if lo is None or lo < 0 else float(lo),
            PWM.maximum if hi is None or hi < 0 else float(hi),
            PWM.disarmed if dis is None or dis < 0 else float(dis),
        )
        return use, f"{why}: PWM {use.minimum:.0f}-{use.maximum:.0f} us, disarmed {use.disarmed:.0f}"

    if setting == "dshot":
        return DSHOT, "esc_protocol dshot"
    if setting == "pwm":
        return pwm("esc_protocol pwm")
    dshot = params.get("DSHOT_CONFIG")
    if dshot is None:
        return DSHOT, "DSHOT_CONFIG not read: DShot assumed (pass --esc-protocol pwm for PWM ESCs)"
    if dshot > 0:
        return DSHOT, f"DSHOT_CONFIG {dshot:.0f}: DShot"
    return pwm("DSHOT_CONFIG 0")
