"""``python -m benchmarks.residual_base CKPT MOTION [--seeds N] [--backends B ...]``.

A residual policy trains over the env's QP (daqp backend); ``residual:CKPT`` rebuilds the
base it recorded. This runs the same checkpoint over that base with each QP backend in
turn and prints ELR and E_mpbpe per seed (initial joint noise 0.02 rad), to show how much the base's solver changes the result.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    from motion.io import load_motion
    from motion.metrics import tracking_metrics
    from rl.policy import PolicyController
    from sim.rollout import rollout
    from wbc.config import qp_config
    from wbc.controller import QPController

    parser = argparse.ArgumentParser(prog="python -m benchmarks.residual_base", description=__doc__)
    parser.add_argument("checkpoint")
    parser.add_argument("motion")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--backends", nargs="+", default=["proxqp", "daqp"])
    args = parser.parse_args(argv)
    motion = load_motion(args.motion)
    controller = PolicyController(args.checkpoint)
    if controller.qp is None:
        raise SystemExit(f"{args.checkpoint} is not a residual policy")
    base = controller.qp.config
    for backend in args.backends:
        rows = []
        for seed in range(args.seeds):
            controller.qp = QPController(qp_config(base, backend=backend))
            traj = rollout(controller, motion, seed=seed, init_dof_noise=0.02)
            error = tracking_metrics(traj.achieved, traj.reference).as_dict()["E_mpbpe_mm"]
            rows.append(f"ELR {traj.elr:.3f} E_mpbpe {error:.2f} mm")
        print(f"{backend:>8}: " + " | ".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
