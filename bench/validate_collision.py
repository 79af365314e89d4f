"""Chapter 4.1 validation: the Tombo propeller model beside the seed's numbers.

``python bench/validate_collision.py`` prints
1. the section 4.2.3 encoder sequences at 4500 rpm (20 ms windows) for impacts covering 10 %, 50 % and
   100 % of a window (target: within 5 %);
2. Table 4.3's five bench cases: minimum angular velocity (target: within 15 %), number of impacts,
   time between them, peak force, shape recovery time (target: the same trends).
"""

from __future__ import annotations

import math

from emulators.propeller import impact_experiment, window_speeds

SEQUENCES = {0.1: [4500, 4366, 1710, 1624], 0.5: [4500, 3487, 1357], 1.0: [4500, 1901, 1557]}
# Table 4.3: (w0 rad/s, impacts, peak forces N, time between ms, shape recovery ms, min rad/s)
TABLE_4_3 = [
    (105, 1, (42.6,), None, 29.2, 41),
    (157, 1, (52.7,), None, 61.5, 70),
    (209, 2, (87.2, 34.0), 18.7, 107.3, 85),
    (262, 2, (128.7, 90.8), 12.5, 104.2, 62),
    (314, 2, (121.4, 120.6), 11.5, 91.7, 88),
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
    print(
        f"  {'w0':>5} {'impacts':>9} {'time between [ms]':>18} {'peak force [N]':>22} "
        f"{'shape recovery [ms]':>20} {'min speed [rad/s]':>22}"
    )
    for w, n, forces, between, shape, w_min in TABLE_4_3:
        r = impact_experiment(float(w))
        ours_between = (r.impact_times_s[1] - r.impact_times_s[0]) * 1e3 if len(r.impact_times_s) > 1 else None
        err = (r.min_w - w_min) / w_min * 100.0
        print(
            f"  {w:5d} {n:>4d} |{r.impacts:>3d} {between or 0:8.1f} |{ours_between or 0:6.1f}  "
            f"{max(forces):9.1f} |{r.peak_force_n:8.1f}  {shape:8.1f} |{r.shape_recovery_s * 1e3:7.1f}  "
            f"{w_min:7.0f} |{r.min_w:5.0f} ({err:+.0f} %)"
        )
    print(
        "\n  Where it misses: the model's hub slows within ~3 ms of an impact (the force pulse of eq. 4.8 lasts\n"
        "  ~2 ms and couples straight to the hub through the mass matrix), where the bench shows the minimum\n"
        "  12-20 ms after it. So between the two impacts of cases 4-5 our hub has already slowed and the\n"
        "  opposite wing arrives 18-23 ms later instead of 11-13 ms, and case 3 sees only one impact; case 5's\n"
        "  minimum then comes out low. Peak forces rise with speed as in the table but by less (eq. 4.8's\n"
        "  amplitude grows linearly with v0; the bench's 87 N at 209 rad/s is above that line)."
    )


if __name__ == "__main__":
    main()
