"""The pure encoder path: wire bytes -> frames -> rotor speeds -> detector events.

One instance per board stream. It holds no port and no clock, so the same
object runs live (``service``), in ``replay``, in ``monitor`` and in the
benchmarks, and gives the same detections for the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.core.detector import CollisionEvent, Detector, SeedDetector
from groundstation.core.protocol import Counts, Frame, FrameDecoder, Hello, counts_per_rev
from groundstation.core.speed import SpeedEstimator, SpeedUpdate


@dataclass(frozen=True, slots=True)
class FrameResult:
    frame: Frame
    speed: SpeedUpdate | None = None
    event: CollisionEvent | None = None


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
        self.hello: Hello | None = None
        self._ppr_forced = ppr is not None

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
            if self.uses_block_speeds:
                rpm, t_s = update.block_rpm, update.block_t_s
            elif self.fast_speed is not None:
                fast = self.fast_speed.update(frame.t_us, body.counts)
                rpm, t_s = fast.rpm, fast.t_s
            else:
                rpm, t_s = update.rpm, update.t_s
            event = self.detector.update(t_s, rpm) if rpm is not None and t_s is not None else None
            return FrameResult(frame, update, event)
        if isinstance(body, Hello):
            self.hello = body
            if not self._ppr_forced:
                self.speed.set_counts_per_revolution(counts_per_rev(body.ppr))
                if self.fast_speed is not None:
                    self.fast_speed.set_counts_per_revolution(counts_per_rev(body.ppr))
        return FrameResult(frame)

    def reset_stream(self) -> None:
        """After a reconnect: the board may have rebooted, so start the speed windows afresh."""
        self.decoder.reset_sequence()
        self.speed.reset()
        if self.fast_speed is not None:
            self.fast_speed.reset()
        self.detector.reset()
