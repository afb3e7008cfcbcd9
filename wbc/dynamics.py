"""Pinocchio terms of one control step, computed once and shared by all tasks/constraints.

Velocities follow Pinocchio's free-flyer convention (base linear and angular velocity in
the pelvis frame); frame quantities are expressed LOCAL_WORLD_ALIGNED (origin at the
frame, axes of the world). ``drift`` is the frame's classical acceleration at zero joint
acceleration, i.e. the ``Jdot v`` term of ``a = J qdd + Jdot v``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from motion.robot import RobotModel
from sim.command import State

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def state_to_pinocchio(robot: RobotModel, state: State) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo-convention state -> Pinocchio (q, v)."""
    q = robot.configuration(state.root_pos, state.root_quat, state.dof_pos)
    rot = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
    v = np.zeros(robot.model.nv)
    v[:3] = rot.T @ state.root_lin_vel
    v[3:6] = state.root_ang_vel_local
    v[robot.idx_v] = state.dof_vel
    return q, v


class DynamicsState:
    """Mass matrix, nonlinear effects, frame Jacobians and drifts at (q, v)."""

    def __init__(self, robot: RobotModel, with_centroidal: bool = False):
        self.robot = robot
        self.with_centroidal = with_centroidal
        self.model = robot.model
        self.data = robot.model.createData()
        self._zero = np.zeros(robot.model.nv)
        self.mass = pin.computeTotalMass(robot.model)
        self._jacobians: dict[int, np.ndarray] = {}

    def compute(self, q: np.ndarray, v: np.ndarray) -> DynamicsState:
        model, data = self.model, self.data
        self.q, self.v = q, v
        # M, nle, joint Jacobians, com, vcom, Jcom; its RNEA pass at zero joint acceleration
        # leaves data.a = the drift accelerations the frame terms need
        pin.computeAllTerms(model, data, q, v)
        self.mass_matrix = np.triu(data.M) + np.triu(data.M, 1).T
        self.nle = data.nle.copy()
        self.com = data.com[0].copy()
        self.com_vel = data.vcom[0].copy()
        self.com_jacobian = data.Jcom.copy()
        if self.with_centroidal:
            pin.computeCentroidalMapTimeVariation(model, data, q, v)
            self.centroidal_map = data.Ag.copy()  # (6, nv): [linear; angular] momentum
            self.centroidal_drift = data.dAg @ v
            self.com_drift = self.centroidal_drift[:3] / self.mass  # d(m c)/dt at zero qdd
        else:
            pin.centerOfMass(model, data, q, v, self._zero)  # also forward kinematics at qdd = 0
            self.com_drift = data.acom[0].copy()
        pin.updateFramePlacements(model, data)
        self._jacobians.clear()
        return self

    def frame_jacobian(self, frame_id: int) -> np.ndarray:
        if frame_id not in self._jacobians:
            self._jacobians[frame_id] = pin.getFrameJacobian(self.model, self.data, frame_id, LWA)
        return self._jacobians[frame_id]

    def frame_pose(self, frame_id: int) -> pin.SE3:
        return self.data.oMf[frame_id]

    def frame_velocity(self, frame_id: int) -> np.ndarray:
        return pin.getFrameVelocity(self.model, self.data, frame_id, LWA).vector

    def frame_drift(self, frame_id: int) -> np.ndarray:
        return pin.getFrameClassicalAcceleration(self.model, self.data, frame_id, LWA).vector
