"""``kungfubot perf --optimize``: seconds of trajectory-optimisation solve per second of
motion, per window length (goal of issue 17: <= 10 s per second on this machine)."""

from __future__ import annotations

import time

from motion.io import load_motion
from motion.optimize import OptimizeConfig, optimize


def measure_optimize(
    motion_name: str = "front_kick", seconds: float = 2.0, windows=(0.4, 1.0, 2.0)
) -> list[dict]:
    """Optimise the first ``seconds`` of ``motion_name`` (50 Hz) once per window length.
    ``build`` is the first window's setup (casadi derivatives, IPOPT); ``solve`` the rest."""
    motion = load_motion(motion_name).resample(50.0)
    motion = motion.slice(0, min(motion.num_frames, int(round(seconds * 50)) + 1))
    rows = []
    for window in windows:
        config = OptimizeConfig(window=window, overlap=min(0.5, window / 4))
        start = time.perf_counter()
        _, _, report = optimize(motion, config)
        wall = time.perf_counter() - start
        rows.append({
            "window_s": window, "windows": len(report.windows), "wall_s": wall,
            "s_per_motion_s": wall / motion.duration, "iterations": sum(w.iterations for w in report.windows),
            "feasible": report.feasible, "distance_mm": report.distance_mm_mean,
        })  # fmt: skip
    return rows


def print_optimize(motion_name: str = "front_kick", seconds: float = 2.0) -> None:
    print(f"\ntrajectory optimisation of {motion_name}'s first {seconds:g} s (50 Hz), per window length")
    print(f"{'window':>7}{'windows':>9}{'wall s':>9}{'s / s':>8}{'iters':>7}{'feasible':>10}{'dist mm':>9}")
    for r in measure_optimize(motion_name, seconds):
        print(
            f"{r['window_s']:>7.1f}{r['windows']:>9d}{r['wall_s']:>9.1f}{r['s_per_motion_s']:>8.1f}"
            f"{r['iterations']:>7d}{r['feasible']!s:>10}{r['distance_mm']:>9.1f}"
        )
