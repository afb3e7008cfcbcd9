"""The CoM task's target and weight: the reference's CoM, moved by the balance rules.

* anchoring (``anchor_time`` > 0): the reference's world-frame targets shifted by the
  standing feet's low-passed offset from the reference's feet;
* centring (``com_centring``): in a double support that lasts through the preview, where
  the robot's soles stand away from the reference's, the target moves towards the middle
  of the robot's soles and the CoM weight rises;
* the ZMP-preview plan (``com_mpc``, ``wbc.com_mpc.ComPlanner``) sets the horizontal
  acceleration; without it (or where it fails) the target is projected into the support
  of the feet still standing a preview ahead (``com_in_support``).
"""

from __future__ import annotations

import numpy as np

from robot import support
from wbc.com_mpc import ComPlanner
from wbc.config import QPConfig
from wbc.dynamics import DynamicsState
from wbc.feet import Feet
from wbc.reference import Reference
from wbc.tasks import ComTask


class Balance:
    def __init__(self, config: QPConfig, feet: Feet):
        self.config, self.feet = config, feet
        plan = config.plan
        self.planner = ComPlanner(plan, config.contacts.touchdown_height, feet) if plan.com_mpc else None
        self.anchor = np.zeros(2)

    def prepare(self, ref: Reference, reference_stance: np.ndarray) -> None:
        """Once per motion: the reference's sole centres (T, feet, 2)."""
        self.ref, self.reference_stance = ref, reference_stance
        self.ref_soles = np.stack(
            [self.feet.sole_centre(i, *ref.frames[f][:2]) for i, f in enumerate(self.feet.frames)], axis=1
        )
        if self.planner is not None:
            self.planner.prepare(ref)

    def reset(self, dt: float, stats: dict) -> None:
        self.dt, self.stats = dt, stats
        self.preview_frames = max(int(round(self.config.balance.support_preview / dt)), 1)
        self.anchor = np.zeros(2)
        self._polygon_key: tuple | None = None
        self._polygon = np.zeros((0, 2))
        self._halfplanes = None
        if self.planner is not None:
            self.planner.reset(dt, stats)

    def update_anchor(self, k: int, levels: np.ndarray, dyn: DynamicsState) -> None:
        """Low-pass the anchor towards the mean offset of the robot's standing soles from
        the reference's. Only feet that stand in both count: a foot held down through a
        skipped swing, or while its lift-off waits, stands where the reference's moves."""
        anchor_time = self.config.balance.anchor_time
        if anchor_time <= 0.0:
            return
        standing = [i for i in range(len(self.feet)) if levels[i] > 0.0 and self.reference_stance[k, i]]
        if not standing:
            return
        offset = np.mean([self.feet.robot_sole(dyn, i) - self.ref_soles[k, i] for i in standing], axis=0)
        self.anchor += min(self.dt / anchor_time, 1.0) * (offset - self.anchor)

    def com_target(
        self,
        k: int,
        levels: np.ndarray,
        dyn: DynamicsState,
        stance: np.ndarray,
        stepping: bool,
        task: ComTask,
    ) -> None:
        """Set ``task``'s target and weight for control step ``k``."""
        cfg, ref = self.config, self.ref
        c = task.target
        c.pos, c.vel, c.acc = ref.com[k].copy(), ref.com_vel[k].copy(), ref.com_acc[k].copy()
        c.pos[:2] += self.anchor
        base_weight = cfg.plan.mpc_com_weight if self.planner is not None else cfg.tasks.com_weight
        task.weight = base_weight * (cfg.tasks.stepping_com_scale if stepping else 1.0)
        horizon = stance[k : k + self.preview_frames + 1] >= 0.5
        staying = [i for i in range(len(self.feet)) if levels[i] > 0.0 and horizon[:, i].all()]
        if cfg.balance.com_centring and len(staying) == len(self.feet):
            centred = self.centre(k, c, dyn)
            task.weight *= 1.0 + (cfg.balance.centring_com_scale - 1.0) * centred
        planned = self.planner is not None and self.planner.plan(k, levels, c, dyn, stance, self.anchor)
        if not planned and staying and cfg.balance.com_in_support:
            self._project(c, dyn, staying)

    def centre(self, k: int, target, dyn: DynamicsState) -> float:
        """Blend the target's horizontal part towards the middle of the robot's soles by how
        far they stand from the reference's; returns the blend in [0, 1]."""
        cfg = self.config.balance
        robot_soles = [self.feet.robot_sole(dyn, i) for i in range(len(self.feet))]
        error = max(
            float(np.hypot(*(ref_sole - robot_sole)))
            for ref_sole, robot_sole in zip(self.ref_soles[k] + self.anchor, robot_soles, strict=True)
        )
        span = max(cfg.centring_error_high - cfg.centring_error_low, 1e-9)
        centred = min(max((error - cfg.centring_error_low) / span, 0.0), 1.0)
        if centred > 0.0:
            kept = 1.0 - centred
            target.pos[:2] = kept * target.pos[:2] + centred * sum(robot_soles) / len(robot_soles)
            target.vel[:2] *= kept
            target.acc[:2] *= kept
        return centred

    def _project(self, target, dyn: DynamicsState, staying: list[int]) -> None:
        """Keep the target over the feet that will still stand a preview horizon ahead."""
        # stance feet do not move: rebuild the polygon when the set changes (or every 10 steps)
        key = tuple(staying)
        if self._polygon_key != key or self.stats["steps"] % 10 == 0:
            self._polygon = self.feet.support(dyn, staying, self.config.balance.support_margin)
            self._halfplanes = support.halfplanes(self._polygon)
            self._polygon_key = key
        c = target
        inside = self._halfplanes is not None and bool(
            np.all(self._halfplanes[0] @ c.pos[:2] <= self._halfplanes[1])
        )
        projected = c.pos[:2] if inside else support.project(c.pos[:2], self._polygon)
        if not inside and np.linalg.norm(projected - c.pos[:2]) > 1e-9:
            c.pos[:2] = projected
            c.vel[:2] = 0.0
            c.acc[:2] = 0.0
            self.stats["com_projected_steps"] += 1
