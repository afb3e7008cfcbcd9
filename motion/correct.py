"""Contact-aware correction of a robot motion (paper Eq. 3) and start/end transitions.

Height correction: in every frame with a foot in contact, the root is shifted down by the
height of the lowest sole point, ``psi_z <- psi_z - min_v p_z^v`` (v over the sole corners
of the feet's collision boxes, by FK), so the contact foot touches z = 0 instead of floating
or sinking. Between contact frames the shift is interpolated, so flight phases keep
their height above the ground. The shift is then smoothed with a zero-phase (forward and
backward) exponential moving average of factor ``alpha`` to remove the jitter it adds.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from motion.format import RobotMotion
from robot import rotations, support
from robot.model import RobotModel, default_robot
from robot.support import sole_points


@dataclass
class CorrectionReport:
    shift_mm_mean: float
    shift_mm_max: float
    contact_frames: int


def lowest_sole_height(motion: RobotMotion, robot: RobotModel | None = None) -> np.ndarray:
    """Per frame and foot, the height of the lowest sole corner (T, 2)."""
    robot = robot or default_robot()
    corners = sole_points(robot)
    pos, rot = robot.body_poses(motion.root_pos, motion.root_quat, motion.dof_pos, robot.config.feet_bodies)
    heights = np.empty((motion.num_frames, len(robot.config.feet_bodies)))
    for k, body in enumerate(robot.config.feet_bodies):
        heights[:, k] = support.world_corners(corners[body], pos[:, k], rot[:, k])[..., 2].min(axis=1)
    return heights


def ema_zero_phase(x: np.ndarray, alpha: float) -> np.ndarray:
    """Forward-backward EMA, ``y_t = alpha y_{t-1} + (1 - alpha) x_t`` each way (no lag)."""
    if alpha <= 0.0 or len(x) < 2:
        return x.copy()

    def one_way(v):
        out = np.empty_like(v)
        out[0] = v[0]
        for t in range(1, len(v)):
            out[t] = alpha * out[t - 1] + (1.0 - alpha) * v[t]
        return out

    return one_way(one_way(x)[::-1])[::-1]


def correct_height(
    motion: RobotMotion, alpha: float = 0.5, robot: RobotModel | None = None
) -> tuple[RobotMotion, CorrectionReport]:
    """Eq. 3 on the frames whose contact mask is set, interpolated elsewhere, EMA-smoothed."""
    robot = robot or default_robot()
    low = lowest_sole_height(motion, robot)
    contact = motion.contact_mask >= 0.5
    frames = np.flatnonzero(contact.any(axis=1))
    if len(frames) == 0:
        return replace(motion), CorrectionReport(0.0, 0.0, 0)
    # shift = the lowest sole point among the feet in contact
    shift_at = np.array([low[t][contact[t]].min() for t in frames])
    shift = np.interp(np.arange(motion.num_frames), frames, shift_at)
    shift = ema_zero_phase(shift, alpha)
    root = motion.root_pos.copy()
    root[:, 2] -= shift
    report = CorrectionReport(
        float(1000 * np.abs(shift).mean()), float(1000 * np.abs(shift).max()), len(frames)
    )
    return replace(motion, root_pos=root, contact_wrench=None), report


def add_transitions(
    motion: RobotMotion, seconds: float = 1.0, robot: RobotModel | None = None
) -> RobotMotion:
    """Linear blends from the default standing pose into the first frame and back out of the
    last one, as PBHC does; the root keeps its xy and yaw, its height blends from the
    default stance height."""
    if seconds <= 0:
        return motion
    robot = robot or default_robot()
    cfg = robot.config
    n = max(int(round(seconds * motion.fps)), 1)
    stand = RobotMotion(
        fps=motion.fps,
        root_pos=np.zeros((1, 3)),
        root_quat=np.array([[1.0, 0, 0, 0]]),
        dof_pos=cfg.default_dof_pos[None],
        contact_mask=np.ones((1, 2)),
    )
    stand_height = float(-lowest_sole_height(stand, robot).min())  # pelvis height with soles on z = 0

    def blend(frame: int, towards_default: np.ndarray) -> tuple:
        s = towards_default[:, None]
        yaw_quat = rotations.from_axis_angle(np.array([0, 0, 1.0]), rotations.yaw(motion.root_quat[frame]))
        root = np.repeat(motion.root_pos[frame][None], len(s), 0)
        root[:, 2] = (1 - s[:, 0]) * motion.root_pos[frame, 2] + s[:, 0] * stand_height
        quat = rotations.slerp(
            np.repeat(motion.root_quat[frame][None], len(s), 0), np.repeat(yaw_quat[None], len(s), 0), s[:, 0]
        )
        dof = (1 - s) * motion.dof_pos[frame] + s * cfg.default_dof_pos
        return root, quat, dof

    ramp_in = np.linspace(1.0, 0.0, n, endpoint=False)  # default -> first frame
    ramp_out = np.linspace(0.0, 1.0, n + 1)[1:]  # last frame -> default
    r_in, q_in, d_in = blend(0, ramp_in)
    r_out, q_out, d_out = blend(motion.num_frames - 1, ramp_out)
    ones = np.ones((n, 2))
    return replace(
        motion,
        root_pos=np.concatenate([r_in, motion.root_pos, r_out]),
        root_quat=np.concatenate([q_in, motion.root_quat, q_out]),
        dof_pos=np.concatenate([d_in, motion.dof_pos, d_out]),
        contact_mask=np.concatenate(
            [ones * motion.contact_mask[0], motion.contact_mask, ones * motion.contact_mask[-1]]
        ),
        meta={**motion.meta, "transition_frames": n},
        contact_wrench=None,
    )
