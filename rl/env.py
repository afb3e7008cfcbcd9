"""Batched motion-tracking environment on ``sim/``: N MuJoCo worlds in a
``sim.batch.WorldBatch``, stepped in one loop and read out as arrays, so the rewards,
terminations and observations are computed once for all worlds.

Control 50 Hz / physics 200 Hz (the world's defaults). Reference State Initialisation at
a random frame; an episode ends on a fall (PBHC's gravity rule), at the end of the clip
(a time-out, bootstrapped), or when a body strays farther than ``theta`` from its
reference (the termination curriculum).

Observations and actions: ``rl.spaces``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from motion.format import RobotMotion
from rl import rewards as R
from rl.sampling import AdaptiveSamplingConfig, StartSampler
from rl.spaces import (
    ACTION_CLIP,
    ACTION_SCALE,
    RESIDUAL_SCALE,
    actor_obs_layout,
    command_observation,
    critic_extra_size,
    proprio_size,
    proprioception,
)
from robot import rotations
from robot.config import load_robot_config
from robot.model import default_robot
from sim.batch import BatchState, WorldBatch
from sim.command import State
from sim.randomization import DomainRandomization
from sim.world import World, WorldConfig

UPPER_BODIES = ("waist_yaw_link", "waist_roll_link", "torso_link")


@dataclass
class EnvConfig:
    num_envs: int = 8
    history: int = 5
    action_scale: float = ACTION_SCALE
    action_clip: float = ACTION_CLIP
    residual: bool = False
    residual_scale: float = RESIDUAL_SCALE
    rsi: bool = True
    # where RSI starts episodes: None, uniformly (PBHC); else BeyondMimic's adaptive sampling
    adaptive_sampling: AdaptiveSamplingConfig | None = None
    domain_randomization: DomainRandomization | None = None
    resample_dr: bool = True  # draw new physical parameters at every episode start
    sigma: str = "adaptive"  # rl.rewards.SIGMA_SETTINGS: PBHC's adaptive sigma, or a fixed setting
    reward_off: tuple[str, ...] = ()  # reward terms (rl.rewards.TERM_NAMES) weighted 0, for ablations
    body_pos_frame: str = "world"  # rl.rewards.BODY_POS_FRAMES: PBHC's world frame, or root-relative
    penalty_alpha_max: float = 1.0  # the penalty curriculum's ceiling (PBHC: 1.0; rl.rewards.Curricula)
    actor_obs: str = "pbhc"  # ACTOR_OBS: PBHC's proprioception + phase, or with the reference
    teacher: bool = False  # a QP per world labels every visited state (``teacher_actions``)
    # the motion the teacher's QP tracks (a path or name; "": the env's own): e.g. the
    # dynamically feasible version of the clip (``kungfubot motion optimize``); same duration
    teacher_motion: str = ""
    # the physics engine of the worlds: "mujoco" (sim.batch, one mj_step loop on the host) or
    # "warp" (sim.warp_batch: MuJoCo Warp on ``device``, position control only)
    backend: str = "mujoco"
    device: str = "cpu"
    # with the warp backend's torch env (rl.torch_env): domain randomisation draws from this many
    # physical parameter sets sampled once (each episode start picks one)
    dr_bank: int = 1024
    seed: int = 0


def _rot_angle(q_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Angle [rad] of the rotation between unit quaternions (wxyz), elementwise."""
    rel = rotations.multiply(rotations.conjugate(q_ref), q)
    return 2.0 * np.arctan2(np.linalg.norm(rel[..., 1:], axis=-1), np.abs(rel[..., 0]))


def _ang_vel(q_now: np.ndarray, q_prev: np.ndarray, dt: float) -> np.ndarray:
    """World-frame angular velocity from two orientations (wxyz) one ``dt`` apart."""
    return rotations.log(rotations.multiply(q_now, rotations.conjugate(q_prev))) / dt


def reference_terms(ref: RobotMotion, robot, dt: float) -> dict[str, np.ndarray]:
    """What the env reads of the reference per frame (``ref`` at the control rate): the metric
    bodies' poses and velocities (world frame), joint and root velocities, and the body masks
    of the reward terms (``upper``, ``lower``, ``feet``)."""
    cfg = robot.config
    bodies, T = cfg.metric_bodies, ref.num_frames
    pos, rot = robot.body_poses(ref.root_pos, ref.root_quat, ref.dof_pos, bodies)
    quat = rotations.xyzw_to_wxyz(Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat()).reshape(
        *rot.shape[:2], 4
    )
    ang = np.zeros_like(pos)
    if T > 1:
        ang[1:] = _ang_vel(quat[1:], quat[:-1], dt)
        ang[0] = ang[1]
    upper = np.array([b in UPPER_BODIES or "shoulder" in b or "elbow" in b for b in bodies])
    return {
        "ref_body_pos": pos,
        "ref_body_quat": quat,
        "ref_body_vel": np.gradient(pos, dt, axis=0) if T > 1 else np.zeros_like(pos),
        "ref_body_ang_vel": ang,
        "ref_dof_vel": ref.dof_vel,  # RobotMotion derives velocities on every access: keep them
        "ref_root_lin_vel": ref.root_lin_vel,
        "ref_root_ang_vel": ref.root_ang_vel,
        "upper": upper,
        "lower": ~upper,
        "feet": np.array([b in cfg.feet_bodies for b in bodies]),
    }


BACKENDS = ("mujoco", "warp")


def make_batch(worlds: list[World], config: EnvConfig) -> WorldBatch:
    """The env's physics: ``WorldBatch`` or, with ``backend="warp"``, ``WarpWorldBatch``."""
    if config.backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, not {config.backend!r}")
    if config.backend == "mujoco":
        if config.device != "cpu":
            raise ValueError(f"device {config.device!r} needs backend 'warp' (MuJoCo itself runs on the CPU)")
        return WorldBatch(worlds)
    if config.residual:
        raise ValueError(
            "the warp backend runs position control only; a residual env steps the QP's commands"
        )
    from sim.warp_batch import WarpWorldBatch

    return WarpWorldBatch(worlds, device=config.device)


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
        self.batch = make_batch(self.worlds, c)
        self.dt = self.worlds[0].control_dt
        self.ref = motion.resample(self.worlds[0].control_hz)
        self.T = self.ref.num_frames
        self.teacher_ref = self.ref
        if c.teacher_motion:
            from motion.io import load_motion

            self.teacher_ref = load_motion(c.teacher_motion).resample(self.worlds[0].control_hz)
            if self.teacher_ref.num_frames != self.T:
                raise ValueError(
                    f"teacher motion {c.teacher_motion}: {self.teacher_ref.num_frames} control frames, "
                    f"the tracked motion {motion.name} has {self.T} (they must last as long)"
                )
        self._precompute_reference()
        self.start_sampler = StartSampler(
            max(self.T - 2, 1) - 1, self.worlds[0].control_hz, c.adaptive_sampling, self.rng
        )
        self.num_terms = len(R.TERM_NAMES)
        self.obs_dim = sum(size for _, size in actor_obs_layout(c.history, c.actor_obs))
        self.critic_dim = self.obs_dim + critic_extra_size()
        self.sigma = R.sigma_setting(c.sigma)
        self.term_scale = R.term_scale(c.reward_off)
        self.curricula = R.Curricula.for_envs(c.num_envs, c.penalty_alpha_max)
        self.limits = {
            "dof_lower": self.cfg.dof_lower,
            "dof_upper": self.cfg.dof_upper,
            "velocity": self.cfg.velocity_limit,
            "effort": self.cfg.effort_limit,
        }
        n = c.num_envs
        self.frame = np.zeros(n, dtype=int)
        self.episode_steps = np.zeros(n, dtype=int)
        self.last_action = np.zeros((n, self.cfg.num_dof))
        self.air_time = np.zeros((n, 2))  # seconds since each foot last carried load
        self.last_contact = np.ones((n, 2), dtype=bool)
        self.history = np.zeros((n, c.history, proprio_size()))
        self.batch_state: BatchState = self.batch.state()
        self.physical = np.array([list(wc.physical_parameters().values()) for wc in self.world_configs])
        self.qp = None
        if c.residual and c.teacher:
            raise ValueError("a residual env runs its QP as the base; it cannot also label with it")
        if c.residual or c.teacher:
            from wbc.config import qp_config
            from wbc.controller import QPController

            # daqp: the fastest backend here, and a failing solve returns at once (measured)
            self.qp = [QPController(qp_config(backend="daqp")) for _ in range(n)]

    # ------------------------------------------------------------------ reference
    def _precompute_reference(self) -> None:
        for name, value in reference_terms(self.ref, self.robot, self.dt).items():
            setattr(self, name, value)

    # ------------------------------------------------------------------ episodes
    @property
    def states(self) -> list[State]:
        return [self.batch_state.state(i) for i in range(self.config.num_envs)]

    def _reset_envs(self, envs: np.ndarray) -> None:
        for i in envs:
            self._reset_world(int(i))
        self.batch_state = bs = self.batch.state()
        self.history[envs] = self._proprio()[envs, None]
        if self.qp is not None:
            for i in envs:
                qp_ref = self.teacher_ref if self.config.teacher else self.ref
                self.qp[i].reset(qp_ref, bs.state(int(i)), start_frame=int(self.frame[i]))

    def _reset_world(self, i: int) -> None:
        ref = self.ref
        k = self.start_sampler.sample() if self.config.rsi else 0
        world = self.worlds[i]
        dr = self.config.domain_randomization
        if dr is not None and self.config.resample_dr:
            self.world_configs[i] = dr.sample(self.rng, self.ref.duration)
            world.set_physical(self.world_configs[i])
            self.physical[i] = list(self.world_configs[i].physical_parameters().values())
        world.reset(
            ref.root_pos[k],
            ref.root_quat[k],
            ref.dof_pos[k],
            self.ref_root_lin_vel[k],
            self.ref_root_ang_vel[k],
            self.ref_dof_vel[k],
        )
        self.frame[i], self.episode_steps[i] = k, 0
        self.last_action[i] = 0.0
        self.air_time[i], self.last_contact[i] = 0.0, True
        self.batch.read(i)

    @property
    def start_probabilities(self) -> np.ndarray:
        """(bins,): how episode starts are drawn now (``rl.sampling.StartSampler``)."""
        return self.start_sampler.probabilities()

    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        self._reset_envs(np.arange(self.config.num_envs))
        return self._observations()

    # ------------------------------------------------------------------ observations
    def _proprio(self) -> np.ndarray:
        return proprioception(self.batch_state, self.last_action, self.cfg.default_dof_pos)

    def _critic_extra(self) -> np.ndarray:
        """(N, critic_extra_size()): reference bodies in the robot's heading frame, pelvis-frame
        linear velocity, randomised physical parameters."""
        bs = self.batch_state
        root_pos, root_quat, lin_world = bs.root_pos, bs.root_quat, bs.root_lin_vel
        k = np.minimum(self.frame, self.T - 1)
        yaw = rotations.yaw(root_quat)[:, None]
        cos, sin = np.cos(yaw), np.sin(yaw)
        d = self.ref_body_pos[k] - root_pos[:, None]  # into the heading frame: R_z(-yaw) d
        rel = np.stack(
            [cos * d[..., 0] + sin * d[..., 1], cos * d[..., 1] - sin * d[..., 0], d[..., 2]], axis=-1
        )
        lin = rotations.rotate_inverse(root_quat, lin_world)
        return np.concatenate([rel.reshape(len(k), -1), lin, self.physical], axis=1)

    def _observations(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.config.num_envs
        phase = (self.frame / max(self.T - 1, 1))[:, None]
        blocks = [self.history.reshape(n, -1), phase]
        bs = self.batch_state
        # the frame this step's action is scored on is the next one
        blocks += command_observation(
            self.config.actor_obs,
            bs.root_pos,
            bs.root_quat,
            self.ref,
            self.ref_dof_vel,
            lambda s: np.minimum(self.frame + 1 + int(round(s / self.dt)), self.T - 1),
        )
        obs = np.concatenate(blocks, axis=1)
        critic = np.concatenate([obs, self._critic_extra()], axis=1)
        return obs.astype(np.float32), critic.astype(np.float32)

    # ------------------------------------------------------------------ teacher
    @property
    def base_qp_config(self):
        """The QP configuration of the residual's base or the teacher."""
        return self.qp[0].config if self.qp else None

    def set_labelling(self, on: bool) -> None:
        """No-op here (labels are computed when asked); ``ParallelTrackingEnv`` labels
        eagerly in its workers and needs to know."""

    def teacher_actions(self) -> np.ndarray:
        """(N, J): the QP's command at every world's current state, written as the action
        whose PD target gives the QP's joint torque there (``rl.teacher.action_for_command``).
        Call it once before each ``step``: it advances the QPs' own state by one step."""
        from rl.teacher import action_for_command

        if not self.config.teacher:
            raise RuntimeError("teacher_actions needs EnvConfig(teacher=True)")
        bs, c = self.batch_state, self.config
        labels = np.empty((c.num_envs, self.cfg.num_dof))
        for i, qp in enumerate(self.qp):
            state = bs.state(i)
            command = qp.act(state, self.frame[i] * self.dt)
            labels[i] = action_for_command(
                command, state.dof_pos, state.dof_vel, self.cfg.default_dof_pos, self.cfg.kp, self.cfg.kd,
                c.action_scale,
            )  # fmt: skip
        return labels

    # ------------------------------------------------------------------ step
    def _physics_step(self, actions: np.ndarray) -> BatchState:
        a = np.clip(actions, -self.config.action_clip, self.config.action_clip)
        if not self.config.residual:
            return self.batch.step_position(self.cfg.default_dof_pos + self.config.action_scale * a)
        commands = []
        bs = self.batch_state
        for i, qp in enumerate(self.qp):
            base = qp.act(bs.state(i), self.frame[i] * self.dt)
            base.q = base.q + self.config.residual_scale * a[i]
            commands.append(base)
        return self.batch.step(commands)

    def step(self, actions: np.ndarray):
        self.batch_state = bs = self._physics_step(actions)
        s = {
            "body_pos": bs.body_pos,
            "body_quat": bs.body_quat,
            "dof_pos": bs.dof_pos,
            "dof_vel": bs.dof_vel,
            "torque": bs.torque,
            "foot_contact": bs.foot_contact,
            "foot_force": bs.foot_force,
            "foot_force_xyz": bs.foot_force_xyz,
            "collisions": bs.collisions,
            "fell": bs.fell,
        }
        s["body_vel"], s["body_ang_vel"] = bs.body_lin_vel, bs.body_ang_vel  # MuJoCo's, world frame
        s["foot_vel_xy"] = s["body_vel"][:, self.feet, :2]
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
        self.start_sampler.record(self.frame[terminated])
        errors = R.tracking_errors(s, self.upper, self.lower, self.feet, self.config.body_pos_frame)
        raw_penalties = R.penalties(s, self.limits)
        rewards = R.reward_vector(errors, raw_penalties, self.sigma, self.curricula.alpha, self.dt)
        rewards *= self.term_scale
        error_means = dict(zip(errors, np.stack(list(errors.values())).mean(axis=1).tolist(), strict=True))
        penalty_means = dict(
            zip(raw_penalties, np.stack(list(raw_penalties.values())).mean(axis=1).tolist(), strict=True)
        )
        self.sigma.update(error_means)  # online, every step
        self.last_action = np.asarray(actions, dtype=float).copy()
        self.history = np.roll(self.history, 1, axis=1)
        self.history[:, 0] = self._proprio()
        dones = terminated | time_out
        self.curricula.episodes_ended(self.episode_steps[dones])
        self.curricula.step()
        terminal_critic = self._observations()[1][time_out] if time_out.any() else None
        infos = {
            "terminal_critic_obs": terminal_critic,
            "time_outs": time_out.copy(),
            "episode_steps": self.episode_steps.copy(),
            "errors": error_means,
            "penalties": penalty_means,
            "fell": s["fell"].copy(),
        }
        if dones.any():
            self._reset_envs(np.flatnonzero(dones))
        obs, critic = self._observations()
        return obs, critic, rewards.astype(np.float32), dones, infos
