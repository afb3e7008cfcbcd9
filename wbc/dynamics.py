"""Pinocchio terms of one control step, computed once and shared by all tasks/constraints.

Velocities follow Pinocchio's free-flyer convention (base linear and angular velocity in
the pelvis frame); frame quantities are expressed LOCAL_WORLD_ALIGNED (origin at the
frame, axes of the world). ``drift`` is the frame's classical acceleration at zero joint
acceleration, i.e. the ``Jdot v`` term of ``a = J qdd + Jdot v``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from robot.model import RobotModel
from sim.command import State

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def state_to_pinocchio(robot: RobotModel, state: State) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo-convention state -> Pinocchio (q, v)."""
    w, x, y, z = state.root_quat.tolist()  # Python floats: the same arithmetic, without numpy scalars
    q = np.empty(robot.model.nq)
    q[:3] = state.root_pos
    q[3:7] = x, y, z, w
    q[robot.idx_q] = state.dof_pos
    # world -> pelvis rotation of a unit quaternion, written out (cheaper than a Pinocchio call)
    rot_t = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)],
            [2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)],
            [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    v = np.empty(robot.model.nv)
    v[:3] = rot_t @ state.root_lin_vel
    v[3:6] = state.root_ang_vel_local
    v[robot.idx_v] = state.dof_vel
    return q, v


class DynamicsState:
    """Mass matrix, nonlinear effects, frame Jacobians and drifts at (q, v).

    The frames named at construction (feet, pelvis, torso) have their pose, Jacobian,
    velocity and drift read out once per ``compute`` into numpy arrays: the tasks and
    constraints use each several times, and every Pinocchio accessor call costs
    microseconds of Python binding overhead.
    """

    def __init__(self, robot: RobotModel, frames: tuple[int, ...] = ()):
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        nv = robot.model.nv
        self._zero = np.zeros(nv)
        self.mass = pin.computeTotalMass(robot.model)
        self.frames = tuple(frames)
        self.mass_matrix = np.zeros((nv, nv))
        lower = np.tril_indices(nv, -1)
        self._lower = np.ravel_multi_index(lower, (nv, nv))
        self._upper = np.ravel_multi_index((lower[1], lower[0]), (nv, nv))
        self._jacobians: dict[int, np.ndarray] = {}
        self._positions: dict[int, np.ndarray] = {}
        self._rotations: dict[int, np.ndarray] = {}
        self._velocities: dict[int, np.ndarray] = {}
        self._drifts: dict[int, np.ndarray] = {}

    def compute(self, q: np.ndarray, v: np.ndarray) -> DynamicsState:
        model, data = self.model, self.data
        self.q, self.v = q, v
        # M, nle, joint Jacobians, com, vcom, Jcom; its RNEA pass at zero joint acceleration
        # leaves data.a = the drift accelerations the frame terms need
        pin.computeAllTerms(model, data, q, v)
        # Pinocchio fills the upper triangle of M; mirror it (index copy: ~10x cheaper than triu)
        np.copyto(self.mass_matrix, data.M)
        flat = self.mass_matrix.reshape(-1)
        flat[self._lower] = flat[self._upper]
        self.nle = data.nle.copy()
        self.com = data.com[0].copy()
        self.com_vel = data.vcom[0].copy()
        self.com_jacobian = data.Jcom.copy()
        pin.centerOfMass(model, data, q, v, self._zero)  # also forward kinematics at qdd = 0
        self.com_drift = data.acom[0].copy()
        pin.updateFramePlacements(model, data)
        for cache in (self._jacobians, self._positions, self._rotations, self._velocities, self._drifts):
            cache.clear()
        for frame_id in self.frames:
            self._read_frame(frame_id)
        return self

    def _read_frame(self, frame_id: int) -> None:
        model, data = self.model, self.data
        pose = data.oMf[frame_id]
        self._positions[frame_id] = pose.translation.copy()
        self._rotations[frame_id] = pose.rotation.copy()
        self._jacobians[frame_id] = pin.getFrameJacobian(model, data, frame_id, LWA)
        self._velocities[frame_id] = pin.getFrameVelocity(model, data, frame_id, LWA).vector
        self._drifts[frame_id] = pin.getFrameClassicalAcceleration(model, data, frame_id, LWA).vector

    def _frame(self, cache: dict[int, np.ndarray], frame_id: int) -> np.ndarray:
        if frame_id not in cache:
            self._read_frame(frame_id)
        return cache[frame_id]

    def frame_jacobian(self, frame_id: int) -> np.ndarray:
        return self._frame(self._jacobians, frame_id)

    def frame_position(self, frame_id: int) -> np.ndarray:
        return self._frame(self._positions, frame_id)

    def frame_rotation(self, frame_id: int) -> np.ndarray:
        return self._frame(self._rotations, frame_id)

    def frame_velocity(self, frame_id: int) -> np.ndarray:
        return self._frame(self._velocities, frame_id)

    def frame_drift(self, frame_id: int) -> np.ndarray:
        return self._frame(self._drifts, frame_id)
