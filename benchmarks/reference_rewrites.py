"""``python -m benchmarks.reference_rewrites {lock,steps} SRC --out OUT``: two rewrites of a
retargeted clip tried against the QP's falls (README, "What else we tried"); grade the
result with ``python -m benchmarks.qp_probe OUT``. Neither helped, so neither is part of
the pipeline.

* ``lock``: the clip's IK re-solved on its own body points with each stance foot held
  exactly where it lands (``RetargetConfig.hard_foot_lock``), stance from the QP's own
  schedule; the contact mask is kept.
* ``steps --step FOOT:T0:T1:GOAL ...``: each foot planted, and moved only by the listed
  steps (50 Hz frames ``T0``-``T1``, towards the reference foot at frame ``GOAL``):
  minimum-jerk, with a clearance bump; the IK is re-solved with the feet held, and the
  contact mask is 0 while a foot swings.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from motion.format import RobotMotion
from motion.retarget import RetargetConfig, Retargeter

FOOT_POINTS = Retargeter.FOOT_TARGETS  # per foot: (ankle frame, toe point)


def _retargeter() -> Retargeter:
    return Retargeter(RetargetConfig(skeleton=None, scale=1.0, hard_foot_lock=True))


def qp_stance(motion: RobotMotion) -> np.ndarray:
    """The QP controller's stance schedule (T, 2) for ``motion`` (at its own rate)."""
    from sim.world import World
    from wbc.controller import QPController

    world, controller = World(), QPController()
    state = world.reset(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0], np.zeros(3), np.zeros(3))
    controller.reset(motion, state)
    return controller.schedule.stance.copy()


def lock_feet(motion: RobotMotion) -> RobotMotion:
    retargeter = _retargeter()
    result = retargeter.retarget(
        retargeter.robot_points(motion), motion.fps, name=f"{motion.name}_locked", stance=qp_stance(motion)
    )
    return dataclasses.replace(result.motion, contact_mask=motion.contact_mask)


def insert_steps(
    motion: RobotMotion, steps: list[tuple[int, int, int, int]], clearance: float = 0.05
) -> RobotMotion:
    retargeter = _retargeter()
    targets = retargeter.robot_points(motion)
    n = motion.num_frames
    stance, mask = np.ones((n, 2)), motion.contact_mask.copy()
    for foot in (0, 1):
        windows = sorted((t0, t1, goal) for f, t0, t1, goal in steps if f == foot)
        for name in FOOT_POINTS[foot]:
            reference, path = targets[name], np.empty_like(targets[name])
            planted, start = reference[0].copy(), 0
            for t0, t1, goal in windows:
                path[start:t0] = planted
                s = (np.arange(t0, t1) - t0 + 1) / (t1 - t0)
                blend = 10 * s**3 - 15 * s**4 + 6 * s**5
                path[t0:t1] = planted + blend[:, None] * (reference[goal] - planted)
                path[t0:t1, 2] += clearance * np.sin(np.pi * s)
                planted, start = reference[goal].copy(), t1
            path[start:] = planted
            targets[name] = path
        for t0, t1, _ in windows:
            stance[t0:t1, foot] = 0.0
            mask[t0:t1, foot] = 0.0
    result = retargeter.retarget(targets, motion.fps, name=f"{motion.name}_stepped", stance=stance)
    return dataclasses.replace(result.motion, contact_mask=mask)


def main(argv: list[str] | None = None) -> int:
    from motion.io import load_motion, save_motion

    parser = argparse.ArgumentParser(prog="python -m benchmarks.reference_rewrites", description=__doc__)
    parser.add_argument("rewrite", choices=("lock", "steps"))
    parser.add_argument("src")
    parser.add_argument("--out", required=True)
    parser.add_argument("--step", nargs="*", default=[], metavar="FOOT:T0:T1:GOAL")
    parser.add_argument("--fps", type=float, default=50.0, help="resample the clip to this rate first")
    args = parser.parse_args(argv)
    motion = load_motion(args.src).resample(args.fps)
    if args.rewrite == "lock":
        out = lock_feet(motion)
    else:
        steps = [tuple(int(v) for v in item.split(":")) for item in args.step]
        if not steps or any(len(s) != 4 or s[0] not in (0, 1) for s in steps):
            parser.error("steps needs --step FOOT:T0:T1:GOAL with FOOT 0 (left) or 1 (right)")
        out = insert_steps(motion, steps)
    save_motion(out, args.out)
    print(f"wrote {args.out}: {out.num_frames} frames @ {out.fps:g} fps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
