"""Collision campaigns: a grid of trials on worker processes or a Dask cluster, resumable, summarised."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from groundstation.lab.bench.campaign import DaskExecutor, LocalExecutor, grid, read_trials, run_campaign
from groundstation.lab.bench.chapter3 import CENSOR_AT_S
from groundstation.lab.bench.report import Summary, summarize, write_report


def test_summary_statistics() -> None:
    s = Summary.of([1.0, 2.0, 3.0, 4.0])
    assert (s.n, s.mean, s.median, s.q1, s.q3) == (4, 2.5, 2.5, 1.75, 3.25)
    assert s.std == pytest.approx(1.2910, abs=1e-4)
    assert s.ci95 == pytest.approx((2.5 - 3.1824 * 1.2910 / 2, 2.5 + 3.1824 * 1.2910 / 2), abs=1e-3)  # t(0.975, 3)


def test_grid_names_what_it_does_not_know() -> None:
    assert len(grid(["tombo-on", "rigid-on"], ["foam"], 3)) == 6
    with pytest.raises(ValueError, match="unknown obstacle 'glass'"):
        grid(["tombo-on"], ["glass"], 1)
    with pytest.raises(ValueError, match="unknown configuration"):
        grid(["wooden-on"], ["foam"], 1)


def test_campaign_on_two_processes_resumes_and_reports(tmp_path: Path) -> None:
    specs = grid(["tombo-on", "rigid-on"], ["foam"], 2)
    first = run_campaign(specs[:3], tmp_path, LocalExecutor(2), progress=False)
    assert (first.ran, first.skipped) == (3, 0)
    second = run_campaign(specs, tmp_path, LocalExecutor(2), progress=False)  # an interrupted campaign, resumed
    assert (second.ran, second.skipped) == (1, 3)
    rows = read_trials(tmp_path / "trials.csv")
    assert sorted((r["config"], r["seed"]) for r in rows) == [
        ("rigid-on", 0),
        ("rigid-on", 1),
        ("tombo-on", 0),
        ("tombo-on", 1),
    ]
    assert all(r["onset_s"] is not None and r["max_deviation_m"] > 0 for r in rows)  # every trial met the bar
    report = write_report(tmp_path, rows, command="test")
    summary = json.loads((tmp_path / "summary.json").read_text())
    mine = [r["max_deviation_m"] for r in rows if r["config"] == "tombo-on"]
    assert summary["foam"]["configs"]["tombo-on"]["max_deviation_m"]["mean"] == pytest.approx(sum(mine) / 2)
    assert summary["foam"]["configs"]["tombo-on"]["seed"] == {"recovery_s": 1.57, "max_deviation_m": 0.133}
    text = report.read_text()
    assert "| tombo-on | 2 | 0 | 0 | 0 | 1.57 |" in text and "ordering" in text
    assert (tmp_path / "boxplot_foam.png").stat().st_size > 10_000


def test_dask_local_cluster_gives_the_same_trials_as_local_processes(tmp_path: Path) -> None:
    specs = grid(["tombo-on"], ["carbon"], 2)
    local = run_campaign(specs, tmp_path / "local", LocalExecutor(1), progress=False).rows
    dask = run_campaign(specs, tmp_path / "dask", DaskExecutor(workers=2), progress=False).rows

    def key(rows):  # type: ignore[no-untyped-def]
        return sorted((r["seed"], r["onset_s"], r["recovery_s"], r["max_deviation_m"]) for r in rows)

    assert key(local) == key(dask)  # the trials are deterministic per seed, wherever they run


def test_bench_collision_and_report_commands(tombo_gs: list[str], tmp_path: Path) -> None:
    out = tmp_path / "camp"
    run = subprocess.run(
        [*tombo_gs, "bench", "collision", "--trials", "1", "--obstacles", "foam", "--configs", "tombo-on",
         "--out", str(out), "--quiet"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    assert "ran 1 trials" in run.stdout and (out / "report.md").exists()
    (out / "report.md").unlink()
    again = subprocess.run([*tombo_gs, "bench", "report", str(out)], capture_output=True, text=True, timeout=60)
    assert again.returncode == 0 and (out / "report.md").exists()
    missing = subprocess.run(
        [*tombo_gs, "bench", "report", str(tmp_path / "nothing")], capture_output=True, text=True, timeout=60
    )
    assert missing.returncode == 2 and "no trials" in missing.stderr


SEED_ORDER = (("tombo-on", 1.0, 0.1), ("rigid-on", 2.0, 0.2), ("rigid-off", 3.0, 0.3), ("tombo-off", 4.0, 0.4))


def seed_ordered_rows() -> list[dict[str, object]]:
    """Three foam trials per configuration, recovering in the seed's order."""
    return [
        {"material": "foam", "config": c, "seed": k, "onset_s": 1.0, "imu_onset_s": 1.0, "recovery_s": rec + 0.01 * k,
         "max_deviation_m": dev, "crashed": False, "wall_s": 0.1}
        for c, rec, dev in SEED_ORDER
        for k in range(3)
    ]  # fmt: skip


def test_summarize_marks_an_ordering_that_differs_from_the_seed() -> None:
    rows = seed_ordered_rows()
    assert summarize(rows)["foam"]["order"]["recovery_s"]["same"]
    rows[0]["recovery_s"] = rows[1]["recovery_s"] = rows[2]["recovery_s"] = 9.0
    assert not summarize(rows)["foam"]["order"]["recovery_s"]["same"]


def test_trials_that_never_recovered_are_censored_not_dropped() -> None:
    """tombo-on recovers fastest of those that recover, but two of its three trials never do: dropped, they
    would leave it first; censored at the record, it is last, and the report says the seed's order fails."""
    rows = seed_ordered_rows()
    rows[1]["recovery_s"] = rows[2]["recovery_s"] = None
    c = summarize(rows)["foam"]["configs"]["tombo-on"]
    assert c["not_recovered"] == 2 and c["recovery_s"]["mean"] == pytest.approx(1.0)
    k = c["recovery_censored"]
    assert k["censored"] == 2 and k["restricted_mean"] == pytest.approx((1.0 + 2 * CENSOR_AT_S) / 3)
    assert k["median"] is None  # two of three still out when the records end
    assert not summarize(rows)["foam"]["order"]["recovery_s"]["same"]


def test_detector_evaluation_scores_both_detectors_on_the_same_flights(tombo_gs: list[str]) -> None:
    """Two flights of each kind, both rates, the three rows: the figures are there, ours raises fewer false
    alarms than Algorithm 4.1 in the collision-free hard flying, each rate comes with its Poisson interval."""
    out = subprocess.run(
        [*tombo_gs, "bench", "detector", "--flights", "2", "--json"], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    rows = {(r["detector"], r["rate_hz"]): r for r in json.loads(out.stdout.strip().splitlines()[-1])}
    assert set(rows) == {(d, r) for d in ("seed", "ours", "ours-noap") for r in (50, 1000)}
    assert rows[("ours", 50)]["fp_per_hour"] <= rows[("seed", 50)]["fp_per_hour"]
    for rate in (50, 1000):  # the commands only ever take false alarms away here
        assert rows[("ours", rate)]["false_positives"] <= rows[("ours-noap", rate)]["false_positives"]
        lo, hi = rows[("ours", rate)]["fp_per_hour_95"]
        assert lo <= rows[("ours", rate)]["fp_per_hour"] <= hi and hi > 0.0
    assert rows[("ours", 50)]["f1"] >= rows[("seed", 50)]["f1"]
    assert rows[("ours", 1000)]["latency_p50_ms"] < rows[("seed", 1000)]["latency_p50_ms"]
    assert "latency p50" in out.stdout


def test_recovery_needs_the_altitude_error_back_in_its_band_and_staying_there() -> None:
    from groundstation.lab.bench.chapter3 import RECOVERY_DWELL_S, recovery_time

    t = np.arange(0.0, 12.0, 0.0025)
    onset = 1.0
    # a drop of 0.1 m that rings back with a 1.3 1/s decay (the L1-off z loop's): 0.1 e^(-1.3 s) cos(3.4 s)
    s = np.clip(t - onset, 0.0, None)
    z = 0.05 + np.where(t >= onset, 0.1 * np.exp(-1.3 * s) * np.cos(3.4 * s), 0.0)
    rec, end = recovery_time(t, z, onset, 0.05, 0.02)
    assert rec is not None and end == pytest.approx(onset + rec)
    # the envelope crosses 0.02 m at ln(5)/1.3 = 1.24 s; a zero crossing of the ringing comes far earlier
    # and must not count: the error leaves the band again within the dwell.
    assert 1.0 < rec < 1.24 + 0.1
    assert np.all(np.abs(z[(t >= end) & (t < end + RECOVERY_DWELL_S)] - 0.05) <= 0.02)
    assert recovery_time(t, np.full_like(t, 0.05), onset, 0.05, 0.02) == (0.0, onset)  # never left the band
    stuck = np.where(t >= onset, 0.2, 0.05)  # a lasting offset: not recovered before the record ends
    assert recovery_time(t, stuck, onset, 0.05, 0.02) == (None, None)


def test_slow_noise_has_the_sigma_and_correlation_time_it_was_given() -> None:
    from emulators.physics.vehicle import SlowNoise

    noise = SlowNoise(2, sigma=0.3, tau_s=0.5, seed=4)
    x = np.array([list(noise.step(0.01)) for _ in range(60_000)])  # 600 s, 1200 correlation times
    assert x.std(axis=0) == pytest.approx([0.3, 0.3], rel=0.1)
    lag = 50  # 0.5 s = tau: correlation e^-1
    r = [np.corrcoef(x[:-lag, k], x[lag:, k])[0, 1] for k in range(2)]
    assert r == pytest.approx([np.exp(-1.0)] * 2, abs=0.06)
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < 0.1  # independent processes
    again = SlowNoise(2, sigma=0.3, tau_s=0.5, seed=4)
    assert [list(again.step(0.01)) for _ in range(3)] == x[:3].tolist()  # seeded: trials repeat


def test_arena_air_and_tombo_wander_are_off_unless_asked_for() -> None:
    from emulators.physics.params import VehicleConfig
    from emulators.physics.vehicle import Vehicle
    from groundstation.lab.bench.chapter3 import vehicle_for

    plain = Vehicle(VehicleConfig())
    assert plain._air is None and plain._k_f_wander is None
    arena = Vehicle(vehicle_for("tombo-off", seed=3))
    assert arena._air is not None and arena._k_f_wander is not None
    assert Vehicle(vehicle_for("rigid-off", seed=3))._k_f_wander is None  # rigid blades are uniform


def test_box_plots_leave_out_trials_that_missed_the_bar_or_crashed() -> None:
    from groundstation.lab.bench.report import plot_samples

    def row(seed: int, onset: float | None, dev: float, crashed: bool = False) -> dict[str, object]:
        return {"material": "foam", "config": "tombo-off", "seed": seed, "onset_s": onset, "recovery_s": None,
                "max_deviation_m": dev, "crashed": crashed}  # fmt: skip

    rows = [row(0, 1.3, 0.2), row(1, None, 0.0), row(2, 1.4, 0.9, crashed=True), row(3, 1.2, 0.25)]
    assert plot_samples(rows, "foam", "tombo-off", "max_deviation_m") == [0.2, 0.25]
    assert plot_samples(rows, "foam", "tombo-off", "recovery_s") == []


def test_detector_evaluation_by_variant_prints_a_row_per_variant_and_detector(tombo_gs: list[str]) -> None:
    """Named vehicle variants, one table: the variant's name first, the same header and rows; a radio link
    is a link the commands are late on, and the refused combinations say what to give."""
    out = subprocess.run(
        [*tombo_gs, "bench", "detector", "--variants", "default,radio", "--flights", "1", "--clean-flights", "0",
         "--quiet", "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    rows = json.loads(out.stdout.strip().splitlines()[-1])
    assert {(r["variant"], r["detector"], r["rate_hz"]) for r in rows} == {
        (v, d, r) for v in ("default", "radio") for d in ("seed", "ours", "ours-noap") for r in (50, 1000)
    }
    assert "radio: commands at 50 Hz, 35 +- 10 ms late" in out.stdout
    assert re.search(r"^variant\s+detector\s+rate\s+recall", out.stdout, re.M)
    assert re.search(r"^radio\s+ours-noap\s+1000", out.stdout, re.M)
    # Without the commands the detector never sees the link: the speeds-only rows match across variants.
    noap = {r["variant"]: r for r in rows if r["detector"] == "ours-noap" and r["rate_hz"] == 1000}
    assert noap["default"]["recall"] == noap["radio"]["recall"]
    bad = subprocess.run(
        [*tombo_gs, "bench", "detector", "--variants", "radio", "--esc", "pwm"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "give it alone" in bad.stderr
    unknown = subprocess.run([*tombo_gs, "bench", "detector", "--variants", "warp"], capture_output=True, text=True)
    assert unknown.returncode == 2 and "known: all, default, radio" in unknown.stderr
