"""``python -m benchmarks.optimize_probe [--frames N] [--motion M]``: where one window of
``motion optimize`` spends its CPU, with the NLP expanded to casadi SX, as an MX map, or
with the per-frame dynamics' derivatives compiled (``--compiled``; the setup then includes
gcc's compile unless cached).

For each form: the solver's setup (process CPU seconds), the solve, IPOPT's iterations and
the Hessian / Jacobian / other evaluation times and IPOPT's own share (the solve's
CPU less every evaluation), from casadi's statistics. Process CPU time, so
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


def probe(motion: str, frames: int, expand: bool, compiled: bool = False) -> dict:
    robot = default_robot()
    ref = load_motion(motion).resample(50.0).slice(0, frames)
    ref_q = opt.configurations(robot, ref)
    ref_bodies = robot.body_positions(ref.root_pos, ref.root_quat, ref.dof_pos)
    config = opt.OptimizeConfig(threads=1, expand=expand, compiled=compiled)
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
        "other": sum(stats.get(f"t_proc_nlp_{k}", 0.0) for k in ("f", "g", "grad_f", "grad")),
        "ipopt": (t2 - t1) - sum(v for k, v in stats.items() if k.startswith("t_proc_nlp_")),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.optimize_probe", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--motion", default="front_kick")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--form", choices=("both", "mx", "sx", "compiled", "sx-compiled"), default="both")
    args = parser.parse_args(argv)
    print(
        "| form | setup (s CPU) | solve (s CPU) | Hessian | Jacobian | other evaluations | IPOPT itself "
        "| iterations | per iteration (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    forms = {
        "both": ("mx", "sx"), "mx": ("mx",), "sx": ("sx",), "compiled": ("compiled",),
        "sx-compiled": ("sx", "compiled"),
    }[args.form]  # fmt: skip
    names = {"mx": "MX map", "sx": "SX, expanded", "compiled": "SX, dynamics compiled (--compiled)"}
    for form in forms:
        r = probe(args.motion, args.frames, expand=form != "mx", compiled=form == "compiled")
        name = names[form]
        print(
            f"| {name} | {r['setup']:.1f} | {r['solve']:.1f} | {r['hessian']:.1f} | {r['jacobian']:.1f} "
            f"| {r['other']:.1f} | {r['ipopt']:.1f} | {r['iterations']} ({r['status']}) | {r['solve'] / max(r['iterations'], 1):.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
