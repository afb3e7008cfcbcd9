"""``Controller`` protocol, ``Trajectory`` and ``rollout(controller, motion, seed)``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from tqdm import tqdm

from motion.format import RobotMotion
from sim.command import Command, CommandError, State
from sim.world import World, WorldConfig


class Controller(Protocol):
    """Anything that turns the measured state into a G1 low-level command.

    ``reset`` receives the reference already resampled to the control rate and the
    initial state; ``act`` is called once per control step with the time ``t`` [s] of
    the state since the start of the clip.
    """

    def reset(self, motion: RobotMotion, state: State) -> None: ...

    def act(self, state: State, t: float) -> Command: ...


@dataclass
class Trajectory:
    """What a rollout recorded, shaped as a RobotMotion so metrics compare two motions.

    ``achieved`` holds one frame per control step that the robot survived (frame 0 is the
    initial state); ``reference`` is the clip it tracked, at the control rate.
    ``fell`` is True when the rollout ended early on a fall; ``elr`` is the
    episode-length ratio, survived frames over reference frames.
    """

    achieved: RobotMotion
    reference: RobotMotion
    fell: bool
    dof_vel: np.ndarray
    torque: np.ndarray
    foot_force: np.ndarray
    seed: int = 0
    stats: dict = field(default_factory=dict)
    error: str = ""  # why the rollout stopped before the clip's end, if not a fall (a bad command)

    @property
    def elr(self) -> float:
        return self.achieved.num_frames / self.reference.num_frames


BENCH_INIT_NOISE = 0.02  # [rad] the bench's and track's per-seed initial joint perturbation


def initial_dof_noise(seed: int, scale: float, num_dof: int) -> np.ndarray:
    """The joint-position perturbation a rollout with ``seed`` starts from: uniform in
    +-``scale`` rad per joint."""
    return np.random.default_rng(seed).uniform(-scale, scale, size=num_dof)


def rollout(
    controller: Controller,
    motion: RobotMotion,
    seed: int = 0,
    world: World | None = None,
    world_config: WorldConfig | None = None,
    init_dof_noise: float = 0.0,
    progress: bool = False,
) -> Trajectory:
    """Track ``motion`` from its first frame until its end or a fall.

    The world starts in the reference's first frame (with its velocities); ``seed``
    draws a uniform joint-position perturbation of +-``init_dof_noise`` rad, and seeds
    the controller if it accepts one. The frame in which the robot is found fallen is
    not recorded: metrics are computed over frames before the fall, as PBHC does.
    """
    world = world or World(world_config=world_config)
    reference = motion.resample(world.control_hz)
    noise = initial_dof_noise(seed, init_dof_noise, reference.dof_pos.shape[1])
    state = world.reset(
        reference.root_pos[0],
        reference.root_quat[0],
        reference.dof_pos[0] + noise,
        reference.root_lin_vel[0],
        reference.root_ang_vel[0],
        reference.dof_vel[0],
    )
    if hasattr(controller, "seed"):
        controller.seed(seed)
    controller.reset(reference, state)

    states: list[State] = [state]
    torques = [np.zeros(world.config.num_dof)]
    fell, error = False, ""
    steps = range(reference.num_frames - 1)
    for k in tqdm(steps, desc=f"{motion.name} seed {seed}", disable=not progress, leave=False):
        try:  # a bad command (NaN, wrong shape, negative gain) ends the rollout before MuJoCo sees it
            state = world.step(controller.act(state, k * world.control_dt))
        except CommandError as exc:
            error = f"control step {k} (t = {k * world.control_dt:.2f} s): {exc}"
            break
        if world.has_fallen(state):
            fell = True
            break
        states.append(state)
        torques.append(world.last_torque.copy())

    achieved = RobotMotion(
        fps=float(world.control_hz),
        root_pos=np.array([s.root_pos for s in states]),
        root_quat=np.array([s.root_quat for s in states]),
        dof_pos=np.array([s.dof_pos for s in states]),
        contact_mask=np.array([s.foot_contact for s in states], dtype=float),
        name=f"{motion.name} (achieved)",
    )
    stats = dict(getattr(controller, "stats", {}) or {})
    stats["bad_commands"] = int(bool(error))
    return Trajectory(
        achieved=achieved,
        reference=reference,
        fell=fell,
        dof_vel=np.array([s.dof_vel for s in states]),
        torque=np.array(torques),
        foot_force=np.array([s.foot_force for s in states]),
        seed=seed,
        stats=stats,
        error=error,
    )
