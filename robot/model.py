"""The G1's kinematic and dynamic model in Pinocchio (23 DoF: the wrists locked; or 29).

Built from example-robot-data's URDF with the config's locked joints fixed (``assets/g1.toml``),
a free-flyer root on the pelvis, and the same rotor armature as the MuJoCo world.
Conventions at this seam: root quaternions are wxyz (MuJoCo's), joint vectors follow
the config's joint order, positions are in metres in the world frame.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin

from robot.config import RobotConfig, load_robot_config, robot_name
from robot.rotations import wxyz_to_xyzw


class RobotModel:
    """Joint names in one fixed order, limits, FK for named bodies, mass."""

    def __init__(self, config: RobotConfig | None = None):
        self.config = config or load_robot_config()
        self.model: pin.Model = pin.buildModelFromXML(self.config.urdf_text(), pin.JointModelFreeFlyer())
        self.data: pin.Data = self.model.createData()
        self.joint_names = self.config.joint_names
        self.num_dof = len(self.joint_names)
        pin_names = list(self.model.names)
        # idx_q / idx_v: where config joint i lives in Pinocchio's q and v.
        self.idx_q = np.array([self.model.joints[pin_names.index(n)].idx_q for n in self.joint_names])
        self.idx_v = np.array([self.model.joints[pin_names.index(n)].idx_v for n in self.joint_names])
        if self.model.nv != 6 + self.num_dof:
            raise ValueError(f"expected {6 + self.num_dof} velocity DoF, Pinocchio has {self.model.nv}")
        self.model.armature[self.idx_v] = self.config.armature
        self._frame_ids: dict[str, int] = {}

    @property
    def mass(self) -> float:
        return float(sum(inertia.mass for inertia in self.model.inertias))

    def frame_id(self, body: str) -> int:
        if body not in self._frame_ids:
            if not self.model.existFrame(body, pin.FrameType.BODY):
                raise KeyError(f"body {body!r} is not a frame of the G1 model")
            self._frame_ids[body] = self.model.getFrameId(body, pin.FrameType.BODY)
        return self._frame_ids[body]

    def configuration(self, root_pos: np.ndarray, root_quat: np.ndarray, dof_pos: np.ndarray) -> np.ndarray:
        """Pinocchio ``q`` (nq,) from root position, root quaternion (wxyz) and joints."""
        q = np.zeros(self.model.nq)
        q[:3] = root_pos
        q[3:7] = wxyz_to_xyzw(np.asarray(root_quat, dtype=float))
        q[self.idx_q] = dof_pos
        return q

    def body_poses(
        self,
        root_pos: np.ndarray,
        root_quat: np.ndarray,
        dof_pos: np.ndarray,
        bodies: tuple[str, ...] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """World positions (T, B, 3) and rotation matrices (T, B, 3, 3) of ``bodies``.

        Inputs are per frame: root_pos (T, 3), root_quat (T, 4) wxyz, dof_pos (T, 23);
        single frames (no leading T) are accepted too.
        """
        bodies = bodies or self.config.metric_bodies
        single = np.ndim(root_pos) == 1
        root_pos, root_quat, dof_pos = (np.atleast_2d(a) for a in (root_pos, root_quat, dof_pos))
        ids = [self.frame_id(b) for b in bodies]
        pos = np.empty((len(root_pos), len(ids), 3))
        rot = np.empty((len(root_pos), len(ids), 3, 3))
        for t in range(len(root_pos)):
            q = self.configuration(root_pos[t], root_quat[t], dof_pos[t])
            pin.framesForwardKinematics(self.model, self.data, q)
            for k, fid in enumerate(ids):
                placement = self.data.oMf[fid]
                pos[t, k] = placement.translation
                rot[t, k] = placement.rotation
        return (pos[0], rot[0]) if single else (pos, rot)

    def trajectory_derivatives(
        self, root_pos: np.ndarray, root_quat: np.ndarray, dof_pos: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pinocchio q (T, nq), v (T, nv) and a (T, nv) of a sampled trajectory.

        v by central differences on the configuration manifold (``pin.difference``; the
        free-flyer part in the pelvis frame), a by central differences of v.
        """
        n = len(root_pos)
        qs = np.array([self.configuration(root_pos[t], root_quat[t], dof_pos[t]) for t in range(n)])
        vs = np.zeros((n, self.model.nv))
        for t in range(n):
            a, b = max(t - 1, 0), min(t + 1, n - 1)
            if b > a:
                vs[t] = pin.difference(self.model, qs[a], qs[b]) / ((b - a) * dt)
        acc = np.gradient(vs, dt, axis=0) if n > 1 else np.zeros_like(vs)
        return qs, vs, acc

    def body_positions(self, root_pos, root_quat, dof_pos, bodies=None) -> np.ndarray:
        return self.body_poses(root_pos, root_quat, dof_pos, bodies)[0]


def default_robot() -> RobotModel:
    """A shared RobotModel of the active robot for callers that only read from it (FK,
    names, limits)."""
    return _shared_model(robot_name())


@functools.cache
def _shared_model(name: str) -> RobotModel:
    return RobotModel(load_robot_config())


def as_slice(index: np.ndarray) -> slice | np.ndarray:
    """A contiguous index array as the equivalent slice: numpy then takes views, not copies."""
    index = np.asarray(index)
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index
