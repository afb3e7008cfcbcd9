"""The QP as a teacher: its commands written in the policy's action space, and DAgger.

A policy acts through a position PD, ``tau = kp (q_default + s a - q) - kd dq`` (``s`` the
action scale). The QP commands an impedance around its own prediction,
``tau_QP = kp' (q' - q) + kd' (dq' - dq) + tau_ff``. At the labelled state both give the same
joint torque when

    a = (q - q_default + (tau_QP + kd dq) / kp) / s,

which is the label (``action_for_command``). Over the control period the two differ (the
state moves between the physics substeps); executed as a PD target, the labels keep
Horse-stance_pose and Hooks_punch up as the QP does (``docs/teacher.md``).

DAgger (Ross et al. 2011): roll out a mix of teacher and student, label every visited
state with the teacher's action, aggregate, regress the student on all labels so far.
``DaggerDataset`` holds the aggregate; ``clone_step`` is one regression pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sim.command import Command


def command_torque(command: Command, dof_pos: np.ndarray, dof_vel: np.ndarray) -> np.ndarray:
    """The joint torque ``command`` asks for at the measured state, before the motor's clip."""
    return command.kp * (command.q - dof_pos) + command.kd * (command.dq - dof_vel) + command.tau


def action_for_command(
    command: Command,
    dof_pos: np.ndarray,
    dof_vel: np.ndarray,
    default_dof_pos: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    action_scale: float,
) -> np.ndarray:
    """``command`` (any impedance + feed-forward) as the policy's action at this state: the
    action whose PD target ``q_default + s a`` (target velocity 0, gains kp, kd) gives the
    joint torque ``command`` asks for at ``(dof_pos, dof_vel)``."""
    tau = command_torque(command, dof_pos, dof_vel)
    target = dof_pos + (tau + kd * dof_vel) / kp
    return (target - default_dof_pos) / action_scale


@dataclass
class TeacherConfig:
    """DAgger from the QP, then the hand-over to PPO."""

    minutes: float = 20.0  # wall time of the DAgger stage (the rest of the budget is PPO)
    max_samples: int | None = None  # or a label budget (whichever ends first)
    mix_samples: int = 60_000  # labels over which the teacher's share falls from 1 to min_share
    min_share: float = 0.0  # the teacher's share after that
    batch_size: int = 512
    grad_steps: int = 40  # regression steps per DAgger iteration, on the aggregate (~1 s here)
    lr: float = 1e-3
    explore_std: float = 0.0  # Gaussian noise on every executed action (DART), action units
    average: float = 0.995  # Polyak average of the actor over regression steps: rolled out, handed over
    bc_coef: float = 0.0  # >0: PPO keeps the teacher's labels and adds bc_coef * MSE (kickstarting)
    # >0: PPO's actor loss adds anchor_coef * MSE to DAgger's aggregate as DAgger left it (no new labels)
    anchor_coef: float = 0.0
    ppo_std: float = 0.3  # the Gaussian's std (action units) when PPO takes over
    # PPO's first learning rate after the hand-over, and the floor of its KL-adaptive rate.
    # Adam's first steps move every weight by about the rate: at 1e-4 one step moved the
    # cloned actor by a KL of 0.3 at std 0.3; the adaptive rate then settled near 4e-7
    # for the desired KL of 0.01 (Horse-stance_pose, docs/teacher.md)
    ppo_lr: float = 1e-6
    ppo_min_lr: float = 1e-8
    critic_warmup: int = 20  # PPO iterations that move only the critic, the cloned actor held
    capacity: int = 400_000  # most labels kept (oldest dropped first)


class DaggerDataset:
    """The aggregated (observation, teacher action) pairs, raw (not normalised)."""

    def __init__(self, obs_dim: int, action_dim: int, capacity: int):
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, action_dim), dtype=np.float32)
        self.capacity, self.size, self.head, self.total = capacity, 0, 0, 0

    def add(self, obs: np.ndarray, actions: np.ndarray) -> None:
        idx = (self.head + np.arange(len(obs))) % self.capacity
        self.obs[idx], self.actions[idx] = obs, actions
        self.head = int((self.head + len(obs)) % self.capacity)
        self.size = min(self.size + len(obs), self.capacity)
        self.total += len(obs)

    def sample(self, rng: np.random.Generator, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        idx = rng.integers(0, self.size, size=n)
        return torch.from_numpy(self.obs[idx]), torch.from_numpy(self.actions[idx])


def clone_step(
    model,
    optimizer: torch.optim.Optimizer,
    data: DaggerDataset,
    rng: np.random.Generator,
    config: TeacherConfig,
    learner: torch.nn.Module | None = None,
) -> float:
    """``grad_steps`` regression steps on the aggregate; mean MSE. With a ``learner`` (a
    copy of ``model.actor`` that the optimiser owns), the steps move the learner and
    ``model.actor`` follows as its Polyak average (``config.average``)."""
    net = learner if learner is not None else model.actor
    total = 0.0
    for _ in range(config.grad_steps):
        obs, target = data.sample(rng, config.batch_size)
        loss = torch.mean((net(model.obs_norm(obs)) - target) ** 2)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        optimizer.step()
        if learner is not None:
            with torch.no_grad():
                for avg, p in zip(model.actor.parameters(), learner.parameters(), strict=True):
                    avg.lerp_(p, 1.0 - config.average)
        total += float(loss.detach())
    return total / config.grad_steps


def teacher_share(labels_so_far: int, mix_samples: int, floor: float = 0.0) -> float:
    """DAgger's beta: the probability that the teacher's action is executed, falling
    linearly from 1 to ``floor`` over ``mix_samples`` labels."""
    if mix_samples <= 0:
        return floor
    return float(max(floor, 1.0 - (1.0 - floor) * labels_so_far / mix_samples))


class LabelledQP:
    """A Controller that executes the QP's labels as the policy would: each step the QP's
    command becomes ``action_for_command`` and is applied as the policy's PD target.
    This is what DAgger's regression targets do on the robot (``--controller teacher``)."""

    def __init__(self, qp):
        from robot.config import load_robot_config

        cfg = load_robot_config()
        self.qp, self.name = qp, "teacher"
        self.default, self.kp, self.kd = cfg.default_dof_pos, cfg.kp, cfg.kd

    def reset(self, motion, state) -> None:
        self.qp.reset(motion, state)
        self.stats = self.qp.stats

    def act(self, state, t: float) -> Command:
        from rl.spaces import ACTION_SCALE

        command = self.qp.act(state, t)
        action = action_for_command(
            command, state.dof_pos, state.dof_vel, self.default, self.kp, self.kd, ACTION_SCALE
        )
        return Command.position(self.default + ACTION_SCALE * action, self.kp, self.kd)
