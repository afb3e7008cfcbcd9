"""MuJoCo's inverse dynamics of a motion with given contact forces: what the actuators and
the unactuated root would have to supply (``mj_inverse``), the check of a physically
consistent reference (``motion.optimize``)."""

from __future__ import annotations

import mujoco
import numpy as np

from motion.format import RobotMotion
from robot.support import world_corners
from sim.world import World


def inverse_dynamics(
    motion: RobotMotion, forces: np.ndarray, corners: list[np.ndarray], world: World | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per interior frame (1 .. T-2), the root's six generalized forces (free joint: world
    force, then torque) and the 23 joint torques that realise the motion with the world-frame
    ``forces`` (T, feet, K, 3) acting at the feet's ``corners`` ((K, 3) each, in the foot
    body's frame). Velocities and accelerations are MuJoCo's central differences of the
    configurations; MuJoCo's own contacts and joint limits are off, so the forces given are
    the only ones."""
    world = world or World()
    model, data = world.model, world.data
    saved = model.opt.disableflags
    model.opt.disableflags = saved | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    try:
        n, dt = motion.num_frames, motion.dt
        qpos = np.zeros((n, model.nq))
        qpos[:, 0:3], qpos[:, 3:7] = motion.root_pos, motion.root_quat
        qpos[:, world.qpos_idx] = motion.dof_pos
        diff = np.zeros((n - 1, model.nv))
        for t in range(n - 1):
            mujoco.mj_differentiatePos(model, diff[t], dt, qpos[t], qpos[t + 1])
        feet = [model.body(b).id for b in world.config.feet_bodies]
        jacp = np.zeros((3, model.nv))
        root, joints = [], []
        for t in range(1, n - 1):
            data.qpos[:] = qpos[t]
            data.qvel[:] = 0.5 * (diff[t - 1] + diff[t])
            data.qacc[:] = (diff[t] - diff[t - 1]) / dt
            mujoco.mj_inverse(model, data)
            generalized = data.qfrc_inverse.copy()
            for i, body in enumerate(feet):
                points = world_corners(corners[i], data.xpos[body], data.xmat[body].reshape(3, 3))
                for c, point in enumerate(points):
                    mujoco.mj_jac(model, data, jacp, None, point, body)
                    generalized -= jacp.T @ forces[t, i, c]
            root.append(generalized[:6])
            joints.append(generalized[world.dof_idx])
        return np.array(root), np.array(joints)
    finally:
        model.opt.disableflags = saved
