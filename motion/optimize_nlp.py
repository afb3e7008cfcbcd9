"""The nonlinear program of one ``motion optimize`` window, as casadi functions every window
shares: the metric bodies' and the feet's poses, the contact RNEA at each frame from the
configuration's central differences, and IPOPT over a window of a given length (built once
per length; the references are parameters and the schedule lives in the bounds)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from robot import support
from robot.casadi_model import CasadiModel, quaternion_matrix
from robot.model import RobotModel

if TYPE_CHECKING:
    from motion.optimize import OptimizeConfig

CORNERS = 4  # sole corners per foot, each with a world-frame force


class WindowNLP:
    """The casadi functions every window shares (built once per robot and config)."""

    def __init__(self, robot: RobotModel, config: OptimizeConfig):
        self.robot, self.config = robot, config
        cfg = robot.config
        self.model = CasadiModel(robot)
        soles = support.sole_points(robot, margin=config.sole_margin)
        self.feet = list(cfg.feet_bodies)
        self.corners = [soles[b] for b in self.feet]
        self.sole_depth = -float(soles[self.feet[0]][0, 2])
        self.dynamics = self.model.contact_rnea(self.feet, self.corners)
        q = ca.SX.sym("q", self.model.nq)
        poses = self.model.frame_poses(q, [*cfg.metric_bodies, *self.feet])
        bodies = [pos.T for pos, _ in poses[: len(cfg.metric_bodies)]]
        feet = []
        for (pos, rot), corners in zip(poses[len(cfg.metric_bodies) :], self.corners, strict=True):
            world = [(pos + ca.mtimes(rot, ca.DM(c))).T for c in corners]
            feet.append(
                ca.vertcat(
                    pos[0], pos[1], pos[2], rot[0, 2], rot[1, 2], rot[0, 0], rot[1, 0], *[w[2] for w in world]
                )
            )
        self.bodies = ca.Function("bodies", [q], [ca.vertcat(*bodies)])  # (24, 3)
        # per foot: origin (3), the z-axis' horizontal part (2), the x-axis' (2), corner heights (4)
        self.foot_terms = ca.Function("feet", [q], [ca.horzcat(*feet)])  # (11, feet)
        q_prev, q_next = ca.SX.sym("qp", self.model.nq), ca.SX.sym("qn", self.model.nq)
        f = ca.SX.sym("f", 3 * CORNERS * len(self.feet))
        dt = 1.0 / config.fps
        v, a = finite_differences(q_prev, q, q_next, dt)
        tau = self.dynamics(q, v, a, f)
        self.node = ca.Function("node", [q_prev, q, q_next, f], [tau, v, a])
        self._solvers: dict[int, tuple] = {}
        self._compiled = None  # CompiledFrame, built on the first compiled solver

    def solver(self, n_frames: int) -> tuple[ca.Function, ca.Function]:
        """IPOPT over a window of ``n_frames`` (built once per length; the references are
        parameters and the schedule lives in the bounds), and the torques of a solution.
        Every per-frame term is a casadi map over the frames, so the derivatives are
        generated for one frame, not for each."""
        if n_frames in self._solvers:
            return self._solvers[n_frames]
        config, nq = self.config, self.model.nq
        n_feet = len(self.feet)
        nf = 3 * CORNERS * n_feet
        Q, F = ca.MX.sym("Q", nq, n_frames), ca.MX.sym("F", nf, n_frames)
        ref_bodies = ca.MX.sym("bodies", len(self.robot.config.metric_bodies), 3 * n_frames)
        ref_joints = ca.MX.sym("joints", nq - 7, n_frames)
        node = (
            self.node.map(n_frames - 2, "thread", config.threads)
            if config.threads > 1
            else self.node.map(n_frames - 2)
        )
        tau, vel, acc = node(Q[:, :-2], Q[:, 1:-1], Q[:, 2:], F[:, 1:-1])
        x = ca.vertcat(ca.vec(Q), ca.vec(F))
        p = ca.vertcat(ca.vec(ref_bodies), ca.vec(ref_joints))
        cost, g = self._terms(Q, F, tau, vel, acc, ref_bodies, ref_joints)
        options = {
            "print_time": False,
            "expand": config.expand,
            "ipopt": {"max_iter": config.max_iter, "tol": config.tolerance, "print_level": 0, "sb": "yes",
                      "mu_strategy": "adaptive", "hessian_approximation": config.hessian},
        }  # fmt: skip
        if config.compiled:  # the node's derivatives from compiled C (motion.optimize_compiled)
            from motion.optimize_compiled import CompiledFrame, derivative_functions

            if self._compiled is None:
                self._compiled = CompiledFrame(self.node)
            free = [ca.MX.sym(name, tau.shape[0], n_frames - 2) for name in ("tau", "v", "a")]
            outputs = ca.vertcat(*[ca.vec(v) for v in free])
            free_cost, free_g = self._terms(Q, F, *free, ref_bodies, ref_joints)
            options["jac_g"], options["hess_lag"] = derivative_functions(
                self._compiled, n_frames, config.threads, x, p, outputs,
                ca.vertcat(ca.vec(tau), ca.vec(vel), ca.vec(acc)), free_g, free_cost, config.acceleration_weight,
            )  # fmt: skip
        solver = ca.nlpsol(f"window{n_frames}", "ipopt", {"x": x, "f": cost, "g": g, "p": p}, options)
        self._solvers[n_frames] = (solver, ca.Function("torques", [Q, F], [tau]))
        return self._solvers[n_frames]

    def _terms(self, Q, F, tau, vel, acc, ref_bodies, ref_joints):
        """The window's cost and constraints over its configurations ``Q``, forces ``F`` and
        the node's outputs (torques, velocities, accelerations of the interior frames)."""
        config = self.config
        n_frames, n_feet = Q.shape[1], len(self.feet)
        bodies = self.bodies.map(n_frames)(Q)  # (24, 3 K)
        feet = self.foot_terms.map(n_frames)(Q)  # (11, feet K): frame k's feet in columns k feet + i
        cost = config.body_weight * ca.sumsqr(bodies - ref_bodies)
        cost += config.joint_weight * ca.sumsqr(Q[7:, :] - ref_joints)
        cost += config.force_weight * ca.sumsqr(F) + config.acceleration_weight * ca.sumsqr(acc)
        if config.force_rate_weight > 0 and n_frames > 3:  # the forces that act: frames 1 .. K-2
            cost += config.force_rate_weight * ca.sumsqr(F[:, 2:-1] - F[:, 1:-2])
        # the pyramid inscribed in the cone: |f_t| <= mu f_z in every direction, not mu sqrt(2)
        # on the diagonals (where a plan at the pyramid's corners asks more than the QP's)
        mu = config.mu / np.sqrt(2.0)
        friction = ca.vertcat(F[0::3, :] - mu * F[2::3, :], -F[0::3, :] - mu * F[2::3, :],
                              F[1::3, :] - mu * F[2::3, :], -F[1::3, :] - mu * F[2::3, :])  # fmt: skip
        moved = feet[0:2, n_feet:] - feet[0:2, :-n_feet]  # each foot's origin from one frame to the next
        turned = feet[6, n_feet:] * feet[5, :-n_feet] - feet[5, n_feet:] * feet[6, :-n_feet]  # heading change
        constraints = [
            tau[:6, :], tau[6:, :], vel[6:, :], ca.sum1(Q[3:7, :] ** 2), friction,
            feet[2, :] - self.sole_depth, feet[3:5, :], feet[7:11, :], moved, turned,
        ]  # fmt: skip
        # the QP's joint-limit rule (wbc.constraints.joint_acceleration_bounds)
        if config.braking_horizon > 0:
            T = config.braking_horizon
            constraints.append(Q[7:, 1:-1] + vel[6:, :] * T + acc[6:, :] * (T**2 / 2))
        if config.max_tilt > 0:  # gravity in the root frame, R^T e_z: the third row of R
            quat = ca.SX.sym("quat", 4)
            rot = quaternion_matrix(quat)
            tilt = ca.Function("tilt", [quat], [ca.vertcat(rot[2, 0], rot[2, 1])])
            constraints.append(tilt.map(n_frames)(Q[3:7, :]))
        return cost, ca.vertcat(*[ca.vec(expr) for expr in constraints])


def finite_differences(q_prev, q, q_next, dt: float):
    """Pinocchio's ``v`` and ``a`` at the middle configuration from three consecutive ones:
    root linear velocity in the root's frame, angular velocity from the quaternion
    increments (body frame), joints by central differences."""
    quat_prev, quat, quat_next = q_prev[3:7], q[3:7], q_next[3:7]

    def body_rate(a, b):  # 2 vec(conj(a) (x) b) / dt: the body-frame rate from a to b
        av, aw, bv, bw = a[0:3], a[3], b[0:3], b[3]
        return 2.0 * (aw * bv - bw * av - ca.cross(av, bv)) / dt

    before, after = body_rate(quat_prev, quat), body_rate(quat, quat_next)
    ang = 0.5 * (before + after)
    rot = quaternion_matrix(quat)
    lin = ca.mtimes(rot.T, q_next[0:3] - q_prev[0:3]) / (2 * dt)
    alin = ca.mtimes(rot.T, q_next[0:3] - 2 * q[0:3] + q_prev[0:3]) / dt**2 - ca.cross(ang, lin)
    aang = (after - before) / dt
    vj = (q_next[7:] - q_prev[7:]) / (2 * dt)
    aj = (q_next[7:] - 2 * q[7:] + q_prev[7:]) / dt**2
    return ca.vertcat(lin, ang, vj), ca.vertcat(alin, aang, aj)
