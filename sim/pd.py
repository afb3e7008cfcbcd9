"""PD replay: drive every joint to the reference with the config's gains."""

from __future__ import annotations

import numpy as np

from motion.format import RobotMotion
from robot.config import load_robot_config
from sim.command import Command, State


class PDReplay:
    """Targets the reference one control step ahead (where the joint should be when the
    command's period ends), with the reference joint velocity as the damping target."""

    name = "pd"

    def __init__(self):
        cfg = load_robot_config()
        self.kp, self.kd = cfg.kp, cfg.kd
        self.reference: RobotMotion | None = None

    def reset(self, motion: RobotMotion, state: State) -> None:
        self.reference = motion
        self._dof_vel = motion.dof_vel

    def act(self, state: State, t: float) -> Command:
        ref = self.reference
        k = min(int(round(t * ref.fps)) + 1, ref.num_frames - 1)
        return Command(
            q=ref.dof_pos[k].copy(),
            dq=self._dof_vel[k].copy(),
            kp=self.kp,
            kd=self.kd,
            tau=np.zeros_like(self.kp),
        )
