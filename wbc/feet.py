"""The feet as the QP sees them: frames, sole corners, leg joints, and, per measured
state, where the corners are (computed once per state: the schedule, the balance rules,
the plan and the assembly all ask)."""

from __future__ import annotations

import numpy as np

from robot import support
from robot.config import GRAVITY
from robot.model import RobotModel
from wbc.dynamics import DynamicsState


def chain_joints(robot: RobotModel, frame_id: int) -> np.ndarray:
    """Config indices of the actuated joints between the floating base and a frame."""
    model = robot.model
    chain = {model.names[j] for j in model.supports[model.frames[frame_id].parentJoint]}
    return np.array([i for i, name in enumerate(robot.joint_names) if name in chain], dtype=int)


def pendulum_omega(com_height: float) -> float:
    """``w = sqrt(g / h)`` of the linear inverted pendulum, ``h`` at least 0.2 m."""
    return float(np.sqrt(GRAVITY / max(com_height, 0.2)))


class Feet:
    def __init__(self, robot: RobotModel, sole_margin: float):
        bodies = robot.config.feet_bodies
        self.frames = [robot.frame_id(b) for b in bodies]
        soles = support.sole_points(robot, margin=sole_margin)
        self.corners = [soles[body] for body in bodies]  # (4, 3) each, in the foot's frame
        self.sole_centres = [corners.mean(axis=0) for corners in self.corners]
        self.leg_joints = [chain_joints(robot, f) for f in self.frames]
        self._state: np.ndarray | None = None
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.frames)

    def _terms(self, dyn: DynamicsState, foot: int) -> tuple[np.ndarray, np.ndarray]:
        if self._state is not dyn.q:  # holding q keeps its id from being reused
            self._state, self._cache = dyn.q, {}
        terms = self._cache.get(foot)
        if terms is None:
            frame = self.frames[foot]
            rot, pos = dyn.frame_rotation(frame), dyn.frame_position(frame)
            terms = (
                support.world_corners(self.corners[foot], pos, rot),
                self.corners[foot] @ rot[2] + pos[2],
            )
            self._cache[foot] = terms
        return terms

    def corner_positions(self, dyn: DynamicsState, foot: int) -> np.ndarray:
        """World positions (4, 3) of a foot's sole corners."""
        return self._terms(dyn, foot)[0]

    def corner_heights(self, dyn: DynamicsState, foot: int) -> np.ndarray:
        return self._terms(dyn, foot)[1]

    def sole_centre(self, foot: int, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Horizontal position of a foot's sole centre from its frame pose; ``pos`` (..., 3)
        and ``rot`` (..., 3, 3) may carry a leading time axis."""
        return (pos + rot @ self.sole_centres[foot])[..., :2]

    def robot_sole(self, dyn: DynamicsState, foot: int) -> np.ndarray:
        frame = self.frames[foot]
        return self.sole_centre(foot, dyn.frame_position(frame), dyn.frame_rotation(frame))

    def support(self, dyn: DynamicsState, feet: list[int], margin: float) -> np.ndarray:
        """The support polygon of ``feet`` where they stand."""
        return support.support_polygon([self.corner_positions(dyn, i) for i in feet], margin)

    def over_support(self, dyn: DynamicsState, feet: list[int], margin: float, capture_point: bool) -> bool:
        """Whether the CoM (with ``capture_point``: the capture point ``c + c'/w``) is over
        the support of ``feet``."""
        point = dyn.com[:2]
        if capture_point:
            ground = min(self.corner_heights(dyn, i).min() for i in feet)
            point = point + dyn.com_vel[:2] / pendulum_omega(float(dyn.com[2]) - ground)
        return support.signed_distance(point, self.support(dyn, feet, margin)) <= 0.0
