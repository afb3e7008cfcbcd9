"""ZMP dynamics filter: move a robot motion's centre of mass so its ZMP stays in the support.

A kinematic reference (retargeted human motion) often has frames whose zero-moment point
lies outside the stance feet: the human shifted weight in a way the robot's body cannot,
or the retargeting moved the feet. No controller can track those frames as given. This
filter changes only the horizontal CoM path, as little as possible:

``min sum_t ||c_t - c_ref,t||^2 + smooth * sum_t ||c''_t||^2``
``s.t.  p_t = c_t - z_t / (g + z''_t) * c''_t + e_t  inside the stance support (shrunk by margin)``

with ``c''`` by second differences and ``e_t`` the difference between the reference's
full ZMP (centroidal momentum rate, angular part included, from ``check_feasibility``)
and its cart-table ZMP: the angular-momentum contribution of the original motion is kept
as it is. One sparse QP over the whole clip (OSQP). The new CoM path is then realised
by inverse kinematics on the reference's own body points: every point except the feet is
shifted by the CoM correction, stance feet are held where they stand (hard lock), and the
shift is repeated on the IK result until the CoM lands within tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin
import scipy.sparse as sp

from motion.feasibility import check_feasibility
from motion.format import RobotMotion
from robot import support
from robot.config import GRAVITY
from robot.model import RobotModel, default_robot
from robot.support import sole_points


@dataclass
class DynamicsFilterReport:
    zmp_outside_before: int  # frames whose ZMP is outside the support (> margin)
    zmp_outside_after: int
    com_shift_mm_mean: float
    com_shift_mm_max: float
    com_error_mm_max: float  # IK realisation: achieved CoM against the filtered path
    ik_residual_mm_mean: float

    def as_dict(self) -> dict:
        return dict(vars(self))


def com_path(motion: RobotMotion, robot: RobotModel) -> np.ndarray:
    data = robot.model.createData()
    out = np.zeros((motion.num_frames, 3))
    for t in range(motion.num_frames):
        q = robot.configuration(motion.root_pos[t], motion.root_quat[t], motion.dof_pos[t])
        out[t] = pin.centerOfMass(robot.model, data, q)
    return out


def support_halfplanes(
    motion: RobotMotion, stance: np.ndarray, robot: RobotModel, margin: float
) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Per frame, (A, b) with ``A p <= b`` the shrunk stance polygon, None without stance."""
    corners = sole_points(robot)
    feet = robot.config.feet_bodies
    pos, rot = robot.body_poses(motion.root_pos, motion.root_quat, motion.dof_pos, feet)
    soles = [support.world_corners(corners[f], pos[:, k], rot[:, k]) for k, f in enumerate(feet)]  # (T, 4, 3)
    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    for t in range(motion.num_frames):
        standing = [soles[k][t] for k in range(len(feet)) if stance[t, k]]
        out.append(
            support.halfplanes(support.support_polygon(standing, margin), unit=True) if standing else None
        )
    return out


def filtered_com(
    motion: RobotMotion,
    stance: np.ndarray,
    robot: RobotModel,
    margin: float = 0.02,
    smooth: float = 1e-4,
    zmp_full: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The horizontal CoM path (T, 2) closest to the reference whose ZMP stays inside the
    shrunk support, and the reference CoM (T, 3). ``zmp_full``: the reference's
    ``check_feasibility(...).zmp``, when the caller has it already."""
    import osqp

    n, dt = motion.num_frames, motion.dt
    com = com_path(motion, robot)
    if zmp_full is None:
        zmp_full = check_feasibility(motion, robot).zmp  # nan where there is no stance
    z_acc = np.gradient(np.gradient(com[:, 2], dt), dt) if n > 2 else np.zeros(n)
    k = com[:, 2] / np.maximum(GRAVITY + z_acc, 0.1 * GRAVITY) / dt**2
    # second difference D (n, n), one-sided rows at the ends set to zero
    d2 = sp.diags([np.ones(n - 1), -2 * np.ones(n), np.ones(n - 1)], [-1, 0, 1], format="lil")
    d2[0, :], d2[n - 1, :] = 0, 0
    d2 = d2.tocsr()
    cart = sp.eye(n) - sp.diags(k) @ d2  # cart-table ZMP operator per axis
    ref_xy = com[:, :2]
    cart_ref = np.stack([cart @ ref_xy[:, 0], cart @ ref_xy[:, 1]], axis=1)
    offset = np.where(np.isfinite(zmp_full), zmp_full - cart_ref, 0.0)  # angular-momentum part
    planes = support_halfplanes(motion, stance, robot, margin)
    rows, lower, upper = [], [], []
    cart_csr = cart.tocsr()
    for t, plane in enumerate(planes):
        if plane is None:
            continue
        a, b = plane
        row = cart_csr.getrow(t)
        for ai, bi in zip(a, b, strict=True):  # a . (cart c)_t + a . e_t <= b
            rows.append(sp.hstack([ai[0] * row, ai[1] * row]))
            upper.append(bi - ai @ offset[t])
            lower.append(-np.inf)
    cost = sp.block_diag([sp.eye(n) + smooth / dt**4 * (d2.T @ d2)] * 2, format="csc")
    linear = -np.concatenate([ref_xy[:, 0], ref_xy[:, 1]])
    if not rows:
        return ref_xy.copy(), com
    constraints = sp.vstack(rows, format="csc")
    solver = osqp.OSQP()
    solver.setup(
        sp.triu(cost, format="csc"), linear, constraints, np.array(lower), np.array(upper),
        verbose=False, eps_abs=1e-7, eps_rel=1e-7, max_iter=20000, polish=True,
    )  # fmt: skip
    result = solver.solve()
    if result.x is None or not np.all(np.isfinite(result.x)):
        raise RuntimeError(f"ZMP filter QP failed on '{motion.name}': {result.info.status}")
    return np.stack([result.x[:n], result.x[n:]], axis=1), com


def dynamics_filter(
    motion: RobotMotion,
    stance: np.ndarray | None = None,
    lock: np.ndarray | None = None,
    margin: float = 0.02,
    smooth: float = 1e-4,
    rounds: int = 3,
    robot: RobotModel | None = None,
) -> tuple[RobotMotion, DynamicsFilterReport]:
    """The motion with its CoM moved onto the filtered path (see the module doc).

    ``stance`` (T, 2) gives the support polygons (default: the contact mask); ``lock``
    (T, 2) the frames whose feet the IK holds still (default: ``stance``)."""
    from motion.retarget import RetargetConfig, Retargeter

    robot = robot or default_robot()
    stance = (motion.contact_mask >= 0.5) if stance is None else (np.asarray(stance) >= 0.5)
    lock = stance if lock is None else (np.asarray(lock) >= 0.5)
    before = check_feasibility(motion, robot)
    target_xy, com_ref = filtered_com(motion, stance, robot, margin, smooth, zmp_full=before.zmp)
    retargeter = Retargeter(RetargetConfig(skeleton=None, scale=1.0, hard_foot_lock=True), robot)
    points = retargeter.robot_points(motion)
    feet = {name for names in retargeter.FOOT_TARGETS for name in names}
    shift = target_xy - com_ref[:, :2]
    result, out = None, motion
    for _ in range(rounds):
        moved = {
            f: p if f in feet else p + np.concatenate([shift, np.zeros((len(p), 1))], axis=1)
            for f, p in points.items()
        }
        result = retargeter.retarget(moved, motion.fps, name=motion.name, stance=lock.astype(float))
        out = replace(result.motion, contact_mask=motion.contact_mask.copy(), meta=dict(motion.meta))
        achieved = com_path(out, robot)[:, :2]
        shift = shift + (target_xy - achieved)
    error = np.linalg.norm(achieved - target_xy, axis=1) if result is not None else np.zeros(len(target_xy))
    after = check_feasibility(out, robot).zmp_outside_m
    moved_by = np.linalg.norm(target_xy - com_ref[:, :2], axis=1)
    report = DynamicsFilterReport(
        zmp_outside_before=int(np.nansum(before.zmp_outside_m > margin)),
        zmp_outside_after=int(np.nansum(after > margin)),
        com_shift_mm_mean=float(1000 * moved_by.mean()),
        com_shift_mm_max=float(1000 * moved_by.max()),
        com_error_mm_max=float(1000 * error.max()),
        ik_residual_mm_mean=float(result.residual_mm.mean()) if result is not None else 0.0,
    )
    out.meta["dynamics_filter"] = report.as_dict()
    return out, report
