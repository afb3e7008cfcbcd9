"""``python -m benchmarks.foot_lock``: what locking stance feet in the retargeting IK does.

For every built-in human clip, three pipeline variants: no lock, the hard lock on Eq. 2's
contact mask (permissive: a foot sliding at up to 1.3 m/s counts as standing), and the
default hard lock on the strict stance mask. Printed per variant: foot slide over the
frames Eq. 2 calls contact [mm/frame], frames whose ZMP leaves the support, and the QP's
ELR and E_mpbpe over ``--seeds`` seeds with 0.02 rad initial joint noise.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

VARIANTS = {
    "no lock": {"hard_foot_lock": False},
    "lock on Eq. 2 mask": {"hard_foot_lock": True, "lock_max_speed": 1e9, "lock_max_height": 1e9},
    "lock, strict (default)": {"hard_foot_lock": True},
}


def foot_slide_mm(motion) -> float:
    from robot.model import default_robot

    robot = default_robot()
    feet = robot.body_positions(motion.root_pos, motion.root_quat, motion.dof_pos, robot.config.feet_bodies)
    contact = motion.contact_mask >= 0.5
    both = contact[1:] & contact[:-1]
    step = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)
    return float(1000 * step[both].mean()) if both.any() else 0.0


def main(argv: list[str] | None = None) -> int:
    from benchmarks.track import track
    from motion.human_library import human_clips
    from motion.pipeline import PipelineConfig, process

    parser = argparse.ArgumentParser(prog="python -m benchmarks.foot_lock", description=__doc__)
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args(argv)
    print(f"{'clip':<27}{'variant':<24}{'slide':>7}{'ZMP out':>9}  {'ELR (QP)':<20}E_mpbpe (QP) [mm]")
    for human in human_clips().values():
        for label, options in VARIANTS.items():
            motion, report = process(human, PipelineConfig(skeleton="cmu", **options))
            result = track(motion, "qp", seeds=args.seeds, init_dof_noise=0.02)
            elr = [round(r["elr"], 2) for r in result["rollouts"]]
            error = [round(r["metrics"]["E_mpbpe_mm"], 1) for r in result["rollouts"]]
            outside = report["feasibility"]["zmp_outside_frames"]
            print(
                f"human_{human.name:<20}{label:<24}{foot_slide_mm(motion):7.2f}{outside:9d}  {elr!s:<20}{error}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
