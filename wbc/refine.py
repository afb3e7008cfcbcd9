"""``kungfubot motion refine MOTION --out OUT.npz``: a physics-consistent reference.

Tracks MOTION with the QP controller in the MuJoCo world and writes what the robot
actually did (at the control rate, with the measured foot contacts as its contact mask)
as a new RobotMotion, with a report of how far it deviates from the input. By
construction every frame of the result was performed by the simulated G1 under its
torque, friction and joint limits. If the robot fell, only the frames before the fall are
written and the file's ``meta`` says so.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from motion.format import MotionValidationError, RobotMotion
from motion.io import load_motion
from motion.metrics import tracking_metrics
from sim.rollout import rollout
from wbc.config import QPConfig, qp_config
from wbc.controller import QPController


def refine(motion: RobotMotion, config: QPConfig | None = None, source: str = "") -> tuple[RobotMotion, dict]:
    """``config`` defaults to the QP without the ZMP-preview CoM plan: its motion is
    smoother, and PD replays it closer than the original (README, Results)."""
    controller = QPController(config or qp_config(com_mpc=False))
    traj = rollout(controller, motion, progress=True)
    metrics = tracking_metrics(traj.achieved, traj.reference)
    report = {
        "source": source or motion.name,
        "fell": traj.fell,
        "elr": traj.elr,
        "frames": traj.achieved.num_frames,
        "reference_frames": traj.reference.num_frames,
        "metrics": metrics.as_dict(),
        "qp_stats": controller.stats,
    }
    # MuJoCo's joint limits are soft: a joint pressed on its stop sits a few mrad past it.
    cfg = controller.robot.config
    dof = np.clip(traj.achieved.dof_pos, cfg.dof_lower, cfg.dof_upper)
    report["joint_limit_clip_max_rad"] = float(np.abs(dof - traj.achieved.dof_pos).max())
    refined = RobotMotion(
        fps=traj.achieved.fps,
        root_pos=traj.achieved.root_pos,
        root_quat=traj.achieved.root_quat,
        dof_pos=dof,
        contact_mask=traj.achieved.contact_mask,
        name=f"{motion.name}_refined",
        meta={**motion.meta, "refined": report},
    )
    return refined, report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kungfubot motion refine", description=__doc__)
    parser.add_argument("motion", help="motion file or built-in name")
    parser.add_argument("--out", required=True, type=Path)
    from wbc.config import SolverConfig

    parser.add_argument(
        "--backend", default=SolverConfig().backend, help="QP backend (proxqp, daqp, osqp, ...)"
    )
    parser.add_argument(
        "--zmp-plan",
        action="store_true",
        help="track with the ZMP-preview CoM plan (the tracking default); without it (the refine "
        "default) the QP's CoM follows the reference projected into the support, a smoother "
        "motion that PD replays closer (README, Results)",
    )
    args = parser.parse_args(argv)
    try:
        motion = load_motion(args.motion)
    except (MotionValidationError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    config = qp_config(backend=args.backend, com_mpc=args.zmp_plan)
    refined, report = refine(motion, config, source=args.motion)
    refined.save(args.out)
    m = report["metrics"]
    print(f"refined {args.motion} -> {args.out}: {refined.num_frames} frames @ {refined.fps:g} fps")
    print(
        f"  deviation from the input: E_g_mpbpe {m['E_g_mpbpe_mm']:.1f} mm, E_mpbpe {m['E_mpbpe_mm']:.1f} mm, "
        f"E_mpjpe {m['E_mpjpe_mrad']:.1f} mrad, E_contact {m['E_contact']:.3f}"
    )
    print(f"  QP: {report['qp_stats']}")
    if report["fell"]:
        print(
            f"  warning: the robot fell after {report['elr']:.0%} of the clip; only the frames before the fall were written"
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
