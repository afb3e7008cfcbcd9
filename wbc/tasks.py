"""Tasks of the whole-body QP: each maps the state to ``(J, a*)`` with cost ``w ||J qdd - a*||^2``.

``a*`` is the desired task acceleration minus the drift: ``a_ref + Kp e + Kd de - Jdot v``.
Adding a task is adding one small class here; the QP assembly never changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from wbc.dynamics import DynamicsState


@dataclass
class TaskTarget:
    """Reference of one task at the current step (what the task should track)."""

    pos: np.ndarray | None = None
    rot: np.ndarray | None = None
    vel: np.ndarray | None = None
    acc: np.ndarray | None = None


class Task:
    name = "task"

    def __init__(self, weight: float, kp: float, kd: float | None = None):
        self.weight = weight
        self.kp = kp
        self.kd = 2.0 * np.sqrt(kp) if kd is None else kd
        self.target = TaskTarget()
        self.active = True

    def objective(self, dyn: DynamicsState) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class PostureTask(Task):
    """Joint-space tracking of the reference joints (the 23 actuated DoF)."""

    name = "posture"

    def __init__(self, idx_v: np.ndarray, idx_q: np.ndarray, weight=1.0, kp=100.0, kd=None):
        super().__init__(weight, kp, kd)
        self.idx_v, self.idx_q = idx_v, idx_q
        self.jacobian = None
        self.joint_weights = np.ones(len(idx_v))

    def objective(self, dyn):
        if self.jacobian is None:
            self.jacobian = np.zeros((len(self.idx_v), dyn.model.nv))
            self.jacobian[np.arange(len(self.idx_v)), self.idx_v] = 1.0
        t = self.target
        q, v = dyn.q[self.idx_q], dyn.v[self.idx_v]
        a_star = t.acc + self.kp * (t.pos - q) + self.kd * (t.vel - v)
        w = np.sqrt(self.joint_weights)[:, None]
        return w * self.jacobian, w[:, 0] * a_star


class OrientationTask(Task):
    """World orientation of a frame: error ``log3(R_ref R^T)`` in world axes."""

    def __init__(self, frame_id: int, name: str, weight=10.0, kp=100.0, kd=None):
        super().__init__(weight, kp, kd)
        self.frame_id, self.name = frame_id, name

    def objective(self, dyn):
        t = self.target
        rot = dyn.frame_pose(self.frame_id).rotation
        error = pin.log3(t.rot @ rot.T)
        omega = dyn.frame_velocity(self.frame_id)[3:]
        a_star = t.acc + self.kp * error + self.kd * (t.vel - omega) - dyn.frame_drift(self.frame_id)[3:]
        return dyn.frame_jacobian(self.frame_id)[3:], a_star


class FramePoseTask(Task):
    """World position and orientation of a frame (swing feet, hands): 6 rows."""

    def __init__(self, frame_id: int, name: str, weight=10.0, kp=200.0, kd=None):
        super().__init__(weight, kp, kd)
        self.frame_id, self.name = frame_id, name

    def objective(self, dyn):
        t = self.target
        pose = dyn.frame_pose(self.frame_id)
        error = np.r_[t.pos - pose.translation, pin.log3(t.rot @ pose.rotation.T)]
        a_star = t.acc + self.kp * error + self.kd * (t.vel - dyn.frame_velocity(self.frame_id))
        return dyn.frame_jacobian(self.frame_id), a_star - dyn.frame_drift(self.frame_id)


class ComTask(Task):
    """Centre-of-mass position (3 rows, or only x-y with ``axes``)."""

    name = "com"

    def __init__(self, weight=10.0, kp=100.0, kd=None, axes=(0, 1, 2)):
        super().__init__(weight, kp, kd)
        self.axes = list(axes)

    def objective(self, dyn):
        t = self.target
        a_star = t.acc + self.kp * (t.pos - dyn.com) + self.kd * (t.vel - dyn.com_vel) - dyn.com_drift
        return dyn.com_jacobian[self.axes], a_star[self.axes]


class AngularMomentumTask(Task):
    """Centroidal angular momentum ``L`` (3 rows): ``dL/dt = A_g,ang qdd + dA_g,ang v``
    driven towards ``dL_ref + kd (L_ref - L)``. Damps the whole-body spin that a swinging
    limb builds up, which the CoM task alone does not see."""

    name = "angular_momentum"

    def __init__(self, weight=1.0, kd=10.0):
        super().__init__(weight, kp=0.0, kd=kd)

    def objective(self, dyn):
        t = self.target
        momentum = dyn.centroidal_map[3:] @ dyn.v
        l_ref = np.zeros(3) if t.vel is None else t.vel
        dl_ref = np.zeros(3) if t.acc is None else t.acc
        a_star = dl_ref + self.kd * (l_ref - momentum) - dyn.centroidal_drift[3:]
        return dyn.centroidal_map[3:], a_star
