"""``kungfubot perf --optimize``: seconds of trajectory-optimisation solve per second of
motion, per window length, with casadi's SX derivatives and with the dynamics' derivatives
compiled (``--compiled``), in one run (goal of issue 17: <= 10 s per second on this machine)."""

from __future__ import annotations

import time

from motion.io import load_motion
from motion.optimize import OptimizeConfig, optimize


def measure_optimize(
    motion_name: str = "front_kick",
    seconds: float = 2.0,
    windows=(0.4, 1.0, 2.0),
    forms: tuple[bool, ...] = (False, True),
) -> list[dict]:
    """Optimise the first ``seconds`` of ``motion_name`` (50 Hz) once per window length and
    form (``compiled`` False: casadi's SX derivatives; True: the dynamics' derivatives
    compiled, ``--compiled``, whose one-off gcc compile is done before the clock starts)."""
    motion = load_motion(motion_name).resample(50.0)
    motion = motion.slice(0, min(motion.num_frames, int(round(seconds * 50)) + 1))
    rows = []
    if True in forms:  # the compile is cached on disk: pay it outside the timed runs
        from motion.optimize_compiled import CompiledFrame
        from motion.optimize_nlp import WindowNLP
        from robot.model import default_robot

        CompiledFrame(WindowNLP(default_robot(), OptimizeConfig()).node)
    for window, compiled in ((w, c) for w in windows for c in forms):
        config = OptimizeConfig(window=window, overlap=min(0.5, window / 4), compiled=compiled)
        start = time.perf_counter()
        _, _, report = optimize(motion, config)
        wall = time.perf_counter() - start
        rows.append({
            "window_s": window, "compiled": compiled, "windows": len(report.windows), "wall_s": wall,
            "s_per_motion_s": wall / motion.duration, "iterations": sum(w.iterations for w in report.windows),
            "feasible": report.feasible, "distance_mm": report.distance_mm_mean,
        })  # fmt: skip
    return rows


def print_optimize(motion_name: str = "front_kick", seconds: float = 2.0) -> None:
    print(f"\ntrajectory optimisation of {motion_name}'s first {seconds:g} s (50 Hz), per window length")
    print(
        f"{'window':>7}{'form':>10}{'windows':>9}{'wall s':>9}{'s / s':>8}{'iters':>7}{'feasible':>10}"
        f"{'dist mm':>9}{'speed-up':>10}"
    )
    rows = measure_optimize(motion_name, seconds)
    for r in rows:
        own = next(o for o in rows if o["window_s"] == r["window_s"] and not o["compiled"])
        print(
            f"{r['window_s']:>7.1f}{'compiled' if r['compiled'] else 'SX':>10}{r['windows']:>9d}"
            f"{r['wall_s']:>9.1f}{r['s_per_motion_s']:>8.1f}{r['iterations']:>7d}{r['feasible']!s:>10}"
            f"{r['distance_mm']:>9.3f}{own['wall_s'] / r['wall_s']:>9.2f}x"
        )
