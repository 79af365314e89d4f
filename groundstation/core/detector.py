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
and controller-induced changes on the other rotors read as impacts; fed the
autopilot's motor commands as well, it tells a commanded slowdown from a
braked rotor.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar, Protocol

from groundstation.core.command_model import CommandModel
from groundstation.core.detector_params import COMMAND_MODEL_PARAMS as COMMAND_MODEL_PARAMS
from groundstation.core.detector_params import OURS_PARAMS as OURS_PARAMS
from groundstation.core.detector_params import SEED_PARAMS as SEED_PARAMS
from groundstation.core.detector_params import Param as Param
from groundstation.core.frames import PROPELLERS
from groundstation.core.identify import MotorData, MotorFit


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
    #: a detection that waited for the motor commands of its moment: that moment (``t_s`` is when it was
    #: decided); None for one decided at once
    moment_t_s: float | None = None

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

    def forget_samples(self) -> None:
        """Drop the speeds seen so far (the stream had a gap) but keep the hold-off of a detection."""
        ...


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

    def forget_samples(self) -> None:
        self._previous = None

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


#: PX4 quad-X: 1 front-right <-> 2 rear-left, 3 front-left <-> 4 rear-right (indices 0..3).
DIAGONAL = (1, 0, 3, 2)
#: Spin sense per rotor (frames.PROPELLERS, one fact): the yaw mode of the mixer is +1 +1 -1 -1.
_SPIN = tuple(p.spin for p in PROPELLERS)


class RotorResidualDetector(_Configurable):
    """Single-rotor anomaly detector, rate-independent and per rotor ("ours").

    What the controller does to the rotors lies in the mixer's modes: collective (+ + + +), roll
    (- + + -), pitch (- + - +) and yaw (+ + - -) in PX4 quad-X order. Climbs, descents, steps, circles
    and the rebalancing after a strike move the first three; the yaw mode stays small because the yaw
    loop is slow and yaw is held. A rotor that an obstacle brakes on its own moves all four modes by a
    quarter of its drop, so the yaw-mode component of the rotors' relative speed changes, times four,
    is an estimate of a single rotor's drop that control manoeuvres do not produce. Its sign names
    the pair (1, 2 or 3, 4: the diagonals, which share a spin sense); the rotor of that pair that
    itself slowed is the one struck.

    Three checks make it a single-rotor event: the estimate is at least ``pattern_share`` of that
    rotor's own drop and at least ``mode_share`` of all four rotors' change (one rotor alone: 0.5),
    and the rotor was running within ``max_spread`` of the mean before (a rotor the controller is
    already slamming in a hard manoeuvre or a landing is not what a strike finds).

    Relative changes are taken against each rotor's speed ``horizon_s`` ago (a time horizon, so 50 Hz
    and 1 kHz mean the same), on a ``speed_window_s`` speed estimate (2 ms: at 1 kHz and 2048 PPR one
    count is 0.1 % of hover speed; at 50 Hz it is the frame). Each rotor has its own hold-off, so a
    second collision on another rotor during recovery is seen; for ``reaction_window_s`` after a
    detection the rotors the controller rebalances with need three times the drop, the diagonal (which
    it slows most, section 4.2.5.3) five times. Confidence grows with how far the estimate passes the
    threshold. Thresholds were chosen on emulated flights (``tombo-gs bench detector``, seeds 0-9) and
    checked on others (seeds 100-119); see docs/benchmarks.md.

    With the autopilot's motor commands (``autopilot_sample``, PX4's actuator outputs as the bridge receives
    them) each rotor's relative change is first divided by the change its own command explains
    (``CommandModel``: the command's steady speed through the motor's lag), so a rotor the controller slowed
    is not a rotor an obstacle slowed; the threshold grows by a share of the predicted changes
    (``PREDICTION_ERROR_SHARE``: a fast command change is placed to a few ms only), the struck rotor must
    itself be slowing, and while any rotor is commanded to its floor or ceiling (its ESC at a limit, the
    mixer clipping it and moving the others out of their modes) no rotor is named on the model's word. The
    encoders still trigger: commands that answer a strike arrive after it, so they cost no latency, and they
    let the threshold come down (``drop_threshold_commands`` 3.5 % instead of 5 %: chosen on tuning flights,
    seeds 0-59 of strikes and 0-99 of clean flights, for no false alarm there and a 1 kHz latency p99 under
    3 ms). Without fresh commands (none yet, or older than ``autopilot_stale_s``) it decides on the speeds
    alone, as before, and ``status`` says which.

    The command model (``COMMAND_MODEL_PARAMS``: lag, exponent, link delay) defaults to the emulated
    vehicle's; the service distrusts it (``distrust_model``: speeds alone) until ``apply_fit`` hands it
    one identified on this vehicle (``core.identify``), unless the operator gave it. On a slow link the
    commands of the last tens of ms are still on their way, and a drop they may yet explain waits for
    them: the threshold grows by ``uncovered_share`` times the recent command-driven change times the
    share of it the motor has followed in the uncovered span, and for ``reaction_window_s`` after a
    detection (the controller rebalancing, section 4.2.5.3) no rotor is judged before the commands of
    its moment have come. A drop that passes only without that allowance waits (``max_defer_s`` at most)
    and is decided again with them, reported when decided: on a slow link, latency is what buys the
    false alarms down (``bench detector --variants`` shows the cost per link).

    One shape needs no commands to tell: a rotor that slows faster than its motor could brake it
    (``_beyond_motor``: at most 1 - exp(-dt / lag) of its speed in dt with its ESC at 0 V, times
    ``brake_speedup``) is struck. Such a drop is decided at once, past the allowance for commands on
    their way, an ESC at a limit, the spread and the rebalancing's harder need: a second strike on a
    heavy rotor still recovering from the first is seen, and on a slow link a hard strike does not wait.
    """

    PARAMS = OURS_PARAMS
    name = "ours"

    def __init__(
        self,
        n_min_rpm: float = 3300.0,
        drop_threshold: float = 0.05,
        drop_threshold_commands: float = 0.035,
        horizon_s: float = 0.02,
        rotor_holdoff_s: float = 0.6,
        own_drop_share: float = 0.6,
        reaction_window_s: float = 0.5,
        pattern_share: float = 0.5,
        speed_window_s: float = 0.002,
        mode_share: float = 0.33,
        max_spread: float = 0.15,
        motor_tau_s: float = 0.04,
        command_exponent: float = 0.45,
        command_floor_pct: float = 10.0,
        command_ceiling_pct: float = 95.0,
        autopilot_delay_s: float = 0.008,
        autopilot_stale_s: float = 0.3,
        uncovered_share: float = 1.0,
        max_defer_s: float = 0.12,
        brake_speedup: float = 1.25,
    ) -> None:
        self.n_min_rpm = self.drop_threshold = self.horizon_s = self.rotor_holdoff_s = 0.0
        self.own_drop_share = self.reaction_window_s = self.pattern_share = self.speed_window_s = 0.0
        self.mode_share = self.max_spread = 0.0
        self.drop_threshold_commands = 0.0
        self.motor_tau_s = self.command_exponent = self.command_floor_pct = self.command_ceiling_pct = 0.0
        self.autopilot_delay_s = self.autopilot_stale_s = 0.0
        self.uncovered_share = self.max_defer_s = self.brake_speedup = 0.0
        self._set(
            {
                "n_min_rpm": n_min_rpm,
                "drop_threshold": drop_threshold,
                "drop_threshold_commands": drop_threshold_commands,
                "horizon_s": horizon_s,
                "rotor_holdoff_s": rotor_holdoff_s,
                "own_drop_share": own_drop_share,
                "reaction_window_s": reaction_window_s,
                "pattern_share": pattern_share,
                "speed_window_s": speed_window_s,
                "mode_share": mode_share,
                "max_spread": max_spread,
                "motor_tau_s": motor_tau_s,
                "command_exponent": command_exponent,
                "command_floor_pct": command_floor_pct,
                "command_ceiling_pct": command_ceiling_pct,
                "autopilot_delay_s": autopilot_delay_s,
                "autopilot_stale_s": autopilot_stale_s,
                "uncovered_share": uncovered_share,
                "max_defer_s": max_defer_s,
                "brake_speedup": brake_speedup,
            }
        )
        self.reset()

    def reset(self) -> None:
        self._history: deque[tuple[float, tuple[float, ...]]] = deque()
        self._last_fire: list[float] = [-math.inf] * 4
        self.commands = CommandModel()
        #: per rotor, the spans [first, last] of its commands at its ESC's floor or ceiling, oldest first
        self._limited: list[deque[list[float]]] = [deque() for _ in range(4)]
        self._previous_command_t = -math.inf
        #: the recent size of the command-driven yaw-mode change (a decaying peak): what the commands not yet
        #: received may still do to the speeds
        self._command_peak = 0.0
        self._peak_t = -math.inf
        #: detections waiting for the commands of their moment, oldest first: (t_s, t_ref, reference, current,
        #: measured)
        self._deferred: deque[tuple[float, float, tuple[float, ...], tuple[float, ...], list[float]]] = deque()
        self.deferred_fired = 0  # deferred detections the late commands did not explain
        self.deferred_dropped = 0  # ... and those they did
        #: the speeds and commands the station identifies the vehicle from (``core.identify``)
        self.motor_data = MotorData()

    def forget_samples(self) -> None:
        self._history.clear()
        self._deferred.clear()  # their moments are on the other side of the gap

    #: Where the command model comes from: "configured" (its parameters, as given), "identified" (fitted in
    #: flight, ``apply_fit``), or "identifying" (not yet, or the fit is poor: speeds alone decide).
    model_source = "configured"
    model_reason = "the configured parameters"

    def distrust_model(self, reason: str) -> None:
        """Decide on the speeds alone until ``apply_fit`` gives a model fitted on this vehicle."""
        self.model_source, self.model_reason = "identifying", reason

    def apply_fit(self, fit: MotorFit) -> bool:
        """Take an identified command model if it converged (True); a poor one leaves things as they are."""
        if not fit.converged:
            if self.model_source == "identifying":
                self.model_reason = f"fit not good enough yet (R2 {fit.r2:.2f}, {fit.samples} samples)"
            return False
        self.set_model(
            "identified",
            f"R2 {fit.r2:.2f} on {fit.samples} samples",
            motor_tau_s=min(0.5, max(0.005, fit.tau_s)),
            command_exponent=min(1.0, max(0.1, fit.exponent)),
            autopilot_delay_s=min(0.2, max(0.0, fit.delay_s)),
        )
        return True

    def set_model(self, source: str, reason: str, **params: float) -> None:
        """The command model and where it came from, at once (``replay`` sets what the flight had). The
        commands received so far are read again through the new model: knots made with the old exponent,
        lag and delay would otherwise predict a step on every rotor where the models meet."""
        changed = any(getattr(self, k) != v for k, v in params.items())
        self.reconfigure(**params)
        self.model_source, self.model_reason = source, reason
        if changed:
            self._rebuild_commands()

    def _rebuild_commands(self) -> None:
        samples = self.commands.samples
        self.commands = CommandModel()
        self._limited = [deque() for _ in range(4)]
        self._previous_command_t = -math.inf
        self._command_peak, self._peak_t = 0.0, -math.inf
        t_rx, pct = self.motor_data.recent_commands(CommandModel.KEEP_S)
        for t, row in zip(t_rx, pct, strict=True):
            self._add_command(float(t), [float(v) for v in row])
        self.commands.samples = samples  # the status counts what came in, not what was read again

    def model(self) -> dict[str, object]:
        """The command model as ``set_model`` takes it back: source, reason, parameters."""
        return {
            "source": self.model_source,
            "reason": self.model_reason,
            "params": {k: getattr(self, k) for k in COMMAND_MODEL_PARAMS},
        }

    def autopilot_sample(self, t_rx_s: float, command_pct: Sequence[float]) -> None:
        """The autopilot's four motor commands (% throttle), received at ``t_rx_s`` on the detector's
        clock. The command explains the speed change it causes, so a drop it explains is a manoeuvre."""
        self.motor_data.add_commands(t_rx_s, command_pct)
        self._add_command(t_rx_s, command_pct)

    def _add_command(self, t_rx_s: float, command_pct: Sequence[float]) -> None:
        t_s = t_rx_s - self.autopilot_delay_s
        proxy = [max(float(c), self.command_floor_pct, 0.1) ** self.command_exponent for c in command_pct]
        if self.commands.add(t_s, proxy, self.motor_tau_s):
            for i, c in enumerate(command_pct):
                spans = self._limited[i]
                if not self.command_floor_pct < c < self.command_ceiling_pct:
                    if spans and spans[-1][1] == self._previous_command_t:
                        spans[-1][1] = t_s  # the same span goes on
                    else:
                        spans.append([t_s, t_s])
                while spans and spans[0][1] < t_s - CommandModel.KEEP_S:
                    spans.popleft()
            self._previous_command_t = t_s

    @property
    def status(self) -> dict[str, object]:
        """What the detector decides with: ``autopilot`` is "commands" while fresh ones come in (no older
        than ``autopilot_stale_s`` against the newest speeds), else "speeds only" (today's behaviour
        without an autopilot link, and after one stopped)."""
        t_s = self._history[-1][0] if self._history else None
        fresh = t_s is not None and self._commands_fresh(t_s)
        return {
            "autopilot": "commands" if fresh else "speeds only",
            "command_samples": self.commands.samples,
            "command_model": self.model_source,
            "command_model_why": self.model_reason,
            "motor_tau_s": self.motor_tau_s,
            "command_exponent": self.command_exponent,
            "autopilot_delay_s": self.autopilot_delay_s,
        }

    def _commands_fresh(self, t_s: float) -> bool:
        cm = self.commands
        return self.model_source != "identifying" and bool(cm.samples) and t_s - cm.newest_t_s <= self.autopilot_stale_s

    #: How wrong a predicted change may be, as a share of it: the link's jitter and the motor model's
    #: lag misplace a fast command change by a few ms of a 20 ms horizon (chosen on tuning flights 0-39).
    PREDICTION_ERROR_SHARE = 0.3

    #: the decaying peak's time constant [s]: how long a manoeuvre's size is remembered (chosen)
    COMMAND_PEAK_TAU_S = 1.0

    def _explained(self, t_s: float, t_ref: float, rel: list[float]) -> tuple[list[float], float | None]:
        """Each rotor's relative change less what its command explains (the residual of a manoeuvre is
        small, a strike's is its whole drop: the commands that answer it arrive after the encoder), and
        how far off the yaw-mode residual may be (None: no fresh commands, ``rel`` itself back)."""
        cm = self.commands
        if not self._commands_fresh(t_s):
            return rel, None
        now, then = cm.filtered(t_s, self.motor_tau_s), cm.filtered(t_ref, self.motor_tau_s)
        if now is None or then is None:
            return rel, None
        predicted = [now[i] / then[i] - 1.0 for i in range(4)]
        uncertainty = self.PREDICTION_ERROR_SHARE * sum(abs(p) for p in predicted)
        return [(1.0 + rel[i]) / (1.0 + predicted[i]) - 1.0 for i in range(4)], uncertainty

    def _track_commands(self, t_s: float, t_ref: float) -> float:
        """Update the recent peak of the command-driven yaw-mode change and return what the commands not yet
        received (sent after the newest one, up to ``t_s``) may still add to the residual: that peak times
        the share of a command change the motor has followed in the uncovered span."""
        cm = self.commands
        now, then = cm.filtered(min(t_s, cm.newest_t_s), self.motor_tau_s), cm.filtered(t_ref, self.motor_tau_s)
        if now is not None and then is not None:
            yaw = abs(sum(_SPIN[i] * (now[i] / then[i] - 1.0) for i in range(4)))
            decay = math.exp(-(t_s - self._peak_t) / self.COMMAND_PEAK_TAU_S) if self._peak_t > -math.inf else 0.0
            self._command_peak = max(yaw, self._command_peak * decay)
            self._peak_t = t_s
        uncovered = max(0.0, t_s - cm.newest_t_s)
        return self.uncovered_share * self._command_peak * (1.0 - math.exp(-uncovered / self.motor_tau_s))

    #: the short look back of ``_beyond_motor`` [s]: a strike's first milliseconds, where its drop outruns
    #: any motor most (chosen: a few speed windows at 1 kHz; at 50 Hz the frame before is the reference)
    BEYOND_LOOKBACK_S = 0.005

    def _beyond_motor(
        self, t_ref: float, t_s: float, reference: tuple[float, ...], current: tuple[float, ...], rotor: int
    ) -> bool:
        """Whether a rotor's speed fell since ``t_ref`` (or in the last ``BEYOND_LOOKBACK_S``) by more than
        its motor could make it. Braking with its ESC at 0 V (the back-EMF driving the current), a motor
        slows at a relative rate of (K_t K_b / R + drag / w) / J, under the 1/lag of its small-signal
        answer (K_t K_b / R + 2 drag / w) / J that the station identifies: in dt it loses at most
        1 - exp(-dt / lag) of its speed (``brake_speedup`` times faster for an ESC that brakes harder). A
        strike takes a quarter or more of a rotor's speed in milliseconds (section 4.1), so this tells
        the two apart by shape, whatever the commands still on their way or the ESC's limits."""
        if self.brake_speedup <= 0.0:
            return False
        rate = self.brake_speedup / self.motor_tau_s
        now = current[rotor]
        if now / reference[rotor] < math.exp(-rate * (t_s - t_ref)):
            return True
        if self._history[-1][0] != t_s:
            return False  # a deferred moment, decided again later: its short look back is gone
        for t_k, speeds in reversed(self._history):
            if t_k <= t_s - self.BEYOND_LOOKBACK_S:
                return t_k > t_ref and now / speeds[rotor] < math.exp(-rate * (t_s - t_k))
        return False

    def _esc_limited(self, t_s: float, span_s: float) -> bool:
        """Whether any rotor's command was at its ESC's floor or ceiling in the ``span_s`` before ``t_s``:
        spans of such commands, not only the newest, so that a moment decided again once its commands
        came still sees the limit it was in when newer commands are at the limit too."""
        return any(a <= t_s and b > t_s - span_s for spans in self._limited for a, b in spans)

    #: at most this many moments wait at once (a strike's drop passes at every frame for tens of ms)
    MAX_DEFERRED = 64

    def _replay_deferred(self, t_s: float) -> CollisionEvent | None:
        """The deferred moments whose commands have come (or that waited ``max_defer_s``), oldest first:
        each decided again with them; the first that passes is reported at ``t_s`` (now: the latency is
        what it waited), and answers the others."""
        pending = self._deferred
        while pending:
            t_then, t_ref, reference, current, measured = pending[0]
            if self.commands.newest_t_s < t_then and t_s - t_then < self.max_defer_s:
                return None
            pending.popleft()
            rel, uncertainty = self._explained(t_then, t_ref, measured)
            event = self._decide(t_then, t_ref, reference, current, measured, rel, uncertainty, 0.0, report_t_s=t_s)
            if event is not None:
                self.deferred_fired += 1
                return event
            self.deferred_dropped += 1
        return None

    def _reference(self, t_s: float) -> tuple[float, tuple[float, ...]] | None:
        # Newest sample at least horizon_s old; older ones are no longer needed.
        hist = self._history
        while len(hist) > 1 and hist[1][0] <= t_s - self.horizon_s + 1e-9:
            hist.popleft()
        if hist and hist[0][0] <= t_s - self.horizon_s * 0.5:
            return hist[0]
        return None

    def update(self, t_s: float, rpm: Sequence[float]) -> CollisionEvent | None:
        current = tuple(float(v) for v in rpm)
        found = self._reference(t_s)
        self._history.append((t_s, current))
        self.motor_data.add_speeds(t_s, current)
        replayed = self._replay_deferred(t_s)
        if replayed is not None:
            return replayed
        if found is None:
            return None
        t_ref, reference = found
        mean = sum(current) / len(current)
        if not mean > self.n_min_rpm or not sum(reference) > 4.0 * self.n_min_rpm or min(reference) <= 0.0:
            return None
        measured = [c / r - 1.0 for c, r in zip(current, reference, strict=True)]
        rel, uncertainty = self._explained(t_s, t_ref, measured)
        # The commands sent since the newest one received are not known yet: on a slow link they may well
        # explain a drop. One that would pass only if they do not waits for them (``max_defer_s`` at most).
        in_flight = self._track_commands(t_s, t_ref) if uncertainty is not None else 0.0
        rebalancing = uncertainty is not None and t_s - max(self._last_fire) < self.reaction_window_s
        if rebalancing and self.commands.newest_t_s < t_s:
            in_flight = math.inf  # the controller answers a strike with commands still on their way: wait
        event = self._decide(t_s, t_ref, reference, current, measured, rel, uncertainty, in_flight)
        waits = event is None and in_flight > 0.0 and len(self._deferred) < self.MAX_DEFERRED
        if waits and self._decide(t_s, t_ref, reference, current, measured, rel, uncertainty, 0.0, dry_run=True):
            self._deferred.append((t_s, t_ref, reference, current, measured))
        return event

    def _decide(
        self,
        t_s: float,
        t_ref: float,
        reference: tuple[float, ...],
        current: tuple[float, ...],
        measured: list[float],
        rel: list[float],
        uncertainty: float | None,
        in_flight: float,
        *,
        report_t_s: float | None = None,
        dry_run: bool = False,
    ) -> CollisionEvent | None:
        """Every check on one moment's residuals; the event (at ``report_t_s``, default ``t_s``) if they all
        pass. ``dry_run``: only whether they would, nothing recorded."""
        with_commands = uncertainty is not None
        threshold = self.drop_threshold_commands if with_commands else self.drop_threshold
        # Yaw-mode component x 4 = the drop of one rotor of the pair its sign names.
        yaw_mode = rel[0] * _SPIN[0] + rel[1] * _SPIN[1] + rel[2] * _SPIN[2] + rel[3] * _SPIN[3]
        drop = abs(yaw_mode)
        if drop < threshold:
            return None
        pair = [i for i in range(4) if _SPIN[i] * yaw_mode < 0.0]  # rotors whose slowing explains it
        hit = min(pair, key=rel.__getitem__)
        # A rotor slowing faster than its motor could brake it is struck, whatever the commands still on
        # their way or the ESC's limits: it is decided now, and the checks against manoeuvres below that
        # only a motor's own slowing needs are not made.
        beyond = with_commands and self._beyond_motor(t_ref, t_s, reference, current, hit)
        if not beyond and drop < threshold + (uncertainty or 0.0) + in_flight:
            return None
        # Single-rotor pattern: a braked rotor's own drop shows in full in the yaw-mode estimate; a roll or
        # pitch manoeuvre moves single rotors a lot and the yaw mode little (it leaks in only through the
        # nonlinearity of large commands), so its estimate is a small share of the rotor's change.
        # A rotor the controller already drives far from the others (a hard manoeuvre, a landing) is not
        # in the state a strike finds it in: hovering or cruising, near the mean.
        ref_mean = sum(reference) / 4.0
        if not beyond and abs(reference[hit] / ref_mean - 1.0) > self.max_spread:
            return None
        norm = math.sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2] + rel[3] * rel[3])
        if drop < self.pattern_share * -rel[hit] or drop < self.mode_share * 2.0 * norm:
            return None  # (mode_share: of all four rotors' change, one rotor alone gives 0.5)
        limit_span_s = self.horizon_s + 2.0 * self.motor_tau_s
        esc_limited = self._esc_limited(t_s, limit_span_s)
        if with_commands and not beyond and (measured[hit] > -0.5 * threshold or esc_limited):
            # Not slowing, or an ESC at a limit: that rotor's speed neither follows its command nor the
            # controller's, and the mixer, clipping it, moves the others out of their modes too.
            return None
        if t_s - self._last_fire[hit] < self.rotor_holdoff_s:
            return None  # the rotor already being recovered explains the signature
        # After a detection the controller rebalances hard for a while: the diagonal rotor it slows
        # (section 4.2.5.3) must itself lose five times the threshold to count as struck, any other
        # rotor three times.
        if beyond:
            need = 0.0
        elif t_s - self._last_fire[DIAGONAL[hit]] < self.reaction_window_s:
            need = 5.0 * threshold
        elif t_s - max(self._last_fire) < self.reaction_window_s:
            need = 3.0 * threshold
        else:
            need = 0.0
        if -rel[hit] < max(need, self.own_drop_share * drop):
            return None  # not braked enough itself: the others speeding up, or the controller's doing
        if dry_run:
            return CollisionEvent(t_s=t_s, propeller=hit + 1, ratio=1.0 + rel[hit], rpm=current, detector=self.name)
        self._last_fire[hit] = t_s
        self._deferred.clear()  # a detection now answers the waiting moments too
        self.motor_data.exclude(t_s - 0.1, t_s + 1.0)  # a strike and its recovery follow no command
        excess = drop / threshold
        confidence = max(0.0, min(1.0, 1.0 - math.exp(-(excess - 0.5) * 1.5)))
        return CollisionEvent(
            moment_t_s=None if report_t_s is None else t_s,
            t_s=t_s if report_t_s is None else report_t_s,
            propeller=hit + 1,
            ratio=1.0 + rel[hit],
            rpm=current,
            ratios=tuple(1.0 + r for r in rel),
            mean_rpm=sum(current) / len(current),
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
