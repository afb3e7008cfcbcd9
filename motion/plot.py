"""``kungfubot motion plot FILE --out FILE.png``: joint curves, contacts, CoM / ZMP track."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from motion.feasibility import check_feasibility
from motion.format import RobotMotion
from robot.model import default_robot

GROUPS = (("legs", slice(0, 12)), ("waist", slice(12, 15)), ("arms", slice(15, None)))


def plot_motion(motion: RobotMotion, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robot = default_robot()
    names = robot.config.joint_names
    t = np.arange(motion.num_frames) / motion.fps
    feasibility = check_feasibility(motion)
    com = np.array(
        [
            pin.centerOfMass(
                robot.model,
                robot.data,
                robot.configuration(motion.root_pos[k], motion.root_quat[k], motion.dof_pos[k]),
            )
            for k in range(motion.num_frames)
        ]
    )
    fig, axes = plt.subplots(3, 2, figsize=(15, 10))
    for ax, (label, cols) in zip(axes[:, 0], GROUPS, strict=True):
        for j in range(cols.start, cols.stop):
            ax.plot(t, motion.dof_pos[:, j], lw=1, label=names[j].removesuffix("_joint"))
        ax.set_ylabel(f"{label} [rad]")
        ax.legend(fontsize=6, ncol=3)
    axes[2, 0].set_xlabel("time [s]")
    ax = axes[0, 1]
    ax.fill_between(t, 0, motion.contact_mask[:, 0], step="mid", alpha=0.5, label="left contact")
    ax.fill_between(t, 0, -motion.contact_mask[:, 1], step="mid", alpha=0.5, label="right contact (down)")
    ax.set_ylabel("contact mask")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    ax.plot(t, motion.root_pos[:, 2], label="pelvis z")
    ax.plot(t, com[:, 2], label="CoM z")
    ax.set_ylabel("height [m]")
    ax.legend(fontsize=8)
    ax = axes[2, 1]
    ax.plot(com[:, 0], com[:, 1], label="CoM xy")
    ax.plot(feasibility.zmp[:, 0], feasibility.zmp[:, 1], ".", ms=2, label="ZMP (stance frames)")
    feet = robot.body_positions(motion.root_pos, motion.root_quat, motion.dof_pos, robot.config.feet_bodies)
    for k, side in enumerate(("left", "right")):
        stance = motion.contact_mask[:, k] >= 0.5
        ax.plot(feet[stance, k, 0], feet[stance, k, 1], "s", ms=3, alpha=0.4, label=f"{side} ankle (stance)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7)
    summary = feasibility.summary()
    fig.suptitle(
        f"{motion.name}: {motion.num_frames} frames @ {motion.fps:g} fps; feasibility: {summary['flagged_frames']} frames flagged, "
        f"peak torque {summary['torque_ratio_max']:.2f}x limit"
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
