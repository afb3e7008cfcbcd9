"""The QP's contact schedule: which feet carry force, and how much, at each control step.

From the reference: the motion's contact mask where the reference foot really stands
(slow and low), with the single-support swings no robot can perform as retargeted held
down. Against the measured state: a scheduled foot is constrained only once it has
landed, its force bound ramps up and down over ``transition_time``, and a lift-off waits
(up to ``max_liftoff_delay``) until the capture point is over the feet that stay.
"""

from __future__ import annotations

import numpy as np

from motion.contact import clean_stance, reference_stance
from motion.feasibility import check_feasibility, infeasible_swings
from motion.format import RobotMotion
from robot.model import RobotModel
from sim.command import State
from wbc.config import ContactConfig, ScheduleConfig
from wbc.dynamics import DynamicsState
from wbc.feet import Feet
from wbc.reference import Reference


class ContactSchedule:
    def __init__(self, config: ScheduleConfig, contacts: ContactConfig, feet: Feet, support_margin: float):
        self.config, self.contacts, self.feet = config, contacts, feet
        self.support_margin = support_margin

    def plan(self, motion: RobotMotion, ref: Reference, robot: RobotModel) -> None:
        """The stance per frame and foot for ``motion`` (``stance`` (T, feet), 1.0: down),
        ``reference_stance`` before the skips, and the ``skipped_swings``."""
        self.stance = self._reference_stance(motion, ref)
        self.reference_stance = self.stance >= 0.5
        self.skipped_swings = self._infeasible_swings(motion, robot)
        for foot, start, end in self.skipped_swings:
            self.stance[start:end, foot] = 1.0

    def _reference_stance(self, motion: RobotMotion, ref: Reference) -> np.ndarray:
        """The motion's mask, where the reference foot really stands. Retargeted human clips
        mark steps and shuffles as contact (PBHC's masks hold 0.5 for uncertain frames), so
        a foot is scheduled only where the mask is not 0 and the reference foot is slow and
        low (``motion.contact.stance_mask``)."""
        cfg = self.config
        if not cfg.kinematic_schedule:
            return (motion.contact_mask >= 0.5).astype(float)
        feet = np.stack([ref.frames[f][0] for f in self.feet.frames], axis=1)
        sole = -self.feet.corners[0][0, 2]
        stance = reference_stance(
            feet, motion.contact_mask, sole, motion.fps, cfg.stance_max_speed, cfg.stance_max_height
        )
        if cfg.clean_schedule:
            stance, _ = clean_stance(
                stance, motion.contact_mask, feet[..., 2] - sole, ref.com[:, 2], motion.fps
            )
        return stance.astype(float)

    def _infeasible_swings(self, motion: RobotMotion, robot: RobotModel) -> list[tuple[int, int, int]]:
        """``infeasible_swings`` on the reference's own ZMP (``motion.feasibility``). None for
        a reference ``kungfubot motion optimize`` made dynamically feasible: its swings are the
        plan's, and the rule's accelerations (a 5-point stencil) smear the plan's touch-down
        impulses into the frames before them (docs/optimize.md)."""
        cfg = self.config
        if cfg.skip_swing_zmp <= 0.0 and cfg.skip_swing_share <= 0.0:
            return []
        if motion.meta.get("dynamically_feasible"):
            return []
        outside = check_feasibility(motion, robot).zmp_outside_m
        return infeasible_swings(
            self.stance, outside, cfg.skip_swing_zmp, cfg.skip_swing_share, cfg.skip_swing_share_zmp
        )

    def reset(self, start_frame: int, dt: float, stats: dict) -> None:
        self.dt, self.stats = dt, stats
        self.level = np.array(
            [1.0 if self.stance[start_frame, k] >= 0.5 else 0.0 for k in range(len(self.feet))]
        )
        self.ramp_frames = max(int(round(self.contacts.transition_time / dt)), 1)
        self._liftoff_wait = np.zeros(len(self.feet), dtype=int)
        self.stepping = False  # a foot swings or its lift-off waits

    def levels(self, state: State, k: int, dyn: DynamicsState) -> np.ndarray:
        """Per foot force-bound level in [0, 1] at control step ``k``."""
        mask = self.stance
        last = len(mask) - 1
        k = min(k, last)
        levels = np.zeros(len(self.feet))
        waited = False
        for i in range(len(self.feet)):
            scheduled = mask[k, i] >= 0.5
            delayed = False
            if not scheduled and self.level[i] > 0.0:
                others = [j for j in range(len(self.feet)) if j != i and self.level[j] > 0.0]
                waiting = self._liftoff_wait[i] * self.dt < self.config.max_liftoff_delay
                if (
                    others
                    and waiting
                    and not self.feet.over_support(
                        dyn, others, self.support_margin, self.config.liftoff_capture_point
                    )
                ):
                    delayed = True
                    self._liftoff_wait[i] += 1
                    waited = True
                    self.stats["liftoff_delay_steps"] += 1
            if not (scheduled or delayed):
                self.level[i] = 0.0
                continue
            if scheduled:
                self._liftoff_wait[i] = 0
            landed = (
                state.foot_contact[i]
                or self.feet.corner_heights(dyn, i).min() < self.contacts.touchdown_height
            )
            if not landed and self.level[i] == 0.0:
                continue  # scheduled but still in the air: keep swinging towards the ground
            self.level[i] = min(1.0, self.level[i] + 1.0 / self.ramp_frames)
            if delayed:
                levels[i] = self.level[i]
                continue
            ahead = mask[k : min(k + self.ramp_frames, last) + 1, i] < 0.5
            until_liftoff = int(np.argmax(ahead)) if ahead.any() else self.ramp_frames
            levels[i] = min(self.level[i], max(until_liftoff, 1) / self.ramp_frames)
        self.stepping = waited or bool((levels <= 0.0).any())
        return levels
