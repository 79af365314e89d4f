"""Collision detectors: timestamped rotor speeds in, collision events out. No I/O, no clock.

``SeedDetector`` is the seed's Algorithm 4.1 exactly (section 4.2.5): the mean
of the four current speeds must exceed ``n_min_rpm`` (eq. 4.40, the speed that
lifts 0.8 of the weight), each rotor's ratio of its current to its previous
speed is computed (eq. 4.39, where the printed v_in/v_in is a typo for
v_in/v_ip), any ratio at or below ``r_collision`` is a collision on the rotor
with the smallest ratio, and then nothing is detected for ``holdoff_s``.

``RotorResidualDetector`` ("ours") keeps the interface and fixes what chapter 4
reports as the seed's limits: one global blind second after each detection,
a ratio between consecutive samples that changes meaning with the sample rate,
and controller-induced changes on the other rotors read as impacts.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar, Protocol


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


@dataclass(frozen=True, slots=True)
class CollisionEvent:
    """A detection and the reasons behind it; the same names go to SQLite, Zenoh and Rerun."""

    t_s: float
    propeller: int  # 1..4, PX4 quad-X: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right
    ratio: float  # the ratio (or relative drop) that fired on that propeller
    rpm: tuple[float, ...]  # the four speeds at detection
    ratios: tuple[float, ...] = ()
    mean_rpm: float = 0.0
    detector: str = "seed"
    confidence: float = 1.0
    thresholds: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["rpm"] = list(self.rpm)
        d["ratios"] = [None if math.isinf(r) else r for r in self.ratios]
        return d


class Detector(Protocol):
    name: str

    def update(self, t_s: float, rpm: Sequence[float]) -> CollisionEvent | None: ...

    def config(self) -> dict[str, float]: ...

    def reconfigure(self, **values: float) -> None: ...

    def reset(self) -> None: ...


SEED_PARAMS: dict[str, Param] = {
    "n_min_rpm": Param(3800.0, "rpm", 0.0, 20000.0, "mean speed that must be exceeded (eq. 4.40; 0.8 of the weight)"),
    "r_collision": Param(0.9, "1", 0.05, 0.999, "ratio v_now/v_previous at or below which a rotor has collided"),
    "holdoff_s": Param(1.0, "s", 0.0, 10.0, "no detection for this long after one (section 4.2.5.4)"),
}


class _Configurable:
    PARAMS: ClassVar[dict[str, Param]] = {}

    def _set(self, values: dict[str, float]) -> None:
        unknown = set(values) - set(self.PARAMS)
        if unknown:
            raise ValueError(f"unknown parameter(s) {sorted(unknown)}; known: {sorted(self.PARAMS)}")
        checked = {k: self.PARAMS[k].check(k, v) for k, v in values.items()}
        for k, v in checked.items():
            setattr(self, k, v)

    def config(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.PARAMS}

    def reconfigure(self, **values: float) -> None:
        """Change parameters in place (all checked before any is applied)."""
        self._set(values)


class SeedDetector(_Configurable):
    """Algorithm 4.1, sample by sample."""

    PARAMS = SEED_PARAMS
    name = "seed"

    def __init__(self, n_min_rpm: float = 3800.0, r_collision: float = 0.9, holdoff_s: float = 1.0) -> None:
        self.n_min_rpm = 0.0
        self.r_collision = 0.0
        self.holdoff_s = 0.0
        self._set({"n_min_rpm": n_min_rpm, "r_collision": r_collision, "holdoff_s": holdoff_s})
        self.reset()

    def reset(self) -> None:
        self._previous: tuple[float, ...] | None = None
        self._last_detection_t: float | None = None

    def update(self, t_s: float, rpm: Sequence[float]) -> CollisionEvent | None:
        current = tuple(float(v) for v in rpm)
        previous, self._previous = self._previous, current
        if previous is None:
            return None
        if self._last_detection_t is not None and t_s - self._last_detection_t < self.holdoff_s:
            return None  # step 8: wait for Δt before the next evaluation
        mean = sum(current) / len(current)  # eq. 4.38
        if not mean > self.n_min_rpm:  # eq. 4.40
            return None
        # eq. 4.39; a rotor that was stopped has no ratio ("*" in the seed's tables).
        ratios = tuple(c / p if p > 0.0 else math.inf for c, p in zip(current, previous, strict=True))
        smallest = min(range(len(ratios)), key=ratios.__getitem__)
        if not ratios[smallest] <= self.r_collision:
            return None
        self._last_detection_t = t_s
        return CollisionEvent(
            t_s=t_s,
            propeller=smallest + 1,
            ratio=ratios[smallest],
            rpm=current,
            ratios=ratios,
            mean_rpm=mean,
            detector=self.name,
            confidence=1.0,
            thresholds=self.config(),
        )


OURS_PARAMS: dict[str, Param] = {
    "n_min_rpm": Param(3800.0, "rpm", 0.0, 20000.0, "mean speed that must be exceeded (eq. 4.40)"),
    "drop_threshold": Param(0.10, "1", 0.01, 0.9, "relative drop below the rotor's reference that fires"),
    "horizon_s": Param(0.04, "s", 0.005, 0.5, "how far back the reference speed is taken"),
    "rotor_holdoff_s": Param(0.6, "s", 0.0, 5.0, "per-rotor refractory time after a detection"),
    "common_mode_gain": Param(1.0, "1", 0.0, 1.0, "how much of the other rotors' mean change is removed"),
    "reaction_window_s": Param(0.5, "s", 0.0, 5.0, "after a detection, the diagonal rotor needs 3x the drop"),
}

#: PX4 quad-X: 1 front-right <-> 2 rear-left, 3 front-left <-> 4 rear-right (indices 0..3).
DIAGONAL = (1, 0, 3, 2)


class RotorResidualDetector(_Configurable):
    """Per-rotor residual detector, rate-independent ("ours").

    For each rotor the reference is its own speed ``horizon_s`` ago (a time
    horizon, not a sample count, so 50 Hz and 1 kHz streams mean the same). The
    residual is the rotor's relative change minus the mean relative change of
    the other three (their median, scaled by ``common_mode_gain``), so a collective thrust change by the
    controller cancels while a single braked rotor stands out. Each rotor has its
    own hold-off, so a second collision on another rotor during recovery is seen.
    Confidence grows with how far the residual passes the threshold.
    """

    PARAMS = OURS_PARAMS
    name = "ours"

    def __init__(
        self,
        n_min_rpm: float = 3800.0,
        drop_threshold: float = 0.10,
        horizon_s: float = 0.04,
        rotor_holdoff_s: float = 0.6,
        common_mode_gain: float = 1.0,
        reaction_window_s: float = 0.5,
    ) -> None:
        self.n_min_rpm = self.drop_threshold = self.horizon_s = self.rotor_holdoff_s = self.common_mode_gain = 0.0
        self.reaction_window_s = 0.0
        self._set(
            {
                "n_min_rpm": n_min_rpm,
                "drop_threshold": drop_threshold,
                "horizon_s": horizon_s,
                "rotor_holdoff_s": rotor_holdoff_s,
                "common_mode_gain": common_mode_gain,
                "reaction_window_s": reaction_window_s,
            }
        )
        self.reset()

    def reset(self) -> None:
        self._history: deque[tuple[float, tuple[float, ...]]] = deque()
        self._last_fire: list[float] = [-math.inf] * 4

    def _reference(self, t_s: float) -> tuple[float, ...] | None:
        # Newest sample at least horizon_s old; older ones are no longer needed.
        hist = self._history
        while len(hist) > 1 and hist[1][0] <= t_s - self.horizon_s + 1e-9:
            hist.popleft()
        if hist and hist[0][0] <= t_s - self.horizon_s * 0.5:
            return hist[0][1]
        return None

    def update(self, t_s: float, rpm: Sequence[float]) -> CollisionEvent | None:
        current = tuple(float(v) for v in rpm)
        reference = self._reference(t_s)
        self._history.append((t_s, current))
        if reference is None:
            return None
        mean = sum(current) / len(current)
        if not mean > self.n_min_rpm:
            return None
        rel = [c / r - 1.0 if r > 0.0 else 0.0 for c, r in zip(current, reference, strict=True)]
        n = len(rel)
        # Common mode = median of the other three: robust to one rotor braking and another recovering.
        residual = [rel[i] - self.common_mode_gain * sorted(rel[:i] + rel[i + 1 :])[1] for i in range(n)]

        # The rotor must itself have slowed (not only relative to the others): diagonal pairs trading
        # speed are the attitude controller at work, not an impact. And for reaction_window_s after a
        # detection, the diagonally opposite rotor (which the controller slows to rebalance, section
        # 4.2.5.3) needs three times the drop to count as a collision of its own.
        def threshold(i: int) -> float:
            recent = t_s - self._last_fire[DIAGONAL[i]] < self.reaction_window_s
            return self.drop_threshold * (3.0 if recent else 1.0)

        candidates = [
            i
            for i in range(n)
            if -residual[i] >= threshold(i)
            and -rel[i] >= threshold(i)
            and t_s - self._last_fire[i] >= self.rotor_holdoff_s
        ]
        if not candidates:
            return None
        hit = min(candidates, key=residual.__getitem__)
        self._last_fire[hit] = t_s
        excess = -residual[hit] / self.drop_threshold
        confidence = max(0.0, min(1.0, 1.0 - math.exp(-(excess - 0.5) * 1.5)))
        return CollisionEvent(
            t_s=t_s,
            propeller=hit + 1,
            ratio=1.0 + rel[hit],
            rpm=current,
            ratios=tuple(1.0 + r for r in rel),
            mean_rpm=mean,
            detector=self.name,
            confidence=confidence,
            thresholds=self.config(),
        )


DETECTORS: dict[str, type[SeedDetector] | type[RotorResidualDetector]] = {
    "seed": SeedDetector,
    "ours": RotorResidualDetector,
}


def make_detector(name: str, **params: float) -> SeedDetector | RotorResidualDetector:
    try:
        cls = DETECTORS[name]
    except KeyError:
        raise ValueError(f"unknown detector {name!r}; choose one of {sorted(DETECTORS)}") from None
    return cls(**params)
