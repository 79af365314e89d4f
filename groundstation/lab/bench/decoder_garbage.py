"""Decoder robustness at full size: 10^6 random bytes interleaved with valid frames.

``python -m groundstation.lab.bench.decoder_garbage [--random-bytes 1000000] [--seed 1]`` prints how many intact frames
went in, how many came out, the error counts, and the throughput. Exits 1 if any intact frame is lost.
(The test suite runs the same check with a smaller count.)
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time

from groundstation.core.protocol import Counts, Frame, FrameDecoder, encode_frame


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--random-bytes", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    pieces: list[bytes] = []
    sent: list[Frame] = []
    n_random = 0
    i = 0
    while n_random < args.random_bytes:
        junk = rng.randbytes(rng.randrange(1, 120))
        n_random += len(junk)
        frame = Frame(
            i & 0xFFFF,
            (i * 1000) & 0xFFFFFFFF,
            Counts(
                (
                    rng.randrange(-(2**31), 2**31),
                    rng.randrange(-(2**31), 2**31),
                    rng.randrange(-(2**31), 2**31),
                    rng.randrange(-(2**31), 2**31),
                )
            ),
        )
        sent.append(frame)
        # A zero ends the garbage, as a line glitch between two frames does.
        pieces.append(junk + b"\x00" + encode_frame(frame))
        i += 1
    stream = b"".join(pieces)
    dec = FrameDecoder()
    got: list[Frame] = []
    t0 = time.perf_counter()
    pos = 0
    while pos < len(stream):  # feed in random chunk sizes, like a serial port delivers
        step = rng.randrange(1, 512)
        got += dec.feed(stream[pos : pos + step])
        pos += step
    dt = time.perf_counter() - t0
    wanted = set(sent)
    recovered = [f for f in got if f in wanted]
    print(
        json.dumps(
            {
                "random_bytes": n_random,
                "stream_bytes": len(stream),
                "frames_sent": len(sent),
                "frames_recovered": len(recovered),
                "in_order": recovered == sent,
                "spurious_frames": len(got) - len(recovered),
                "errors": dec.stats.as_dict(),
                "throughput_MB_s": round(len(stream) / dt / 1e6, 2),
            },
            indent=1,
        )
    )
    return 0 if recovered == sent else 1


if __name__ == "__main__":
    sys.exit(main())
