"""The pure encoder path: wire bytes -> frames -> rotor speeds -> detector events.

One instance per board stream. It holds no port and no clock, so the same
object runs live (``service``), in ``replay``, in ``monitor`` and in the
benchmarks, and gives the same detections for the same bytes.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from groundstation.core.bearing import BASELINE_INTERVALS, CountSample, estimate_bearing
from groundstation.core.detector import CollisionEvent, Detector, SeedDetector
from groundstation.core.frames import PROPELLERS, prop_angle_to_body, wrap_pi
from groundstation.core.protocol import Counts, Frame, FrameDecoder, Hello, Index, counts_per_rev
from groundstation.core.speed import PeriodicErrorModel, SpeedEstimator, SpeedUpdate

#: Counts kept per board for timing an impact's onset after its detection [s].
HISTORY_S = 0.25
#: After a detection, frames are tried for the bearing this long [s], once this many have arrived after it.
BEARING_WITHIN_S = 0.1
BEARING_FRAMES_AFTER = 4
#: The onset is at most this long before its detection (the detectors' latency, 50 Hz included) [s].
ONSET_BEFORE_DETECTION_S = 0.04


@dataclass(frozen=True, slots=True)
class ObstacleBearing:
    """Where the obstacle of a detection lies around the struck rotor's hub, from the blade angle at the
    onset (``core.bearing``); only with a board that sends INDEX frames."""

    propeller: int
    onset_t_s: float  # board time of the onset
    detected_t_s: float  # the detection it belongs to
    #: body FRD, from the hub: the angle of the obstacle's direction, atan2(y, x) (0 forward, +pi/2 right)
    bearing_body_rad: float
    sigma_rad: float
    ambiguous: bool
    #: the other wing's candidate, 180 degrees round (the station may know better which wing it was: an
    #: obstacle already on its map)
    other_body_rad: float = math.nan

    def as_dict(self) -> dict[str, object]:
        return {
            "propeller": self.propeller,
            "onset_t_s": round(self.onset_t_s, 5),
            "bearing_body_deg": round(math.degrees(self.bearing_body_rad), 1),
            "sigma_deg": round(math.degrees(self.sigma_rad), 1),
            "ambiguous": self.ambiguous,
            "other_body_deg": round(math.degrees(self.other_body_rad), 1),
        }


@dataclass(frozen=True, slots=True)
class FrameResult:
    frame: Frame
    speed: SpeedUpdate | None = None
    event: CollisionEvent | None = None
    bearing: ObstacleBearing | None = None


class EncoderPipeline:
    """Decoder, speed estimator and detector for one board.

    Algorithm 4.1 compares two consecutive speed samples, so the seed detector
    gets the non-overlapping window speeds (one per ``window_s``, 20 ms like the
    seed's board whatever the frame rate). Detectors that reason in time rather
    than in samples (``ours``) get the sliding speed of every frame.
    """

    def __init__(self, detector: Detector | None = None, window_s: float = 0.02, ppr: int | None = None) -> None:
        self.detector: Detector = detector if detector is not None else SeedDetector()
        self.decoder = FrameDecoder()
        self.speed = SpeedEstimator(counts_per_rev(ppr or 2048), window_s)
        # A detector that reasons in time may ask for its own, shorter speed window (fast frames resolve
        # a rotor's speed in a few ms: at 1 kHz and 2048 PPR one count is 0.1 % of hover speed).
        fast_s = getattr(self.detector, "speed_window_s", None)
        self.fast_speed = SpeedEstimator(counts_per_rev(ppr or 2048), fast_s) if fast_s else None
        #: the rotors' periodic count errors, taken out of the fast speeds (not the seed's block speeds)
        self.periodic = PeriodicErrorModel(counts_per_rev(ppr or 2048)) if fast_s else None
        self.hello: Hello | None = None
        self._ppr_forced = ppr is not None
        #: the latest INDEX frame (None: the board sends none, and no bearing is estimated)
        self.index: Index | None = None
        self._history: deque[tuple[float, tuple[int, ...], tuple[int, ...]]] = deque()
        self._pending: list[tuple[CollisionEvent, int]] = []  # detections awaiting their bearing, frames since

    @property
    def uses_block_speeds(self) -> bool:
        return isinstance(self.detector, SeedDetector)

    def feed(self, data: bytes) -> list[FrameResult]:
        return [self.process(frame) for frame in self.decoder.feed(data)]

    def process(self, frame: Frame) -> FrameResult:
        body = frame.body
        if isinstance(body, Counts):
            update = self.speed.update(frame.t_us, body.counts)
            if update.restarted:
                # Nothing before a gap is compared with what comes after it.
                self.detector.forget_samples()
                if self.fast_speed is not None:
                    self.fast_speed.reset()
                if self.periodic is not None:
                    self.periodic.forget_history()
            if self.uses_block_speeds:
                rpm, t_s = update.block_rpm, update.block_t_s
            elif self.fast_speed is not None:
                correction = None
                if self.periodic is not None:
                    g = self.periodic.observe(update.t_s, body.counts)
                    err = self.periodic.error
                    correction = (err(0, g[0]), err(1, g[1]), err(2, g[2]), err(3, g[3]))
                fast = self.fast_speed.update(frame.t_us, body.counts, correction)
                rpm, t_s = fast.rpm, fast.t_s
            else:
                rpm, t_s = update.rpm, update.t_s
            event = self.detector.update(t_s, rpm) if rpm is not None and t_s is not None else None
            bearing = self._track_bearing(update, body.counts, event) if self.index is not None else None
            return FrameResult(frame, update, event, bearing)
        if isinstance(body, Index):
            self.index = body
            return FrameResult(frame)
        if isinstance(body, Hello):
            self.hello = body
            if not self._ppr_forced:
                self.speed.set_counts_per_revolution(counts_per_rev(body.ppr))
                if self.fast_speed is not None:
                    self.fast_speed.set_counts_per_revolution(counts_per_rev(body.ppr))
                if self.periodic is not None and self.periodic.counts_per_revolution != counts_per_rev(body.ppr):
                    self.periodic = PeriodicErrorModel(counts_per_rev(body.ppr))
        return FrameResult(frame)

    def _track_bearing(
        self, update: SpeedUpdate, counts: tuple[int, ...], event: CollisionEvent | None
    ) -> ObstacleBearing | None:
        """Keep the recent counts with the index latches, and time the onset of each detection's impact
        once enough frames after it have come. After the hot path's detection, never before it."""
        assert self.index is not None
        if update.restarted:
            self._history.clear()
            self._pending.clear()
        now = update.t_s
        self._history.append((now, counts, self.index.latched))
        while self._history and self._history[0][0] < now - HISTORY_S:
            self._history.popleft()
        # Each detection waits for its frames: counted, not searched for in the history on every frame.
        if self._pending:
            self._pending = [(ev, frames + 1) for ev, frames in self._pending]
        if event is not None:
            self._pending.append((event, 0))
        for waiting in list(self._pending):
            ev, frames_after = waiting
            if now - ev.t_s > BEARING_WITHIN_S or not (self.index.valid >> (ev.propeller - 1)) & 1:
                self._pending.remove(waiting)
                continue
            if frames_after < BEARING_FRAMES_AFTER:
                continue
            found = self._estimate(ev)
            if found is not None:
                self._pending.remove(waiting)
                return found
        return None

    def _estimate(self, ev: CollisionEvent) -> ObstacleBearing | None:
        i = ev.propeller - 1
        # From a few frames before the latest the onset can be (the detector's latency bound) to now: an
        # older speed change of the controller's must not be taken for the impact.
        times = [t for t, _, _ in self._history]
        if len(times) < 2:
            return None
        frame_s = (times[-1] - times[0]) / (len(times) - 1)
        moment = ev.moment_t_s if ev.moment_t_s is not None else ev.t_s  # a deferred detection's own moment
        start = moment - ONSET_BEFORE_DETECTION_S - (BASELINE_INTERVALS + 2) * frame_s
        rows = [(t, c[i], idx[i]) for t, c, idx in self._history if t >= start]
        if len(rows) < 2:
            return None
        sign = 1 if rows[-1][1] >= rows[0][1] else -1  # counts run down on a rotor wired the other way
        samples = [CountSample(t, sign * c, sign * ix) for t, c, ix in rows]
        prop = PROPELLERS[i]
        arm_body = math.atan2(prop.y_sign, prop.x_sign)
        est = estimate_bearing(
            samples, self.speed.counts_per_revolution, prior_rad=(prop_angle_to_body(arm_body, prop.spin),)
        )
        if est is None or not moment - ONSET_BEFORE_DETECTION_S <= est.onset.t_s <= moment:
            return None
        return ObstacleBearing(
            propeller=ev.propeller,
            onset_t_s=est.onset.t_s,
            detected_t_s=ev.t_s,
            bearing_body_rad=wrap_pi(prop_angle_to_body(est.bearing_rad, prop.spin)),
            sigma_rad=est.sigma_rad,
            ambiguous=est.ambiguous,
            other_body_rad=wrap_pi(prop_angle_to_body(est.candidates[1 - est.wing], prop.spin)),
        )

    def reset_stream(self) -> None:
        """After a reconnect: the board may have rebooted, so start the speed windows afresh."""
        self.decoder.reset_sequence()
        self.speed.reset()
        if self.fast_speed is not None:
            self.fast_speed.reset()
        if self.periodic is not None:
            self.periodic.reset()
        self.detector.reset()
        self.index = None
        self._history.clear()
        self._pending.clear()
