"""Robot-side feasibility of a RobotMotion (beyond the paper): can the G1 perform it?

Per frame, from Pinocchio inverse dynamics of the motion's own q, v, a:

* **ZMP** from the rate of centroidal momentum ``(m c_dd, L_dot)`` (``dhg``) on flat
  ground: ``F = m (c_dd + g e_z)``,
  ``p_x = c_x - (c_z F_x + L_dot_y) / F_z``, ``p_y = c_y + (L_dot_x - c_z F_y) / F_z``;
  its signed distance to the support polygon of the sole corners of the feet in contact
  (negative inside). With no foot in contact the frame needs ``F = 0`` (free fall) instead.
* **Joint torques**: ``tau = rnea(q, v, a) - J_c^T w`` where the contact wrenches ``w`` of
  the stance feet are the least-norm solution of the floating-base rows (unactuated DoF
  get nothing from the motors); compared with the URDF effort limits.

A frame is flagged when the ZMP leaves the support by more than ``zmp_margin``, when the
required torque exceeds a limit, or when a flight frame's CoM does not fall freely.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from motion.format import RobotMotion
from robot import support
from robot.config import GRAVITY
from robot.model import RobotModel, default_robot
from robot.support import sole_points


@dataclass
class FeasibilityReport:
    zmp: np.ndarray  # (T, 2)
    zmp_outside_m: np.ndarray  # (T,) signed distance to the support polygon, nan in flight
    torque_ratio: np.ndarray  # (T, 23) |tau| / effort limit
    flagged: np.ndarray  # (T,) bool

    def summary(self) -> dict:
        return {
            "flagged_frames": int(self.flagged.sum()),
            "flagged_fraction": float(self.flagged.mean()),
            "zmp_outside_frames": int(np.nansum(self.zmp_outside_m > 0)),
            "zmp_outside_max_m": float(np.nanmax(self.zmp_outside_m))
            if np.isfinite(self.zmp_outside_m).any()
            else None,
            "torque_ratio_max": float(self.torque_ratio.max()),
            "torque_over_limit_frames": int((self.torque_ratio > 1.0).any(axis=1).sum()),
        }


def check_feasibility(
    motion: RobotMotion, robot: RobotModel | None = None, zmp_margin: float = 0.0
) -> FeasibilityReport:
    robot = robot or default_robot()
    model, data = robot.model, robot.model.createData()
    qs, vs, acc = robot.trajectory_derivatives(motion.root_pos, motion.root_quat, motion.dof_pos, motion.dt)
    feet = [robot.frame_id(b) for b in robot.config.feet_bodies]
    corners = sole_points(robot)
    n = motion.num_frames
    zmp = np.full((n, 2), np.nan)
    outside = np.full(n, np.nan)
    ratio = np.zeros((n, robot.num_dof))
    flagged = np.zeros(n, dtype=bool)
    mass = robot.mass
    for t in range(n):
        q, v, a = qs[t], vs[t], acc[t]
        pin.computeCentroidalMomentumTimeVariation(model, data, q, v, a)
        com = data.com[0]
        dh = data.dhg
        force = dh.linear + np.array([0.0, 0.0, mass * GRAVITY])
        ldot = dh.angular
        stance = [k for k in range(len(feet)) if motion.contact_mask[t, k] >= 0.5]
        tau_full = pin.rnea(model, data, q, v, a)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        if stance and force[2] > 1e-6:
            zmp[t] = [
                com[0] - (com[2] * force[0] + ldot[1]) / force[2],
                com[1] + (ldot[0] - com[2] * force[1]) / force[2],
            ]
            soles = [
                support.world_corners(
                    corners[robot.config.feet_bodies[k]],
                    data.oMf[feet[k]].translation,
                    data.oMf[feet[k]].rotation,
                )
                for k in stance
            ]
            outside[t] = support.signed_distance(zmp[t], support.support_polygon(soles))
            jac = np.vstack(
                [
                    pin.getFrameJacobian(model, data, feet[k], pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
                    for k in stance
                ]
            )
            wrench = np.linalg.lstsq(jac[:, :6].T, tau_full[:6], rcond=None)[0]
            tau = tau_full - jac.T @ wrench
        else:
            tau = tau_full  # flight: the base rows of tau_full must vanish (free fall)
            flagged[t] |= bool(np.abs(force).max() > 0.2 * mass * GRAVITY)
        ratio[t] = np.abs(tau[robot.idx_v]) / robot.config.effort_limit
        flagged[t] |= bool(outside[t] > zmp_margin) or bool((ratio[t] > 1.0).any())
    return FeasibilityReport(zmp, outside, ratio, flagged)


def frame_flags(
    report: FeasibilityReport, contact_mask: np.ndarray, zmp_tolerance: float = 0.05
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame: the peak torque ratio (T,), whether the ZMP lies more than
    ``zmp_tolerance`` [m] outside the support (T,), and whether fewer than two feet are in
    contact (T,)."""
    outside = np.nan_to_num(report.zmp_outside_m, nan=-np.inf) > zmp_tolerance
    single = (np.asarray(contact_mask) >= 0.5).sum(axis=1) < 2
    return report.torque_ratio.max(axis=1), outside, single


def feasibility_windows(
    report: FeasibilityReport, contact_mask: np.ndarray, window: int, zmp_tolerance: float = 0.05
) -> list[dict]:
    """Per window of ``window`` frames: where a clip asks more than the robot can give.
    ``torque_over``: fraction of frames with a joint torque above its effort limit;
    ``torque_peak``: the largest ratio; ``zmp_out``: fraction of frames whose ZMP lies
    more than ``zmp_tolerance`` [m] outside the support; ``single_support``: fraction of
    frames with fewer than two feet in contact."""
    peak, outside, single = frame_flags(report, contact_mask, zmp_tolerance)
    rows = []
    for start in range(0, len(peak), window):
        part = slice(start, min(start + window, len(peak)))
        rows.append(
            {
                "start": start,
                "stop": part.stop,
                "torque_over": float((peak[part] > 1.0).mean()),
                "torque_peak": float(peak[part].max()),
                "zmp_out": float(outside[part].mean()),
                "single_support": float(single[part].mean()),
            }
        )
    return rows


def single_support_swings(schedule: np.ndarray) -> list[tuple[int, int, int]]:
    """``(foot, start, end)`` of each swing inside the clip (not touching its ends) on one
    foot while the others stand throughout (``schedule`` (T, feet), 1: stance)."""
    feet = schedule.shape[1]
    found = []
    for foot in range(feet):
        others = [j for j in range(feet) if j != foot]
        swing = np.concatenate([[False], schedule[:, foot] < 0.5, [False]])
        edges = np.flatnonzero(np.diff(swing.astype(int)))
        for start, end in zip(edges[::2], edges[1::2], strict=True):
            inside_clip = start > 0 and end < len(schedule)
            if inside_clip and bool((schedule[start:end, others] >= 0.5).all()):
                found.append((foot, int(start), int(end)))
    return found


def infeasible_swings(
    schedule: np.ndarray, zmp_outside: np.ndarray, peak: float, share: float = 0.0, share_zmp: float = 0.05
) -> list[tuple[int, int, int]]:
    """The ``single_support_swings`` whose ZMP distance outside the support
    (``zmp_outside`` (T,), nan: none) exceeds ``peak`` [m] on some frame, or exceeds
    ``share_zmp`` on at least ``share`` of its frames (``peak`` / ``share`` <= 0: that
    test is off)."""
    outside = np.nan_to_num(np.asarray(zmp_outside, dtype=float), nan=0.0)
    found = []
    for foot, start, end in single_support_swings(schedule):
        far = peak > 0.0 and outside[start:end].max() > peak
        often = share > 0.0 and (outside[start:end] > share_zmp).mean() >= share
        if far or often:
            found.append((foot, start, end))
    return found
