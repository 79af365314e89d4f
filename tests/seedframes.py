"""Board frames whose 20 ms windows read back a given rpm sequence: the seed's numbers on the wire."""

from __future__ import annotations

from collections.abc import Sequence

from groundstation.core.protocol import Counts, Frame, Hello, encode_frame

CPR = 8192  # 2048 PPR, x4


def frames_for_rpm(
    rpm_rows: Sequence[Sequence[float]], period_s: float = 0.02, t0_us: int = 1_000_000, seq0: int = 0
) -> list[Frame]:
    """One counts frame per row; counts grow so that row k is the speed over window k."""
    frames = [Frame(seq0 & 0xFFFF, t0_us & 0xFFFFFFFF, Counts((0, 0, 0, 0)))]
    exact = [0.0, 0.0, 0.0, 0.0]
    for k, row in enumerate(rpm_rows, start=1):
        exact = [c + r / 60.0 * CPR * period_s for c, r in zip(exact, row, strict=True)]
        counts = tuple(round(c) for c in exact)
        t_us = t0_us + round(k * period_s * 1e6)
        frames.append(Frame((seq0 + k) & 0xFFFF, t_us & 0xFFFFFFFF, Counts(counts)))  # type: ignore[arg-type]
    return frames


def wire_for_rpm(rpm_rows: Sequence[Sequence[float]], hello: bool = True, **kw: float) -> bytes:
    frames = frames_for_rpm(rpm_rows, **kw)  # type: ignore[arg-type]
    head = encode_frame(Frame(0xFFFF, 0, Hello(ppr=2048, rate_hz=50))) if hello else b""
    return head + b"".join(encode_frame(f) for f in frames)


def steady(rpm: float, n: int) -> list[list[float]]:
    return [[rpm] * 4 for _ in range(n)]


def with_rotor(rows: list[list[float]], rotor: int, values: Sequence[float]) -> list[list[float]]:
    """Replace rotor (1..4) speeds in consecutive rows starting at the first row."""
    out = [list(r) for r in rows]
    for i, v in enumerate(values):
        out[i][rotor - 1] = v
    return out


# Section 4.3.1.2, hover with d = 0.5 m: three impacts in one flight.
HOVER_P3 = [4600, 3975, 3650, 4100, 4600]  # ratios 0.86, 0.92: detected on propeller 3
HOVER_P1_MILD = [4750, 4575, 4550, 4750]  # ratios 0.96, 0.99: undetected
HOVER_P1_STRONG = [4775, 4475, 3925, 4400, 4775]  # ratios 0.94, 0.88: detected on the second drop
# Section 4.3.2.2, flight towards the target.
RIGID_P1 = [5550, 5000, 1425, 0, 0, 350, 350, 925, 1700, 3075, 4575]
TOMBO_P3 = [4450, 3900, 3300, 2775, 2675, 2925, 3325, 3850, 4425]
