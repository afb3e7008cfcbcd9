"""The QP's tasks and their targets at each control step: posture (a standing leg only
damped with ``stance_leg_hold``), CoM (``wbc.balance``), pelvis and torso orientation,
hands relative to the pelvis (``hand_weight`` > 0), and the swing feet (anchored)."""

from __future__ import annotations

import numpy as np

from robot.model import RobotModel
from wbc.balance import Balance
from wbc.config import TaskConfig
from wbc.dynamics import DynamicsState
from wbc.feet import Feet
from wbc.reference import Reference
from wbc.tasks import (
    ComTask,
    FramePoseTask,
    OrientationTask,
    PostureTask,
    RelativePositionTask,
    Task,
)


class TrackingTasks:
    def __init__(self, robot: RobotModel, feet: Feet, config: TaskConfig, jv, jq):
        cfg, c = robot.config, config
        self.config, self.feet, self.jv, self.jq = config, feet, jv, jq
        self.pelvis = robot.frame_id(cfg.root_body)
        self.torso = robot.frame_id(cfg.torso_body)
        self.hands = [robot.frame_id(b) for b in cfg.hand_bodies] if c.hand_weight > 0 else []
        self.posture = PostureTask(jv, jq, c.posture_weight, c.posture_kp, num_joints=cfg.num_dof)
        self.posture.joint_weights[np.concatenate(feet.leg_joints)] = c.leg_posture_scale
        self.com = ComTask(c.com_weight, c.com_kp)
        self.pelvis_task = OrientationTask(self.pelvis, "pelvis", c.pelvis_weight, c.orientation_kp)
        self.torso_task = OrientationTask(self.torso, "torso", c.torso_weight, c.orientation_kp)
        self.swing = [
            FramePoseTask(f, f"swing_{i}", c.swing_weight, c.swing_kp) for i, f in enumerate(feet.frames)
        ]
        self.hand_tasks = [
            RelativePositionTask(f, self.pelvis, f"hand_{i}", c.hand_weight, c.hand_kp)
            for i, f in enumerate(self.hands)
        ]
        self.all: list[Task] = [
            self.posture,
            self.com,
            self.pelvis_task,
            self.torso_task,
            *self.swing,
            *self.hand_tasks,
        ]

    @property
    def frames(self) -> list[int]:
        """The frames the reference must carry, and the dynamics must update."""
        return [*self.feet.frames, self.pelvis, self.torso, *self.hands]

    def prepare(self, ref: Reference) -> None:
        self.ref = ref
        self._hand_refs = [ref.relative(f, self.pelvis) for f in self.hands]

    def update(
        self,
        k: int,
        levels: np.ndarray,
        dyn: DynamicsState,
        balance: Balance,
        stance: np.ndarray,
        stepping: bool,
    ) -> None:
        """Every task's target for control step ``k`` (clamped to the clip)."""
        ref = self.ref
        k = min(k, len(ref.q) - 1)
        balance.update_anchor(k, levels, dyn)
        anchor = balance.anchor
        p = self.posture.target
        p.pos = ref.q[k, self.jq]
        p.vel = ref.v[k, self.jv]
        p.acc = ref.a[k, self.jv]
        if self.config.stance_leg_hold:
            held = [self.feet.leg_joints[i] for i in range(len(self.feet)) if levels[i] > 0.0]
            if held:
                joints = np.concatenate(held)
                p.pos, p.vel, p.acc = p.pos.copy(), p.vel.copy(), p.acc.copy()
                p.pos[joints] = dyn.q[self.jq][joints]
                p.vel[joints] = 0.0
                p.acc[joints] = 0.0
        balance.com_target(k, levels, dyn, stance, stepping, self.com)
        for task, frame in ((self.pelvis_task, self.pelvis), (self.torso_task, self.torso)):
            pos, rot, vel, acc = ref.frames[frame]
            task.target.rot, task.target.vel, task.target.acc = rot[k], vel[k, 3:], acc[k, 3:]
        for task, (pos, vel, acc) in zip(self.hand_tasks, self._hand_refs, strict=True):
            task.target.pos, task.target.vel, task.target.acc = pos[k], vel[k], acc[k]
        for i, task in enumerate(self.swing):
            pos, rot, vel, acc = ref.frames[self.feet.frames[i]]
            task.target.pos, task.target.rot, task.target.vel, task.target.acc = (
                pos[k] + (anchor[0], anchor[1], 0.0),
                rot[k],
                vel[k],
                acc[k],
            )
            task.active = levels[i] == 0.0
