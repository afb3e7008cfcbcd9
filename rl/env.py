"""Batched motion-tracking environment on ``sim/`` (N MuJoCo worlds, stepped in turn).

Control 50 Hz / physics 200 Hz (the world's defaults). Reference State Initialisation at
a random frame; an episode ends on a fall (PBHC's gravity rule), at the end of the clip
(a time-out, bootstrapped), or when a body strays farther than ``theta`` from its
reference (the termination curriculum).

Actor observation (``actor_layout()``), per step, concatenated oldest history last:
``[dof_pos - default (23), dof_vel x 0.05 (23), root_ang_vel (pelvis frame) x 0.25 (3),
projected_gravity (3), last_action (23)]`` for the current step and the ``history - 1``
previous ones (newest first), then the phase ``t / T`` (1). Critic observation: the actor
observation, then the 24 reference body positions relative to the robot's pelvis in its
heading frame (72), the root linear velocity in the pelvis frame (3) and the randomised
physical parameters (8, ``WorldConfig.physical_parameters``; resampled at every episode
start when domain randomisation is on).

Action: joint-target offsets, ``q* = q_default + 0.25 clip(a, +-100)`` with the config
gains; in residual mode ``q* = q*_QP + residual_scale * a`` on top of the QP command
(feed-forward torque and impedance kept), the QP running once per control step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from motion import rotations
from motion.config import load_robot_config
from motion.format import RobotMotion
from motion.robot import default_robot
from rl import rewards as R
from sim.command import Command, State
from sim.randomization import DomainRandomization
from sim.world import World, WorldConfig

PROPRIO = 23 + 23 + 3 + 3 + 23
ACTION_SCALE, ACTION_CLIP, RESIDUAL_SCALE = 0.25, 100.0, 0.05
CRITIC_EXTRA = 72 + 3 + 8
UPPER_BODIES = ("waist_yaw_link", "waist_roll_link", "torso_link")


def actor_layout(history: int = 5) -> list[tuple[str, int]]:
    terms = [
        ("dof_pos", 23),
        ("dof_vel", 23),
        ("root_ang_vel", 3),
        ("projected_gravity", 3),
        ("last_action", 23),
    ]
    out = []
    for h in range(history):
        out += [(f"{name}[t-{h}]", size) for name, size in terms]
    return out + [("phase", 1)]


@dataclass
class EnvConfig:
    num_envs: int = 8
    history: int = 5
    action_scale: float = ACTION_SCALE
    action_clip: float = ACTION_CLIP
    residual: bool = False
    residual_scale: float = RESIDUAL_SCALE
    rsi: bool = True
    domain_randomization: DomainRandomization | None = None
    resample_dr: bool = True  # draw new physical parameters at every episode start
    sigma_fixed: bool = False
    body_pos_frame: str = "world"  # rl.rewards.BODY_POS_FRAMES: PBHC's world frame, or root-relative
    seed: int = 0
    extra: dict = field(default_factory=dict)


def proprioception(state: State, last_action: np.ndarray, default_dof_pos: np.ndarray) -> np.ndarray:
    """One step of the actor's proprioception (``PROPRIO`` floats; layout in the module doc)."""
    return np.concatenate(
        [
            state.dof_pos - default_dof_pos,
            0.05 * state.dof_vel,
            0.25 * state.root_ang_vel_local,
            state.projected_gravity,
            last_action,
        ]
    )


def _rot_angle(q_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Angle [rad] of the rotation between unit quaternions (wxyz), elementwise."""
    rel = rotations.multiply(rotations.conjugate(q_ref), q)
    return 2.0 * np.arctan2(np.linalg.norm(rel[..., 1:], axis=-1), np.abs(rel[..., 0]))


def _ang_vel(q_now: np.ndarray, q_prev: np.ndarray, dt: float) -> np.ndarray:
    """World-frame angular velocity from two orientations (wxyz) one ``dt`` apart."""
    return rotations.log(rotations.multiply(q_now, rotations.conjugate(q_prev))) / dt


class TrackingEnv:
    """``step(actions) -> (obs, critic_obs, rewards (N, K), dones, infos)``; K = len(TERM_NAMES)."""

    def __init__(self, motion: RobotMotion, config: EnvConfig | None = None):
        self.config = c = config or EnvConfig()
        self.cfg = load_robot_config()
        self.rng = np.random.default_rng(c.seed)
        self.robot = default_robot()
        dr = c.domain_randomization
        self.world_configs = [
            dr.sample(self.rng, motion.duration) if dr else WorldConfig() for _ in range(c.num_envs)
        ]
        self.worlds = [World(world_config=wc) for wc in self.world_configs]
        self.dt = self.worlds[0].control_dt
        self.ref = motion.resample(self.worlds[0].control_hz)
        self.T = self.ref.num_frames
        self._precompute_reference()
        self.num_terms = len(R.TERM_NAMES)
        self.obs_dim = PROPRIO * c.history + 1
        self.critic_dim = self.obs_dim + CRITIC_EXTRA
        self.sigma = R.AdaptiveSigma(fixed=c.sigma_fixed)
        self.curricula = R.Curricula()
        self.limits = {
            "dof_lower": self.cfg.dof_lower,
            "dof_upper": self.cfg.dof_upper,
            "velocity": self.cfg.velocity_limit,
            "effort": self.cfg.effort_limit,
        }
        n = c.num_envs
        self.frame = np.zeros(n, dtype=int)
        self.episode_steps = np.zeros(n, dtype=int)
        self.last_action = np.zeros((n, 23))
        self.air_time = np.zeros((n, 2))  # seconds since each foot last carried load
        self.last_contact = np.ones((n, 2), dtype=bool)
        self.history = np.zeros((n, c.history, PROPRIO))
        self.prev_body_pos = np.zeros((n, 24, 3))
        self.prev_body_quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 24, 1))
        self.states: list[State] = [None] * n  # type: ignore[list-item]
        self.physical = np.array([list(wc.physical_parameters().values()) for wc in self.world_configs])
        self.qp = None
        if c.residual:
            from wbc.controller import QPConfig, QPController

            # daqp: the fastest backend here, and a failing solve returns at once (measured)
            self.qp = [QPController(QPConfig(backend="daqp")) for _ in range(n)]

    # ------------------------------------------------------------------ reference
    def _precompute_reference(self) -> None:
        ref, robot = self.ref, self.robot
        bodies = self.cfg.metric_bodies
        pos, rot = robot.body_poses(ref.root_pos, ref.root_quat, ref.dof_pos, bodies)
        quat = rotations.xyzw_to_wxyz(Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat())
        self.ref_body_pos, self.ref_body_quat = pos, quat.reshape(*rot.shape[:2], 4)
        self.ref_body_vel = np.gradient(pos, self.dt, axis=0) if self.T > 1 else np.zeros_like(pos)
        ang = np.zeros_like(pos)
        if self.T > 1:
            ang[1:] = _ang_vel(self.ref_body_quat[1:], self.ref_body_quat[:-1], self.dt)
            ang[0] = ang[1]
        self.ref_body_ang_vel = ang
        self.ref_dof_vel = ref.dof_vel
        self.upper = np.array([b in UPPER_BODIES or "shoulder" in b or "elbow" in b for b in bodies])
        self.lower = ~self.upper
        self.feet = np.array([b in self.cfg.feet_bodies for b in bodies])
        self.body_ids = [self.worlds[0].model.body(b).id for b in bodies]

    # ------------------------------------------------------------------ episodes
    def _reset_env(self, i: int) -> None:
        ref = self.ref
        k = int(self.rng.integers(0, max(self.T - 2, 1))) if self.config.rsi else 0
        world = self.worlds[i]
        dr = self.config.domain_randomization
        if dr is not None and self.config.resample_dr:
            self.world_configs[i] = dr.sample(self.rng, self.ref.duration)
            world.set_physical(self.world_configs[i])
            self.physical[i] = list(self.world_configs[i].physical_parameters().values())
        state = world.reset(
            ref.root_pos[k],
            ref.root_quat[k],
            ref.dof_pos[k],
            ref.root_lin_vel[k],
            ref.root_ang_vel[k],
            ref.dof_vel[k],
        )
        self.frame[i], self.episode_steps[i] = k, 0
        self.last_action[i] = 0.0
        self.air_time[i], self.last_contact[i] = 0.0, True
        self.states[i] = state
        self.prev_body_pos[i] = world.data.xpos[self.body_ids]
        self.prev_body_quat[i] = world.data.xquat[self.body_ids]
        self.history[i] = self._proprio(i)[None]
        if self.qp is not None:
            self.qp[i].reset(ref, state, start_frame=k)

    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        for i in range(self.config.num_envs):
            self._reset_env(i)
        return self._observations()

    # ------------------------------------------------------------------ observations
    def _proprio(self, i: int) -> np.ndarray:
        return proprioception(self.states[i], self.last_action[i], self.cfg.default_dof_pos)

    def _critic_extra(self) -> np.ndarray:
        """(N, CRITIC_EXTRA): reference bodies in the robot's heading frame, pelvis-frame
        linear velocity, randomised physical parameters."""
        root_pos = np.stack([s.root_pos for s in self.states])
        root_quat = np.stack([s.root_quat for s in self.states])
        lin_world = np.stack([s.root_lin_vel for s in self.states])
        k = np.minimum(self.frame, self.T - 1)
        heading = rotations.from_axis_angle(np.array([0.0, 0.0, 1.0]), rotations.yaw(root_quat))
        rel = self.ref_body_pos[k] - root_pos[:, None]
        rel = rotations.rotate_inverse(np.repeat(heading[:, None], rel.shape[1], axis=1), rel)
        lin = rotations.rotate_inverse(root_quat, lin_world)
        return np.concatenate([rel.reshape(len(k), -1), lin, self.physical], axis=1)

    def _observations(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.config.num_envs
        phase = (self.frame / max(self.T - 1, 1))[:, None]
        obs = np.concatenate([self.history.reshape(n, -1), phase], axis=1)
        critic = np.concatenate([obs, self._critic_extra()], axis=1)
        return obs.astype(np.float32), critic.astype(np.float32)

    # ------------------------------------------------------------------ step
    def _command(self, i: int, action: np.ndarray) -> Command:
        a = np.clip(action, -self.config.action_clip, self.config.action_clip)
        if self.qp is not None:
            base = self.qp[i].act(self.states[i], self.frame[i] * self.dt)
            base.q = base.q + self.config.residual_scale * a
            return base
        return Command.position(
            self.cfg.default_dof_pos + self.config.action_scale * a, self.cfg.kp, self.cfg.kd
        )

    def step(self, actions: np.ndarray):
        n = self.config.num_envs
        s = {k: [] for k in ("body_pos", "body_quat", "dof_pos", "dof_vel", "torque", "foot_contact",
                             "foot_force", "foot_force_xyz", "collisions", "fell")}  # fmt: skip
        for i in range(n):
            world = self.worlds[i]
            state = world.step(self._command(i, actions[i]))
            self.states[i] = state
            s["body_pos"].append(world.data.xpos[self.body_ids])
            s["body_quat"].append(world.data.xquat[self.body_ids])
            s["dof_pos"].append(state.dof_pos)
            s["dof_vel"].append(state.dof_vel)
            s["torque"].append(world.last_torque)
            s["foot_contact"].append(state.foot_contact)
            s["foot_force"].append(state.foot_force)
            forces, collisions = world.floor_contact_forces()
            s["foot_force_xyz"].append(forces)
            s["collisions"].append(collisions)
            s["fell"].append(world.has_fallen(state))
        s = {k: np.array(v) for k, v in s.items()}
        s["body_vel"] = (s["body_pos"] - self.prev_body_pos) / self.dt
        s["body_ang_vel"] = _ang_vel(s["body_quat"], self.prev_body_quat, self.dt)
        s["foot_vel_xy"] = s["body_vel"][:, self.feet, :2]
        self.prev_body_pos, self.prev_body_quat = s["body_pos"].copy(), s["body_quat"].copy()
        # legged_gym's air time: contact filtered over two steps, rewarded at first contact
        contact = s["foot_contact"] | self.last_contact
        self.air_time += self.dt
        s["touchdown"] = (contact & (self.air_time > self.dt)).astype(float)
        s["air_time"] = self.air_time.copy()
        self.air_time[contact] = 0.0
        self.last_contact = s["foot_contact"].copy()
        self.frame += 1
        self.episode_steps += 1
        k = np.minimum(self.frame, self.T - 1)
        s.update(
            ref_body_pos=self.ref_body_pos[k],
            ref_body_vel=self.ref_body_vel[k],
            ref_body_ang_vel=self.ref_body_ang_vel[k],
            ref_dof_pos=self.ref.dof_pos[k],
            ref_dof_vel=self.ref_dof_vel[k],
            ref_contact=(self.ref.contact_mask[k] >= 0.5).astype(float),
            action=np.asarray(actions, dtype=float),
            last_action=self.last_action.copy(),
            body_rot_angle=_rot_angle(self.ref_body_quat[k], s["body_quat"]),
        )
        far = np.linalg.norm(s["body_pos"] - s["ref_body_pos"], axis=-1).max(axis=1) > self.curricula.theta
        time_out = self.frame >= self.T - 1
        terminated = (s["fell"] | far) & ~time_out
        s["terminated"] = terminated
        errors = R.tracking_errors(s, self.upper, self.lower, self.feet, self.config.body_pos_frame)
        raw_penalties = R.penalties(s, self.limits)
        rewards = R.reward_vector(errors, raw_penalties, self.sigma, self.curricula.alpha, self.dt)
        self.sigma.update({name: float(e.mean()) for name, e in errors.items()})  # online, every step
        self.last_action = np.asarray(actions, dtype=float).copy()
        for i in range(n):
            self.history[i] = np.roll(self.history[i], 1, axis=0)
            self.history[i, 0] = self._proprio(i)
        dones = terminated | time_out
        terminal_critic = self._observations()[1][time_out] if time_out.any() else None
        infos = {
            "terminal_critic_obs": terminal_critic,
            "time_outs": time_out.copy(),
            "episode_steps": self.episode_steps.copy(),
            "errors": {k: float(v.mean()) for k, v in errors.items()},
            "penalties": {k: float(v.mean()) for k, v in raw_penalties.items()},
            "fell": s["fell"].copy(),
        }
        for i in np.flatnonzero(dones):
            self._reset_env(i)
        obs, critic = self._observations()
        return obs, critic, rewards.astype(np.float32), dones, infos
