"""``python -m benchmarks.optimize_probe [--frames N] [--motion M]``: where one window of
``motion optimize`` spends its CPU, with the NLP expanded to casadi SX and as an MX map.

For each form: the solver's setup (process CPU seconds), the solve, IPOPT's iterations and
the Hessian / Jacobian evaluation times from casadi's own statistics. Process CPU time, so
other jobs on the machine do not change the figures much (docs/optimize.md).
"""

from __future__ import annotations

import argparse
import sys
import time

from motion import optimize as opt
from motion.contact import swing_clearance
from motion.io import load_motion
from robot.model import default_robot


def probe(motion: str, frames: int, expand: bool) -> dict:
    robot = default_robot()
    ref = load_motion(motion).resample(50.0).slice(0, frames)
    ref_q = opt.configurations(robot, ref)
    ref_bodies = robot.body_positions(ref.root_pos, ref.root_quat, ref.dof_pos)
    config = opt.OptimizeConfig(threads=1, expand=expand)
    stance, _ = opt.reference_schedule(robot, ref, config)
    problem = opt.WindowNLP(robot, config)
    t0 = time.process_time()
    solver, _ = problem.solver(frames)
    t1 = time.process_time()
    clearance = swing_clearance(stance, config.swing_clearance)
    _, _, info = opt._solve_window(problem, ref_q, ref_bodies, stance, None, ref_q, clearance)
    t2 = time.process_time()
    stats = solver.stats()
    return {
        "setup": t1 - t0,
        "solve": t2 - t1,
        "iterations": info["iterations"],
        "status": info["status"],
        "hessian": stats.get("t_proc_nlp_hess_l", 0.0),
        "jacobian": stats.get("t_proc_nlp_jac_g", 0.0),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.optimize_probe", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--motion", default="front_kick")
    parser.add_argument("--frames", type=int, default=60)
    args = parser.parse_args(argv)
    print("| form | setup (s CPU) | solve (s CPU) | Hessian | Jacobian | iterations | per iteration (s) |")
    print("|---|---|---|---|---|---|---|")
    for expand in (False, True):
        r = probe(args.motion, args.frames, expand)
        name = "SX, expanded" if expand else "MX map"
        print(
            f"| {name} | {r['setup']:.1f} | {r['solve']:.1f} | {r['hessian']:.1f} | {r['jacobian']:.1f} "
            f"| {r['iterations']} ({r['status']}) | {r['solve'] / max(r['iterations'], 1):.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
