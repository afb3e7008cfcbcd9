"""What the QP's tasks track, computed once per motion (Pinocchio convention)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from motion.format import RobotMotion
from robot.model import RobotModel
from wbc.tasks import relative_position_terms


@dataclass
class Reference:
    """Per reference frame: configuration and its derivatives, CoM terms, and the tracked
    frames' ``(pos (T,3), rot (T,3,3), vel (T,6), acc (T,6))`` in LOCAL_WORLD_ALIGNED."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    com_acc: np.ndarray
    frames: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    wrench: np.ndarray | None = None  # (T, feet, 6): the motion's planned contact wrench, if any

    def relative(self, frame: int, anchor: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position of ``frame`` in ``anchor``'s axes and its two derivatives, (T, 3) each."""
        f, a = self.frames[frame], self.frames[anchor]
        out = [
            relative_position_terms(a[1][t], f[0][t], a[0][t], f[2][t], a[2][t], f[3][t], a[3][t])
            for t in range(len(f[0]))
        ]
        r, r_dot, r_ddot = (np.array(part) for part in zip(*out, strict=True))
        return r, r_dot, r_ddot


def reference_from_motion(robot: RobotModel, motion: RobotMotion, frame_ids: list[int]) -> Reference:
    model, data = robot.model, robot.model.createData()
    n = motion.num_frames
    qs, vs, acc = robot.trajectory_derivatives(motion.root_pos, motion.root_quat, motion.dof_pos, motion.dt)
    com, com_vel, com_acc = (np.zeros((n, 3)) for _ in range(3))
    frames = {
        f: (np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((n, 6)), np.zeros((n, 6))) for f in frame_ids
    }
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for t in range(n):
        pin.forwardKinematics(model, data, qs[t], vs[t], acc[t])
        pin.updateFramePlacements(model, data)
        for f, (pos, rot, vel, fac) in frames.items():
            pos[t] = data.oMf[f].translation
            rot[t] = data.oMf[f].rotation
            vel[t] = pin.getFrameVelocity(model, data, f, lwa).vector
            fac[t] = pin.getFrameClassicalAcceleration(model, data, f, lwa).vector
        pin.centerOfMass(model, data, qs[t], vs[t], acc[t])
        com[t], com_vel[t], com_acc[t] = data.com[0], data.vcom[0], data.acom[0]
    wrench = None if motion.contact_wrench is None else motion.contact_wrench.copy()
    return Reference(qs, vs, acc, com, com_vel, com_acc, frames, wrench)
