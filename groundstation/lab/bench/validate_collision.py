"""Chapter 4.1 validation: the Tombo propeller model beside the seed's numbers.

``python -m groundstation.lab.bench.validate_collision`` prints
1. the section 4.2.3 encoder sequences at 4500 rpm (20 ms windows) for impacts covering 10 %, 50 % and
   100 % of a window (target: within 5 %);
2. Table 4.3's five bench cases: minimum angular velocity as the bench's 250 Hz encoder reads it
   (target: within 15 %), number of impacts, time between them, peak force, shape recovery time and
   time to the minimum (target: the same trends).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from emulators.physics.impact_bench import impact_experiment, window_speeds
from emulators.physics.params import BENCH_ENCODER_WINDOW_S

SEQUENCES = {0.1: [4500, 4366, 1710, 1624], 0.5: [4500, 3487, 1357], 1.0: [4500, 1901, 1557]}
# Table 4.3: (w0 rad/s, impacts, peak forces N, time between ms, shape recovery ms, time to min ms, min rad/s)
TABLE_4_3 = [
    (105, 1, (42.6,), None, 29.2, 20, 41),
    (157, 1, (52.7,), None, 61.5, 20, 70),
    (209, 2, (87.2, 34.0), 18.7, 107.3, 16, 85),
    (262, 2, (128.7, 90.8), 12.5, 104.2, 16, 62),
    (314, 2, (121.4, 120.6), 11.5, 91.7, 12, 88),
]


def main() -> None:
    w0 = 4500.0 * 2.0 * math.pi / 60.0
    print("Section 4.2.3: Tombo propeller at 4500 rpm, encoder speeds in 20 ms windows [rpm]")
    worst = 0.0
    for frac, seed in SEQUENCES.items():
        ours = window_speeds(w0, frac, windows_after=len(seed) - 1)
        errs = [(o - s) / s * 100.0 for o, s in zip(ours[1:], seed[1:], strict=True)]
        worst = max(worst, *(abs(e) for e in errs))
        print(f"  impact covers {frac * 100:3.0f} % of its window")
        print("    seed: " + " -> ".join(f"{s:5.0f}" for s in seed))
        print("    ours: " + " -> ".join(f"{o:5.0f}" for o in ours))
        print("    error: " + ", ".join(f"{e:+.1f} %" for e in errs))
    print(f"  worst error {worst:.1f} % (target 5 %)")
    print()
    print("Table 4.3: bench impacts (seed | ours)")
    print(f"  {'w0':>5} {'impacts':>9} {'time between [ms]':>18} {'peak force [N]':>18} {'shape recovery [ms]':>20}")
    results = [impact_experiment(float(row[0])) for row in TABLE_4_3]
    for (w, n, forces, between, shape, *_), r in zip(TABLE_4_3, results, strict=True):
        ours_between = (r.impact_times_s[1] - r.impact_times_s[0]) * 1e3 if len(r.impact_times_s) > 1 else None
        print(
            f"  {w:5d} {n:>4d} |{r.impacts:>3d} {between or 0:8.1f} |{ours_between or 0:6.1f}  "
            f"{max(forces):7.1f} |{r.peak_force_n:7.1f}  {shape:9.1f} |{r.shape_recovery_s * 1e3:7.1f}"
        )
    print()
    print(
        f"  minimum speed as the bench's {1.0 / BENCH_ENCODER_WINDOW_S:.0f} Hz encoder reads it (mean over the "
        "window's phase to the impact, and its range) [rad/s]"
    )
    print(f"  {'w0':>5} {'seed':>6} {'ours':>6} {'range':>13} {'error':>7} {'time to min [ms]':>18} {'hub min':>8}")
    worst = 0.0
    for (w, *_, t_min_ms, w_min), r in zip(TABLE_4_3, results, strict=True):
        e = r.encoder_min
        err = (e.mean_rad_s - w_min) / w_min * 100.0
        worst = max(worst, abs(err))
        print(
            f"  {w:5d} {w_min:6.0f} {e.mean_rad_s:6.1f} {e.low_rad_s:6.1f}-{e.high_rad_s:<6.1f} {err:+6.1f} % "
            f"{t_min_ms:8.0f} |{e.t_min_s * 1e3:6.1f} {r.min_w:8.1f}"
        )
    print(f"  worst error {worst:.1f} % (target 15 %)")
    shallower = [(r.encoder_min.mean_rad_s / r.min_w - 1.0) * 100.0 for r in results]
    hub_err = [(r.min_w / row[6] - 1.0) * 100.0 for row, r in zip(TABLE_4_3, results, strict=True)]
    worst_hub = max(range(len(results)), key=lambda i: abs(hub_err[i]))
    t_first_min = [r.t_min_s * 1e3 for r in results if r.impacts == 1]
    t_second_min = [r.t_min_s * 1e3 for r in results if r.impacts > 1]
    gaps = [(r.impact_times_s[1] - r.impact_times_s[0]) * 1e3 for r in results if len(r.impact_times_s) > 1]
    seed_gaps = [row[3] for row, r in zip(TABLE_4_3, results, strict=True) if len(r.impact_times_s) > 1]
    fewer = [str(i + 1) for i, (row, r) in enumerate(zip(TABLE_4_3, results, strict=True)) if r.impacts < row[1]]

    def span(v: Sequence[float | None], digits: int = 1) -> str:
        v = [x for x in v if x is not None]
        return f"{min(v):.{digits}f}-{max(v):.{digits}f}" if v else "-"

    print(
        "\n  Why the encoder's reading: the seed's Table 4.3 comes from the bench, whose encoder ran at 250 Hz\n"
        "  (section 4.1.2.3); its times to the minimum are all whole 4 ms windows. A dip shorter than a window\n"
        f"  reads shallower, by {span(shallower, 0)} % here ('hub min' is the model's instantaneous minimum: case\n"
        f"  {worst_hub + 1} is {hub_err[worst_hub]:+.0f} % off the seed's).\n"
        f"  Where it misses: with one impact the model's hub reaches its minimum {span(t_first_min)} ms after it\n"
        "  (the force pulse of eq. 4.8 couples straight to the hub through the mass matrix), where the bench\n"
        f"  shows it 12-20 ms after. With two impacts the opposite wing arrives {span(gaps)} ms after the first\n"
        f"  instead of the seed's {span(seed_gaps)} ms, and the minimum comes {span(t_second_min)} ms after the first"
        + (
            f";\n  fewer impacts than the seed's in case{'s' if len(fewer) > 1 else ''} {', '.join(fewer)}."
            if fewer
            else "."
        )
    )


if __name__ == "__main__":
    main()
