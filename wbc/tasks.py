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
    """Joint-space tracking of the reference joints (the 23 actuated DoF).

    ``idx_v`` / ``idx_q`` pick the joints out of Pinocchio's ``v`` / ``q`` (index arrays or
    slices). ``joint_weights`` scale each joint's row; set them before the first solve
    (the weighted Jacobian is built once)."""

    name = "posture"

    def __init__(self, idx_v, idx_q, weight=1.0, kp=100.0, kd=None, num_joints: int | None = None):
        super().__init__(weight, kp, kd)
        self.idx_v, self.idx_q = idx_v, idx_q
        count = num_joints if num_joints is not None else len(idx_v)
        self.joint_weights = np.ones(count)
        self._weighted_jacobian: np.ndarray | None = None
        self._row_scale: np.ndarray | None = None

    def objective(self, dyn):
        if self._weighted_jacobian is None:
            self._row_scale = np.sqrt(self.joint_weights)
            jac = np.zeros((len(self.joint_weights), dyn.model.nv))
            jac[np.arange(len(self.joint_weights)), np.arange(dyn.model.nv)[self.idx_v]] = self._row_scale
            self._weighted_jacobian = jac
        t = self.target
        q, v = dyn.q[self.idx_q], dyn.v[self.idx_v]
        a_star = t.acc + self.kp * (t.pos - q) + self.kd * (t.vel - v)
        return self._weighted_jacobian, self._row_scale * a_star


class OrientationTask(Task):
    """World orientation of a frame: error ``log3(R_ref R^T)`` in world axes."""

    def __init__(self, frame_id: int, name: str, weight=10.0, kp=100.0, kd=None):
        super().__init__(weight, kp, kd)
        self.frame_id, self.name = frame_id, name

    def objective(self, dyn):
        t = self.target
        rot = dyn.frame_rotation(self.frame_id)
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
        error = np.empty(6)
        error[:3] = t.pos - dyn.frame_position(self.frame_id)
        error[3:] = pin.log3(t.rot @ dyn.frame_rotation(self.frame_id).T)
        a_star = t.acc + self.kp * error + self.kd * (t.vel - dyn.frame_velocity(self.frame_id))
        return dyn.frame_jacobian(self.frame_id), a_star - dyn.frame_drift(self.frame_id)


def relative_position_terms(
    rot_anchor: np.ndarray,
    pos: np.ndarray,
    pos_anchor: np.ndarray,
    vel: np.ndarray,
    vel_anchor: np.ndarray,
    acc: np.ndarray,
    acc_anchor: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``r = R_a^T (p_f - p_a)`` and its first two time derivatives, from world-aligned
    spatial velocities ``(v, w)`` and classical accelerations ``(a, w')`` of both frames.

    With ``d = p_f - p_a``: ``r' = R_a^T (d' + d x w)`` and
    ``r'' = R_a^T (d'' + d x w' + d' x w - w x (d' + d x w))``."""
    d = pos - pos_anchor
    d_dot = vel[:3] - vel_anchor[:3]
    omega = vel_anchor[3:]
    rot_t = rot_anchor.T
    r_dot_world = d_dot + np.cross(d, omega)
    r_ddot_world = acc[:3] - acc_anchor[:3] + np.cross(d, acc_anchor[3:]) + np.cross(d_dot, omega)
    r_ddot_world -= np.cross(omega, r_dot_world)
    return rot_t @ d, rot_t @ r_dot_world, rot_t @ r_ddot_world


class RelativePositionTask(Task):
    """Position of a frame relative to an anchor frame, in the anchor's axes (hands relative
    to the pelvis): ``r = R_a^T (p_f - p_a)``, 3 rows, target from
    ``relative_position_terms`` of the reference.

    ``r' = R_a^T (d' + d x w)`` is linear in ``v``: ``J_r = R_a^T (J_f - J_a + [d]x J_a,ang)``
    (linear rows); the drift is ``r''`` at zero joint acceleration. Tracking the hands
    relative to the pelvis follows the reference's arm motion without asking the whole
    body to follow the reference's world position."""

    def __init__(self, frame_id: int, anchor_id: int, name: str, weight=1.0, kp=100.0, kd=None):
        super().__init__(weight, kp, kd)
        self.frame_id, self.anchor_id, self.name = frame_id, anchor_id, name

    def terms(self, dyn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(r, r', J_r, drift)`` at the state of ``dyn``."""
        f, a = self.frame_id, self.anchor_id
        d = dyn.frame_position(f) - dyn.frame_position(a)
        jac_a = dyn.frame_jacobian(a)
        rot_a = dyn.frame_rotation(a)
        jac = rot_a.T @ (dyn.frame_jacobian(f)[:3] - jac_a[:3] + pin.skew(d) @ jac_a[3:])
        r, r_dot, drift = relative_position_terms(
            rot_a,
            dyn.frame_position(f),
            dyn.frame_position(a),
            dyn.frame_velocity(f),
            dyn.frame_velocity(a),
            dyn.frame_drift(f),
            dyn.frame_drift(a),
        )
        return r, r_dot, jac, drift

    def objective(self, dyn):
        t = self.target
        r, r_dot, jac, drift = self.terms(dyn)
        a_star = t.acc + self.kp * (t.pos - r) + self.kd * (t.vel - r_dot) - drift
        return jac, a_star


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
