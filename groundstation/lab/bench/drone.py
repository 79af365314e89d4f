"""Emulated-drone benchmarks: headless speed, the chapter-3 L1 table (Table 3.5), step responses.

``tombo-gs bench drone`` prints emulated seconds per wall second for a 60 s flight;
``tombo-gs bench l1`` prints Table 3.5 beside our RMSEs; ``tombo-gs bench step --png FILE``
plots step responses.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from emulators.physics.control import Reference
from emulators.physics.flight import Flight, Setpoint, circle_reference, lemniscate_reference
from emulators.physics.params import VehicleConfig, arena_noise, uncertain_tombo
from groundstation.config import Config
from groundstation.core.errors import ConfigError

#: Table 3.5: tracking RMSE [m] of the Tombo quadrotor, L1 off / on, collision-free.
SEED_TABLE_3_5: dict[str, dict[str, tuple[float, float]]] = {
    "circle 1 m/s": {"x": (0.14, 0.07), "y": (0.10, 0.06), "z": (0.14, 0.01)},
    "circle 1.5 m/s": {"x": (0.15, 0.13), "y": (0.14, 0.12), "z": (0.12, 0.02)},
    "lemniscate 1 m/s": {"x": (0.13, 0.08), "y": (0.14, 0.11), "z": (0.11, 0.02)},
    "lemniscate 1.5 m/s": {"x": (0.10, 0.06), "y": (0.11, 0.06), "z": (0.10, 0.01)},
}

TRAJECTORIES: dict[str, Callable[[float], Reference]] = {
    "circle 1 m/s": lambda t: circle_reference(t, 1.0, 1.0, 1.0),
    "circle 1.5 m/s": lambda t: circle_reference(t, 1.0, 1.5, 1.0),
    "lemniscate 1 m/s": lambda t: lemniscate_reference(t, 1.5, 1.0, 1.0),
    "lemniscate 1.5 m/s": lambda t: lemniscate_reference(t, 1.5, 1.5, 1.0),
}


def tracking_rmse(config: VehicleConfig, trajectory: Callable[[float], Reference], seconds: float = 20.0) -> np.ndarray:
    """Fly to the start, then track for ``seconds``; RMSE per axis after a 4 s settling period."""
    f = Flight(config)
    f.arm()
    f.setpoint = Setpoint(p=trajectory(0.0).p)
    f.run(6.0)
    err = []
    n = round(seconds / f.ts)
    for k in range(n):
        ref = trajectory(k * f.ts)
        f.setpoint = Setpoint(reference=ref)
        f.step()
        if k * f.ts > 4.0:
            err.append(f.state.p - ref.p)
    return np.sqrt(np.mean(np.array(err) ** 2, axis=0))


def table_3_5_vehicle(l1: bool, seed: int = 0) -> VehicleConfig:
    """Table 3.5's vehicle: Tombo propellers with the chapter-3 uncertainties, in the chapter-3 arena's air
    (the seed flew Table 3.5 and the bar experiments in the same room)."""
    return VehicleConfig(**{**uncertain_tombo(l1).__dict__, **arena_noise("tombo", seed)})


def l1_table() -> str:
    lines = [
        "Tracking RMSE [m], Tombo propellers under the chapter-3 uncertainties (uncertain_tombo) in the arena's "
        "air, L1 off / on",
        f"{'trajectory':<20} {'axis':<5} {'seed off':>9} {'seed on':>8} {'ours off':>9} {'ours on':>8} {'z ratio':>8}",
    ]
    for name, traj in TRAJECTORIES.items():
        off = tracking_rmse(table_3_5_vehicle(False), traj)
        on = tracking_rmse(table_3_5_vehicle(True), traj)
        for i, axis in enumerate("xyz"):
            s_off, s_on = SEED_TABLE_3_5[name][axis]
            ratio = f"{off[2] / on[2]:8.1f}" if axis == "z" else ""
            lines.append(f"{name:<20} {axis:<5} {s_off:9.2f} {s_on:8.2f} {off[i]:9.3f} {on[i]:8.3f} {ratio}")
    return "\n".join(lines)


@dataclass
class SpeedResult:
    emulated_s: float
    wall_s: float
    note: str = ""

    @property
    def factor(self) -> float:
        return self.emulated_s / self.wall_s

    def render(self) -> str:
        return (
            f"drone bench: {self.emulated_s:.0f} s flight (takeoff, square, circle, land), headless lock-step, "
            f"400 Hz physics + controller\n  {self.wall_s:.2f} s wall -> {self.factor:.0f} emulated s per wall s"
            + (f"  ({self.note})" if self.note else "")
        )


def warm_up() -> float:
    """Load (or, on a machine's first run, compile) the emulator's compiled kernels outside the timing:
    a process pays it once, and it is not what a flight costs per second. Returns the seconds it took."""
    from emulators.physics.warmup import compile_all

    return compile_all()


def speed_bench(duration_s: float = 60.0, config: VehicleConfig | None = None) -> SpeedResult:
    warm_up()
    f = Flight(config or VehicleConfig())
    f.arm()
    t0 = time.perf_counter()
    phase = duration_s / 4.0
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.5]))
    f.run(phase)
    for corner in ((2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)):
        f.setpoint = Setpoint(p=np.array([corner[0], corner[1], -1.5]))
        f.run(phase / 4.0)
    n = round(phase / f.ts)
    for k in range(n):
        f.setpoint = Setpoint(reference=circle_reference(k * f.ts, 1.0, 1.0, 1.5))
        f.step()
    f.setpoint = Setpoint(p=np.array([np.nan, np.nan, np.nan]), v=np.array([0.0, 0.0, 0.7]))
    f.run(phase)
    return SpeedResult(emulated_s=f.t_s, wall_s=time.perf_counter() - t0)


@contextlib.contextmanager
def revision_tree(rev: str) -> Iterator[Path]:
    """Git revision ``rev`` of this checkout, exported to a temporary directory for as long as it is used."""
    root = Path(__file__).resolve().parents[3]
    with tempfile.TemporaryDirectory(prefix="tombo-bench-") as tmp:
        try:
            archive = subprocess.run(["git", "-C", str(root), "archive", rev], capture_output=True, check=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, "stderr", b"") or str(exc).encode()
            raise RuntimeError(f"cannot export revision {rev!r} of {root}: {detail.decode().strip()}") from None
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        yield Path(tmp)


def factor_in_tree(tree: Path, collisions: bool, duration_s: float = 60.0) -> float:
    """The speed bench of the code in ``tree`` (another revision), in a child process on this interpreter."""
    call = "collision_speed_bench()" if collisions else f"speed_bench({duration_s!r})"
    code = f"from groundstation.lab.bench.drone import *; r = {call}; print(r.emulated_s / r.wall_s)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(f"the bench in {tree} failed: {out.stderr.strip()[-400:]}")
    return float(out.stdout.strip().splitlines()[-1])


def compare_with_revision(rev: str, collisions: bool, duration_s: float = 60.0, rounds: int = 3) -> str:
    """Today's figure and ``rev``'s, alternating ``rounds`` times so that a shared machine's load falls on
    both alike; medians, and their ratio."""
    now, then = [], []
    with revision_tree(rev) as tree:
        for _ in range(rounds):
            r = collision_speed_bench() if collisions else speed_bench(duration_s)
            now.append(r.factor)
            then.append(factor_in_tree(tree, collisions, duration_s))
    a, b = float(np.median(now)), float(np.median(then))
    return (
        f"  against {rev}, {rounds} alternating runs each: now {a:.0f} (runs {', '.join(f'{x:.0f}' for x in now)}), "
        f"at {rev} {b:.0f} (runs {', '.join(f'{x:.0f}' for x in then)}) emulated s per wall s: {a / b:.1f}x"
    )


def step_responses(png: str) -> str:
    """Steps of 1 m in x, y, z from a hover, L1 on, Tombo; saves a plot and returns a summary line each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    summary = []
    for i, axis in enumerate("xyz"):
        f = Flight(VehicleConfig(), log=True)
        f.arm()
        f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.5]))
        f.run(5.0)
        start = f.t_s
        target = np.array([0.0, 0.0, -1.5])
        target[i] += 1.0 if axis != "z" else -1.0
        f.setpoint = Setpoint(p=target)
        f.run(6.0)
        assert f.log is not None  # a Flight logs unless told not to
        t, p, p_ref = f.log.arrays()
        m = t >= start - 0.5
        sign = 1.0 if axis != "z" else -1.0
        y = sign * (p[m, i] - p[m, i][0])
        y_ref = sign * (p_ref[m, i] - p_ref[m, i][0])
        tt = t[m] - start
        axes[i].plot(tt, y, label=f"{axis} (vehicle)")
        axes[i].plot(tt, y_ref, "--", label="reference (smoothed setpoint)")
        axes[i].axhline(1.0, color="grey", lw=0.5)
        axes[i].set_ylabel(f"{'up' if axis == 'z' else axis} [m]")
        axes[i].legend(loc="lower right")
        after = tt >= 0
        rise = tt[after][np.argmax(y[after] >= 0.9)]
        overshoot = max(0.0, float(y.max()) - 1.0) * 100
        settle_idx = np.where(np.abs(y[after] - 1.0) > 0.02)[0]
        settle = tt[after][settle_idx[-1]] if settle_idx.size else 0.0
        summary.append(f"{axis}: 90 % rise {rise:.2f} s, overshoot {overshoot:.1f} %, 2 cm settling {settle:.2f} s")
    axes[-1].set_xlabel("time after the setpoint step [s]")
    fig.suptitle("Emulated Tombo quadrotor: 1 m position steps (geometric + L1, Table 3.4 K_p)")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return "\n".join(summary)


def collision_speed_bench() -> SpeedResult:
    """Issue target: a 10 s flight with two collisions, four chapter-4.1 rotors, headless."""
    from emulators.physics.world import Bar, World

    world = World(
        bars=[
            Bar(pivot=np.array([0.6, -0.17, -2.2]), material="foam", mass_kg=0.15),
            Bar(pivot=np.array([1.8, 0.17, -2.2]), material="foam", mass_kg=0.15),
        ]
    )
    warm_up()
    f = Flight(VehicleConfig(rotor_model="bldc"), world=world)
    f.arm()
    t0 = time.perf_counter()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(3.0)
    f.setpoint = Setpoint(p=np.array([2.4, 0.0, -1.0]))
    f.run(7.0)
    result = SpeedResult(emulated_s=f.t_s, wall_s=time.perf_counter() - t0)
    result.note = f"rotor impacts {[p.impacts for p in f.vehicle.props]}"
    return result


# --- tombo-gs bench drone -----------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=60.0, help="emulated seconds (default 60)")
    p.add_argument("--collisions", action="store_true", help="a 10 s flight through two bars with BLDC rotors")
    p.add_argument(
        "--against",
        metavar="REV",
        help="also run the same bench on git revision REV of this checkout (before a change), in one run",
    )


def main(args: argparse.Namespace, cfg: Config) -> int:
    r = collision_speed_bench() if args.collisions else speed_bench(args.duration)
    text = r.render()
    if args.collisions:
        text = text.replace("(takeoff, square, circle, land)", "with two bar collisions, chapter-4.1 rotors")
    print(text)
    if args.against:
        try:
            print(compare_with_revision(args.against, args.collisions, args.duration))
        except RuntimeError as exc:
            raise ConfigError(f"--against: {exc}") from None
    return 0
