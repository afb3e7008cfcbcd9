"""Domain randomisation: sample a ``WorldConfig`` from the ranges of PBHC's Table 7.

Friction x U(0.2, 1.2) of the nominal floor friction, PD gains x U(0.9, 1.1), every link
mass x U(0.9, 1.1), pelvis CoM offset U(-0.05, 0.05) m in x/y and U(-0.01, 0.01) m in z,
a control delay of 0-2 physics substeps (0-10 ms at 200 Hz), a random joint torque of up to
0.05 x the effort limit redrawn every control step, and optional pushes (a velocity kick of
``push_velocity`` m/s to the pelvis every 5-10 s, applied as a 0.1 s force). Every entry
is switched off by ``None`` (``False`` for pushes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot.config import RobotConfig, load_robot_config
from sim.world import Push, WorldConfig


@dataclass
class DomainRandomization:
    friction: tuple[float, float] | None = (0.2, 1.2)
    gains: tuple[float, float] | None = (0.9, 1.1)
    link_mass: tuple[float, float] | None = (0.9, 1.1)
    base_com_xy: float | None = 0.05
    base_com_z: float | None = 0.01
    control_delay: tuple[int, int] | None = (0, 2)  # physics substeps, inclusive
    torque_perturbation: float | None = 0.05  # fraction of the effort limit
    pushes: bool = False
    push_velocity: float = 0.1
    push_interval: tuple[float, float] = (5.0, 10.0)
    push_duration: float = 0.1

    def sample(
        self, rng: np.random.Generator, duration: float, config: RobotConfig | None = None
    ) -> WorldConfig:
        config = config or load_robot_config()
        world = WorldConfig()
        if self.friction:
            world.friction_scale = float(rng.uniform(*self.friction))
        if self.gains:
            world.kp_scale = float(rng.uniform(*self.gains))
            world.kd_scale = float(rng.uniform(*self.gains))
        if self.link_mass:
            bodies = [b for b in config.metric_bodies]
            world.link_mass_scale = {b: float(rng.uniform(*self.link_mass)) for b in bodies}
        if self.base_com_xy or self.base_com_z:
            xy = self.base_com_xy or 0.0
            z = self.base_com_z or 0.0
            world.base_com_offset = (
                float(rng.uniform(-xy, xy)),
                float(rng.uniform(-xy, xy)),
                float(rng.uniform(-z, z)),
            )
        if self.control_delay:
            world.control_delay = int(rng.integers(self.control_delay[0], self.control_delay[1] + 1))
        if self.torque_perturbation:
            world.torque_perturbation = float(self.torque_perturbation)
        world.seed = int(rng.integers(2**31))
        world.pushes = self.sample_pushes(rng, duration) if self.pushes else []
        return world

    def sample_pushes(self, rng: np.random.Generator, duration: float, mass: float = 33.34) -> list[Push]:
        """Horizontal velocity kicks of ``push_velocity`` m/s, as forces of ``push_duration`` s."""
        pushes, t = [], float(rng.uniform(*self.push_interval))
        while t < duration:
            angle = rng.uniform(0, 2 * np.pi)
            force = mass * self.push_velocity / self.push_duration
            pushes.append(Push(t, self.push_duration, (force * np.cos(angle), force * np.sin(angle), 0.0)))
            t += float(rng.uniform(*self.push_interval))
        return pushes


def pushes_only(
    rng: np.random.Generator,
    duration: float,
    velocity: float = 0.1,
    interval: tuple[float, float] = (5.0, 10.0),
) -> WorldConfig:
    """The nominal world with PBHC-style random pushes (``velocity`` m/s every ``interval`` s)."""
    dr = DomainRandomization(pushes=True, push_velocity=velocity, push_interval=interval)
    return WorldConfig(pushes=dr.sample_pushes(rng, duration))
