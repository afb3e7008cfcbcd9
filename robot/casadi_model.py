"""The G1's kinematics and inverse dynamics as casadi expressions, read off the same
Pinocchio model as everything else (``RobotModel``).

pip's Pinocchio wheels have no ``pinocchio.casadi`` (stack-of-tasks/pinocchio#2759: casadi
is not packaged compatibly on PyPI), so the recursive Newton-Euler algorithm is written
here over the model's tree: a free-flyer root and revolute joints about x, y or z, the
joints' placements, the bodies' spatial inertias and the rotor armature, with
Pinocchio's conventions (``q`` = position, quaternion xyzw, joint angles; ``v`` = the
root's spatial velocity in its own frame, linear first, then joint rates). Tested equal
to ``pinocchio.rnea`` and to Pinocchio's frame placements on random states.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from robot.model import RobotModel

_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def quaternion_matrix(quat):
    """Rotation matrix of a quaternion ``(x, y, z, w)`` (not necessarily unit: normalised)."""
    x, y, z, w = quat[0], quat[1], quat[2], quat[3]
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n
    return ca.vertcat(
        ca.horzcat(1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)),
        ca.horzcat(s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)),
        ca.horzcat(s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)),
    )


def _axis_rotation(axis: int, angle):
    c, s = ca.cos(angle), ca.sin(angle)
    if axis == 0:
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if axis == 1:
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


class CasadiModel:
    """``rnea(q, v, a)`` and frame placements ``frame_pose(name)(q)`` as casadi Functions."""

    def __init__(self, robot: RobotModel):
        self.robot = robot
        model = robot.model
        self.nq, self.nv = model.nq, model.nv
        kinds = [model.joints[j].shortname() for j in range(1, model.njoints)]
        if kinds[0] != "JointModelFreeFlyer" or any(k not in _AXES for k in kinds[1:]):
            raise ValueError(
                f"expected a free-flyer root and revolute x/y/z joints, got {sorted(set(kinds))}"
            )
        self.parents = [int(model.parents[j]) for j in range(model.njoints)]
        self.axes = [None, None] + [_AXES[k] for k in kinds[1:]]
        self.idx_q = [int(model.joints[j].idx_q) for j in range(model.njoints)]
        self.idx_v = [int(model.joints[j].idx_v) for j in range(model.njoints)]
        self.placements = [(model.jointPlacements[j].rotation.copy(), model.jointPlacements[j].translation.copy())
                           for j in range(model.njoints)]  # fmt: skip
        self.inertias = [
            (float(model.inertias[j].mass), model.inertias[j].lever.copy(), model.inertias[j].inertia.copy())
            for j in range(model.njoints)
        ]
        self.armature = np.asarray(model.armature, dtype=float).copy()
        self.gravity = np.asarray(model.gravity.linear, dtype=float).copy()
        q, v, a = ca.SX.sym("q", self.nq), ca.SX.sym("v", self.nv), ca.SX.sym("a", self.nv)
        self.rnea = ca.Function("rnea", [q, v, a], [self._rnea(q, v, a)], ["q", "v", "a"], ["tau"])

    def contact_rnea(self, bodies: list[str], points: list[np.ndarray]) -> ca.Function:
        """``(q, v, a, f) -> tau``: the generalized forces that realise ``a`` with world-frame
        forces ``f`` (3 per point, stacked) acting at ``points[i]`` ((K, 3), given in the
        frame of ``bodies[i]``): ``rnea(q, v, a) - J^T f``. The root's six rows are the
        wrench no actuator supplies (zero for a physically consistent motion)."""
        model = self.robot.model
        contacts = []  # (joint, points in the joint's frame, slice of f)
        offset = 0
        for body, pts in zip(bodies, points, strict=True):
            frame = model.frames[self.robot.frame_id(body)]
            in_joint = np.asarray(pts) @ frame.placement.rotation.T + frame.placement.translation
            contacts.append((int(frame.parentJoint), in_joint, offset))
            offset += 3 * len(pts)
        q, v, a = ca.SX.sym("q", self.nq), ca.SX.sym("v", self.nv), ca.SX.sym("a", self.nv)
        f = ca.SX.sym("f", offset)
        return ca.Function(
            "contact_rnea", [q, v, a, f], [self._rnea(q, v, a, (contacts, f))], ["q", "v", "a", "f"], ["tau"]
        )

    def _joint_transform(self, j: int, q):
        """(R, p) of joint j's frame in its parent's: placement times the joint's motion."""
        rot0, pos0 = self.placements[j]
        if self.axes[j] is None:  # the free flyer
            return ca.mtimes(ca.DM(rot0), quaternion_matrix(q[3:7])), ca.DM(pos0) + ca.mtimes(
                ca.DM(rot0), q[0:3]
            )
        return ca.mtimes(ca.DM(rot0), _axis_rotation(self.axes[j], q[self.idx_q[j]])), ca.DM(pos0)

    def placements_of_joints(self, q) -> list:
        """World (R, p) of every joint frame (index 0: the universe)."""
        out = [(ca.DM.eye(3), ca.DM.zeros(3))]
        for j in range(1, len(self.parents)):
            rot, pos = self._joint_transform(j, q)
            parent_rot, parent_pos = out[self.parents[j]]
            out.append((ca.mtimes(parent_rot, rot), parent_pos + ca.mtimes(parent_rot, pos)))
        return out

    def frame_poses(self, q, names) -> list:
        """World (position (3), rotation (3, 3)) of named Pinocchio frames (bodies) at ``q``,
        from one pass over the joints."""
        joints, frames = self.placements_of_joints(q), self.robot.model.frames
        out = []
        for name in names:
            frame = frames[self.robot.frame_id(name)]
            rot_j, pos_j = joints[frame.parentJoint]
            out.append((pos_j + ca.mtimes(rot_j, ca.DM(frame.placement.translation)),
                        ca.mtimes(rot_j, ca.DM(frame.placement.rotation))))  # fmt: skip
        return out

    def frame_pose(self, name: str) -> ca.Function:
        """``q -> (position (3), rotation (3, 3))`` of a named Pinocchio frame (a body)."""
        q = ca.SX.sym("q", self.nq)
        pos, rot = self.frame_poses(q, [name])[0]
        return ca.Function(f"pose_{name}", [q], [pos, rot], ["q"], ["pos", "rot"])

    def _rnea(self, q, v, a, contacts=None):
        n = len(self.parents)
        world = self.placements_of_joints(q) if contacts else None
        vel, acc, force, transforms = [None] * n, [None] * n, [None] * n, [None] * n
        vel[0] = (ca.DM.zeros(3), ca.DM.zeros(3))
        acc[0] = (ca.DM(-self.gravity), ca.DM.zeros(3))  # gravity as an upward base acceleration
        for j in range(1, n):
            rot, pos = self._joint_transform(j, q)
            transforms[j] = (rot, pos)
            lin_p, ang_p = vel[self.parents[j]]
            alin_p, aang_p = acc[self.parents[j]]
            # the parent's motion seen in this joint's frame (Pinocchio's actInv)
            lin = ca.mtimes(rot.T, lin_p - ca.cross(pos, ang_p))
            ang = ca.mtimes(rot.T, ang_p)
            alin = ca.mtimes(rot.T, alin_p - ca.cross(pos, aang_p))
            aang = ca.mtimes(rot.T, aang_p)
            k = self.idx_v[j]
            if self.axes[j] is None:
                lin, ang = lin + v[k : k + 3], ang + v[k + 3 : k + 6]
                alin, aang = alin + a[k : k + 3], aang + a[k + 3 : k + 6]
            else:
                axis = np.zeros(3)
                axis[self.axes[j]] = 1.0
                s_ang = ca.DM(axis) * v[k]
                # a = X a_parent + S qdd + v x (S qd), with v x (0, w_s) = (lin x w_s, ang x w_s)
                alin = alin + ca.cross(lin, s_ang)
                aang = aang + ca.DM(axis) * a[k] + ca.cross(ang, s_ang)
                ang = ang + s_ang
            vel[j], acc[j] = (lin, ang), (alin, aang)
            mass, com, inertia = self.inertias[j]
            c = ca.DM(com)
            # momentum of body j: h = m (v - c x w), L = I_c w + c x h; f = I a + v x* (I v)
            h_lin = mass * (lin - ca.cross(c, ang))
            h_ang = ca.mtimes(ca.DM(inertia), ang) + ca.cross(c, h_lin)
            f_lin = mass * (alin - ca.cross(c, aang))
            f_ang = ca.mtimes(ca.DM(inertia), aang) + ca.cross(c, f_lin)
            force[j] = [f_lin + ca.cross(ang, h_lin), f_ang + ca.cross(ang, h_ang) + ca.cross(lin, h_lin)]
        if contacts:
            for joint, points, offset in contacts[0]:
                rot_world = world[joint][0]
                for i, point in enumerate(points):
                    local = ca.mtimes(rot_world.T, contacts[1][offset + 3 * i : offset + 3 * i + 3])
                    force[joint][0] = force[joint][0] - local
                    force[joint][1] = force[joint][1] - ca.cross(ca.DM(point), local)
        tau = [None] * self.nv
        for j in range(n - 1, 0, -1):
            f_lin, f_ang = force[j]
            k = self.idx_v[j]
            if self.axes[j] is None:
                for i in range(3):
                    tau[k + i], tau[k + 3 + i] = f_lin[i], f_ang[i]
            else:
                tau[k] = f_ang[self.axes[j]] + self.armature[k] * a[k]
            parent = self.parents[j]
            if parent > 0:  # the force this body's subtree exerts, in the parent's frame
                rot, pos = transforms[j]
                lin_p = ca.mtimes(rot, f_lin)
                force[parent][0] = force[parent][0] + lin_p
                force[parent][1] = force[parent][1] + ca.mtimes(rot, f_ang) + ca.cross(pos, lin_p)
        return ca.vertcat(*tau)
