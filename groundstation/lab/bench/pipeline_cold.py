"""Why the link benchmark's per-frame time exceeds the pure pipeline's: the cost of waking up cold.

``python -m groundstation.lab.bench.pipeline_cold`` times decode + speed + detect for the same 5000 frames fed back to
back and with a 1 ms sleep before each (as at 1 kHz), and prints p50/p99 of both.
"""

from __future__ import annotations

import time

import numpy as np

from emulators.encoder_board import BoardSim, ProfileAngles, make_profile
from groundstation.core.pipeline import EncoderPipeline
from groundstation.core.protocol import encode_frame


def main() -> None:
    sim = BoardSim(ProfileAngles(make_profile("collision", 20)), rate_hz=1000)
    wires = [encode_frame(sim.step()) for _ in range(5000)]
    for label, gap_s in (("back to back", 0.0), ("1 ms apart", 0.001)):
        pipe = EncoderPipeline()
        ns = []
        for w in wires:
            if gap_s:
                time.sleep(gap_s)
            t0 = time.perf_counter_ns()
            pipe.feed(w)
            ns.append(time.perf_counter_ns() - t0)
        us = np.asarray(ns) / 1000.0
        print(f"{label:>13}: p50 {np.percentile(us, 50):5.1f} µs  p99 {np.percentile(us, 99):5.1f} µs")


if __name__ == "__main__":
    main()
