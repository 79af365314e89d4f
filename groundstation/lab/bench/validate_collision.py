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

from emulators.physics.params import BENCH_ENCODER_WINDOW_S
from emulators.physics.propeller import impact_experiment, window_speeds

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
    print(
        "\n  Why the encoder's reading: the seed's Table 4.3 comes from the bench, whose encoder ran at 250 Hz\n"
        "  (section 4.1.2.3); its times to the minimum are all whole 4 ms windows. A dip shorter than a window\n"
        "  reads shallower, by 3-10 % here ('hub min' is the model's instantaneous minimum: case 5 is 21 % low).\n"
        "  Where it misses: the model's hub slows within ~3 ms of an impact (the force pulse of eq. 4.8 lasts\n"
        "  ~2 ms and couples straight to the hub through the mass matrix), where the bench shows the minimum\n"
        "  12-20 ms after it. So between the two impacts of cases 4-5 our hub has already slowed and the\n"
        "  opposite wing arrives 18-23 ms later instead of 11-13 ms, and case 3 sees only one impact; the\n"
        "  minimum comes after the second impact (25-30 ms) in cases 4-5, and case 5's comes out furthest low.\n"
        "  Peak forces rise with speed as in the table but by less (eq. 4.8's amplitude grows linearly with v0;\n"
        "  the bench's 87 N at 209 rad/s is above that line)."
    )


if __name__ == "__main__":
    main()
