"""The PBHC tracking env in torch on the device of its MuJoCo Warp worlds (``--backend warp``).

``TorchTrackingEnv`` is ``rl.env.TrackingEnv`` (the reference implementation, numpy on the
host) with every per-world array a torch tensor on the warp device: the read-out is a
zero-copy view of the worlds' ``qpos``, ``qvel`` and ``sensordata``, the observations,
rewards (every PBHC term), terminations and resets are tensor operations, and the
actions are written straight into the worlds' position targets. What stays on the host is
scalar: the adaptive sigma and the curricula (``rl.rewards``, the same objects as the numpy
env's, fed each step's batch means), the start sampler's draws and the domain
randomisation, which is a bank of ``EnvConfig.dr_bank`` worlds sampled once
(``World.set_physical`` on the host, so the fields ``mj_setConst`` derives are exact); a
reset gives each world a bank entry and a fresh noise seed.

Position control only (PBHC's action); no residual and no QP teacher. Tested against the
numpy env on the same states (``tests/test_torch_env.py``).
"""

from __future__ import annotations

import numpy as np
import torch

from motion.format import RobotMotion
from rl import rewards as R
from rl.env import EnvConfig, reference_terms
from rl.sampling import StartSampler
from rl.spaces import PREVIEW_SECONDS, actor_obs_layout, critic_extra_size, proprio_size
from robot import rotations
from robot import rotations_torch as rt
from robot.config import load_robot_config
from robot.model import default_robot
from sim.warp_batch import PERIOD_FIELDS, RANDOMISED_FIELDS, WarpPhysics, physical_rows
from sim.world import World, WorldConfig


class DomainBank:
    """``size`` physical parameter sets as device tensors: each ``physical_rows`` field
    stacked (size, ...), and the critic's ``physical_parameters`` (size, 8)."""

    def __init__(self, world: World, configs: list[WorldConfig], device: torch.device):
        rows = []
        for wc in configs:
            world.set_physical(wc)
            rows.append(physical_rows(world))
        world.set_physical(WorldConfig())
        self.size = len(configs)
        self.fields = {
            name: torch.as_tensor(np.stack([r[name] for r in rows]), device=device)
            for name in (*RANDOMISED_FIELDS, *PERIOD_FIELDS)
        }
        physical = [list(wc.physical_parameters().values()) for wc in configs]
        self.physical = torch.as_tensor(np.array(physical), dtype=torch.float32, device=device)


class TorchTrackingEnv:
    """``step(actions (N, J) tensor) -> (obs, critic_obs, rewards (N, K), dones, infos)``, all
    tensors on ``device``; the interface of ``TrackingEnv`` otherwise."""

    on_device = True

    def __init__(self, motion: RobotMotion, config: EnvConfig | None = None):
        self.config = c = config or EnvConfig(backend="warp")
        if c.backend != "warp":
            raise ValueError(f"TorchTrackingEnv runs on the warp backend, not {c.backend!r}")
        if c.residual or c.teacher:
            raise ValueError("TorchTrackingEnv runs position control only: no residual, no QP teacher")
        self.cfg = cfg = load_robot_config()
        self.rng = np.random.default_rng(c.seed)
        self.robot = default_robot()
        host = World()
        self.physics = WarpPhysics(host, c.num_envs, c.device)
        self.batch = self.physics  # physics_seconds, as TrackingEnv.batch has it
        cuda = self.physics.device.is_cuda
        self.device = dev = torch.device(f"cuda:{self.physics.device.ordinal}" if cuda else "cpu")
        self.views = self.physics.torch_views()
        self.dt = host.control_dt
        self.ref = motion.resample(host.control_hz)
        self.T = self.ref.num_frames
        self.start_sampler = StartSampler(
            max(self.T - 2, 1) - 1, host.control_hz, c.adaptive_sampling, self.rng
        )
        self.num_terms = len(R.TERM_NAMES)
        self.obs_dim = sum(size for _, size in actor_obs_layout(c.history, c.actor_obs))
        self.critic_dim = self.obs_dim + critic_extra_size()
        self.sigma = R.sigma_setting(c.sigma)
        self.term_scale = torch.as_tensor(R.term_scale(c.reward_off), dtype=torch.float32, device=dev)
        self.curricula = R.Curricula.for_envs(c.num_envs, c.penalty_alpha_max)
        self._prepare_reference(host)
        self._host = host
        self._draw_bank(c.seed)
        n, j = c.num_envs, cfg.num_dof
        picks = self.rng.integers(self.bank.size, size=n) if self.bank.size > 1 else np.zeros(n, dtype=int)
        self.bank_index = torch.as_tensor(picks, device=dev)
        self.frame = torch.zeros(n, dtype=torch.long, device=dev)
        self.episode_steps = torch.zeros(n, dtype=torch.long, device=dev)
        self.last_action = torch.zeros((n, j), device=dev)
        self.air_time = torch.zeros((n, 2), device=dev)
        self.last_contact = torch.ones((n, 2), dtype=torch.bool, device=dev)
        self.history = torch.zeros((n, c.history, proprio_size()), device=dev)
        self.physical = self.bank.physical[self.bank_index]
        self._state: dict[str, torch.Tensor] = {}

    # ------------------------------------------------------------------ reference
    def _prepare_reference(self, host: World) -> None:
        cfg, ref, dev = self.cfg, self.ref, self.device
        terms = reference_terms(ref, self.robot, self.dt)

        def tensor(x, dtype=torch.float32):
            return torch.as_tensor(np.asarray(x), dtype=dtype, device=dev)

        self.ref_body_pos, self.ref_body_quat = tensor(terms["ref_body_pos"]), tensor(terms["ref_body_quat"])
        self.ref_body_vel, self.ref_body_ang_vel = (
            tensor(terms["ref_body_vel"]),
            tensor(terms["ref_body_ang_vel"]),
        )
        self.ref_dof_pos, self.ref_dof_vel = tensor(ref.dof_pos), tensor(terms["ref_dof_vel"])
        self.ref_root_pos, self.ref_root_quat = tensor(ref.root_pos), tensor(ref.root_quat)
        self.ref_contact = tensor(ref.contact_mask >= 0.5)
        self.upper, self.lower, self.feet = (tensor(terms[k], torch.bool) for k in ("upper", "lower", "feet"))
        self.feet_index = torch.nonzero(self.feet).flatten()
        # the reset states per frame, as World.reset places them
        quat = ref.root_quat / np.linalg.norm(ref.root_quat, axis=-1, keepdims=True)
        qpos = np.zeros((self.T, host.model.nq))
        qpos[:, :3], qpos[:, 3:7], qpos[:, host.qpos_idx] = ref.root_pos, quat, ref.dof_pos
        qvel = np.zeros((self.T, host.model.nv))
        qvel[:, :3] = terms["ref_root_lin_vel"]
        qvel[:, 3:6] = rotations.rotate_inverse(quat, terms["ref_root_ang_vel"])
        qvel[:, host.dof_idx] = terms["ref_dof_vel"]
        self.reset_qpos, self.reset_qvel = tensor(qpos), tensor(qvel)
        self.qpos_idx = torch.as_tensor(host.qpos_idx, device=dev)
        self.dof_idx = torch.as_tensor(host.dof_idx, device=dev)
        self.default_dof_pos = tensor(cfg.default_dof_pos)
        self.limits = {
            "dof_lower": tensor(cfg.dof_lower),
            "dof_upper": tensor(cfg.dof_upper),
            "velocity": tensor(cfg.velocity_limit),
            "effort": tensor(cfg.effort_limit),
        }
        self.layout = host.sensors
        self.foot_touch = torch.as_tensor(host.sensors.foot_touch, device=dev)
        self.root_index = cfg.metric_bodies.index(cfg.root_body)

    # ------------------------------------------------------------------ read-out
    def read_state(self) -> dict[str, torch.Tensor]:
        """The worlds' state as tensors (``sim.batch.BatchState``'s fields, float32)."""
        v, layout, cfg, n = self.views, self.layout, self.cfg, self.config.num_envs
        qpos, qvel, sensors = v["qpos"], v["qvel"], v["sensordata"]
        body_quat = sensors[:, layout.body_quat].reshape(n, -1, 4)
        w, x, y, z = body_quat[:, self.root_index].unbind(-1)
        gravity = torch.stack([2.0 * (w * y - x * z), -2.0 * (y * z + w * x), 2.0 * (x * x + y * y) - 1.0], 1)
        force = sensors[:, self.foot_touch]
        feet = sensors[:, layout.foot_floor].reshape(n, 2, 4)
        others = sensors[:, layout.floor_contacts] - feet[:, :, 0].sum(dim=1)
        root_pos = qpos[:, :3].clone()
        fell = (gravity[:, :2].abs() > cfg.fall_gravity_xy).any(dim=1) | (
            root_pos[:, 2] < cfg.fall_min_pelvis_height
        )
        return {
            "root_pos": root_pos,
            "root_quat": qpos[:, 3:7].clone(),
            "root_lin_vel": qvel[:, :3].clone(),
            "root_ang_vel_local": qvel[:, 3:6].clone(),
            "dof_pos": qpos[:, self.qpos_idx],
            "dof_vel": qvel[:, self.dof_idx],
            "projected_gravity": gravity,
            "foot_contact": force > 0.0,
            "foot_force": force.clone(),
            "foot_force_xyz": -feet[:, :, 1:],
            "collisions": torch.round(others).long(),
            "body_pos": sensors[:, layout.body_pos].reshape(n, -1, 3).clone(),
            "body_quat": body_quat.clone(),
            "body_lin_vel": sensors[:, layout.body_lin_vel].reshape(n, -1, 3).clone(),
            "body_ang_vel": sensors[:, layout.body_ang_vel].reshape(n, -1, 3).clone(),
            "torque": sensors[:, layout.torque].clone(),
            "fell": fell,
        }

    def _draw_bank(self, seed: int) -> None:
        """The DR bank from the env's generator, and the noise seeds' own generator (without DR
        the start draws are then TrackingEnv's for the same seed)."""
        c, dr = self.config, self.config.domain_randomization
        configs = (
            [dr.sample(self.rng, self.ref.duration) for _ in range(c.dr_bank)] if dr else [WorldConfig()]
        )
        self.bank = DomainBank(self._host, configs, self.device)
        self.seed_rng = np.random.default_rng([seed, 1])

    def reseed(self, seed: int) -> None:
        """New random streams for a resumed run (``rl.checkpoint.reseed``, which has reseeded
        ``rng``): a new DR bank and noise seeds; the worlds draw from them at their next reset."""
        self._draw_bank(seed)
        picks = self.rng.integers(self.bank.size, size=self.config.num_envs) if self.bank.size > 1 else 0
        self.bank_index[:] = torch.as_tensor(picks, device=self.device)

    def set_labelling(self, on: bool) -> None:
        """No QP labels here (``TrackingEnv``'s interface): a warp run's PPO stage has none."""

    # ------------------------------------------------------------------ episodes
    @property
    def start_probabilities(self) -> np.ndarray:
        return self.start_sampler.probabilities()

    def reset(self) -> tuple[torch.Tensor, torch.Tensor]:
        self._reset_envs(torch.arange(self.config.num_envs, device=self.device))
        return self._observations()

    def _reset_envs(self, envs: torch.Tensor) -> None:
        """Reset the worlds ``envs`` (a long tensor) as ``TrackingEnv._reset_world`` does:
        a start frame (RSI), new physics (the bank), the reference state there."""
        c, v, count = self.config, self.views, len(envs)
        frames = [self.start_sampler.sample() if c.rsi else 0 for _ in range(count)]
        k = torch.as_tensor(frames, dtype=torch.long, device=self.device)
        if c.domain_randomization is not None and c.resample_dr:
            picks = torch.as_tensor(self.rng.integers(self.bank.size, size=count), device=self.device)
            self.bank_index[envs] = picks
        b = self.bank_index[envs]
        for name in (*RANDOMISED_FIELDS, "delay", "noise_scale", "pushes"):
            v[name][envs] = self.bank.fields[name][b].to(v[name].dtype).reshape(v[name][envs].shape)
        seeds = self.seed_rng.integers(2**31, size=count)
        v["seed"][envs] = torch.as_tensor(seeds, dtype=v["seed"].dtype, device=self.device)
        for name in (
            "loaded",
            "period",
            "qacc_warmstart",
            "ctrl",
            "qfrc_applied",
            "xfrc_applied",
            "time",
            "overflow",
        ):
            v[name][envs] = 0
        self.physical[envs] = self.bank.physical[b]
        v["qpos"][envs] = self.reset_qpos[k]
        v["qvel"][envs] = self.reset_qvel[k]
        # the reset worlds' read-out at their new state (World.reset's mj_forward); the others
        # keep the read-out of the step they just made (forward writes no other state we read)
        sensors = v["sensordata"].clone()
        self.physics.forward()
        others = torch.ones(c.num_envs, dtype=torch.bool, device=self.device)
        others[envs] = False
        v["sensordata"][others] = sensors[others]
        self.frame[envs], self.episode_steps[envs] = k, 0
        self.last_action[envs] = 0.0
        self.air_time[envs], self.last_contact[envs] = 0.0, True
        self._state = self.read_state()
        self.history[envs] = self._proprio()[envs, None]

    # ------------------------------------------------------------------ observations
    def _proprio(self) -> torch.Tensor:
        s = self._state
        return torch.cat(
            [
                s["dof_pos"] - self.default_dof_pos,
                0.05 * s["dof_vel"],
                0.25 * s["root_ang_vel_local"],
                s["projected_gravity"],
                self.last_action,
            ],
            dim=-1,
        )

    def _reference_observation(self, k: torch.Tensor, with_velocity: bool) -> torch.Tensor:
        s = self._state
        root_pos, root_quat = s["root_pos"], s["root_quat"]
        pos = rt.rotate_inverse(root_quat, self.ref_root_pos[k] - root_pos)
        rel = rt.multiply(rt.conjugate(root_quat), self.ref_root_quat[k])
        rot6d = rt.to_matrix(rel)[..., :, :2].reshape(len(k), 6)
        vel = [0.05 * self.ref_dof_vel[k]] if with_velocity else []
        return torch.cat([self.ref_dof_pos[k], *vel, pos, rot6d], dim=-1)

    def _critic_extra(self) -> torch.Tensor:
        s = self._state
        root_pos, root_quat = s["root_pos"], s["root_quat"]
        k = torch.clamp(self.frame, max=self.T - 1)
        yaw = rt.yaw(root_quat)[:, None]
        cos, sin = torch.cos(yaw), torch.sin(yaw)
        d = self.ref_body_pos[k] - root_pos[:, None]
        rel = torch.stack(
            [cos * d[..., 0] + sin * d[..., 1], cos * d[..., 1] - sin * d[..., 0], d[..., 2]], -1
        )
        lin = rt.rotate_inverse(root_quat, s["root_lin_vel"])
        return torch.cat([rel.reshape(len(k), -1), lin, self.physical], dim=1)

    def _observations(self) -> tuple[torch.Tensor, torch.Tensor]:
        c, n = self.config, self.config.num_envs
        phase = (self.frame.float() / max(self.T - 1, 1))[:, None]
        blocks = [self.history.reshape(n, -1), phase]
        if c.actor_obs != "pbhc":
            blocks.append(self._reference_observation(torch.clamp(self.frame + 1, max=self.T - 1), True))
            for s in PREVIEW_SECONDS if c.actor_obs == "preview" else ():
                ahead = torch.clamp(self.frame + 1 + int(round(s / self.dt)), max=self.T - 1)
                blocks.append(self._reference_observation(ahead, False))
        obs = torch.cat(blocks, dim=1)
        return obs, torch.cat([obs, self._critic_extra()], dim=1)

    # ------------------------------------------------------------------ step
    def step(self, actions: torch.Tensor):
        c, dev = self.config, self.device
        actions = torch.as_tensor(actions, dtype=torch.float32, device=dev)
        a = torch.clamp(actions, -c.action_clip, c.action_clip)
        self.views["target"][:] = self.default_dof_pos + c.action_scale * a
        self.physics.run_period()
        self.physics.check_overflow()
        self._state = s = self.read_state()
        s["body_vel"] = s["body_lin_vel"]  # the reward terms' name
        s["foot_vel_xy"] = s["body_vel"][:, self.feet_index, :2]
        contact = s["foot_contact"] | self.last_contact
        self.air_time += self.dt
        s["touchdown"] = (contact & (self.air_time > self.dt)).float()
        s["air_time"] = self.air_time.clone()
        self.air_time[contact] = 0.0
        self.last_contact = s["foot_contact"].clone()
        self.frame += 1
        self.episode_steps += 1
        k = torch.clamp(self.frame, max=self.T - 1)
        s.update(
            ref_body_pos=self.ref_body_pos[k],
            ref_body_vel=self.ref_body_vel[k],
            ref_body_ang_vel=self.ref_body_ang_vel[k],
            ref_dof_pos=self.ref_dof_pos[k],
            ref_dof_vel=self.ref_dof_vel[k],
            ref_contact=self.ref_contact[k],
            action=actions,
            last_action=self.last_action.clone(),
            body_rot_angle=rt.angle_between(self.ref_body_quat[k], s["body_quat"]),
        )
        far = (
            torch.linalg.norm(s["body_pos"] - s["ref_body_pos"], dim=-1).max(dim=1).values
            > self.curricula.theta
        )
        time_out = self.frame >= self.T - 1
        terminated = (s["fell"] | far) & ~time_out
        s["terminated"] = terminated
        errors = tracking_errors(s, self.upper, self.lower, self.feet, c.body_pos_frame)
        raw_penalties = penalties(s, self.limits)
        rewards = (
            reward_vector(errors, raw_penalties, self.sigma, self.curricula.alpha, self.dt) * self.term_scale
        )
        means = torch.stack([*errors.values(), *raw_penalties.values()]).mean(dim=1).tolist()
        error_means = dict(zip(errors, means[: len(errors)], strict=True))
        penalty_means = dict(zip(raw_penalties, means[len(errors) :], strict=True))
        self.sigma.update(error_means)  # online, every step
        self.last_action = actions.clone()
        self.history = torch.roll(self.history, 1, dims=1)
        self.history[:, 0] = self._proprio()
        dones = terminated | time_out
        done_ids = torch.nonzero(dones).flatten()
        self.start_sampler.record(self.frame[terminated].cpu().numpy())
        self.curricula.episodes_ended(self.episode_steps[done_ids].cpu().numpy())
        self.curricula.step()
        terminal_critic = self._observations()[1][time_out] if bool(time_out.any()) else None
        infos = {
            "terminal_critic_obs": terminal_critic,
            "time_outs": time_out.clone(),
            "episode_steps": self.episode_steps.clone(),
            "errors": error_means,
            "penalties": penalty_means,
            "fell": s["fell"].clone(),
        }
        if len(done_ids):
            self._reset_envs(done_ids)
        obs, critic = self._observations()
        return obs, critic, rewards, dones, infos


# ---------------------------------------------------------------------- PBHC's terms in torch
# The formulas of rl.rewards (the reference), on tensors; tests/test_torch_env.py holds them equal.


def tracking_errors(s, upper, lower, feet, body_pos_frame: str = "world") -> dict[str, torch.Tensor]:
    if body_pos_frame not in R.BODY_POS_FRAMES:
        raise ValueError(f"body_pos_frame must be one of {R.BODY_POS_FRAMES}, not {body_pos_frame!r}")
    world_error = s["body_pos"] - s["ref_body_pos"]
    if body_pos_frame == "world":
        error = world_error
    elif body_pos_frame == "root-xy":
        error = world_error - world_error[:, :1] * world_error.new_tensor([1.0, 1.0, 0.0])
    else:
        error = world_error - world_error[:, :1]
    dist2 = (error**2).sum(dim=-1)
    feet_dist2 = (world_error[:, feet] ** 2).sum(dim=-1) if body_pos_frame == "mixed" else dist2[:, feet]
    return {
        "body_pos_upper": dist2[:, upper].mean(dim=1),
        "body_pos_lower": dist2[:, lower].mean(dim=1),
        "feet_pos": feet_dist2.mean(dim=1),
        "body_rot": s["body_rot_angle"].mean(dim=1),
        "body_lin_vel": ((s["body_vel"] - s["ref_body_vel"]) ** 2).sum(dim=-1).mean(dim=1),
        "body_ang_vel": ((s["body_ang_vel"] - s["ref_body_ang_vel"]) ** 2).sum(dim=-1).mean(dim=1),
        "joint_pos": ((s["dof_pos"] - s["ref_dof_pos"]) ** 2).sum(dim=-1),
        "joint_vel": ((s["dof_vel"] - s["ref_dof_vel"]) ** 2).sum(dim=-1),
        "max_joint_pos": (s["dof_pos"] - s["ref_dof_pos"]).abs().max(dim=-1).values,
    }


def penalties(s, limits) -> dict[str, torch.Tensor]:
    lower, upper = limits["dof_lower"], limits["dof_upper"]
    mid, half = 0.5 * (lower + upper), 0.5 * (upper - lower) * 0.98
    real = s["torque"].dtype  # bool terms as the state's floats
    contact = s["foot_contact"].to(real)
    feet_speed2 = (s["foot_vel_xy"] ** 2).sum(dim=-1)
    xyz = s["foot_force_xyz"]
    return {
        "contact_mask": 1.0 - (contact - s["ref_contact"]).abs().mean(dim=1),
        "torques": (s["torque"] ** 2).sum(dim=-1),
        "action_rate": ((s["action"] - s["last_action"]) ** 2).sum(dim=-1),
        "dof_pos_limits": torch.clamp((s["dof_pos"] - mid).abs() - half, min=0.0).sum(dim=-1),
        "dof_vel_limits": torch.clamp(s["dof_vel"].abs() - 0.98 * limits["velocity"], min=0.0).sum(dim=-1),
        "torque_limits": torch.clamp(s["torque"].abs() - 0.98 * limits["effort"], min=0.0).sum(dim=-1),
        "slippage": (feet_speed2 * contact).sum(dim=-1),
        "feet_contact_forces": torch.clamp(s["foot_force"] - 400.0, min=0.0).sum(dim=-1),
        "stumble": (torch.linalg.norm(xyz[..., :2], dim=-1) > 5.0 * xyz[..., 2].abs()).any(dim=-1).to(real),
        "collision": s["collisions"].to(real),
        "feet_air_time": (s["touchdown"] * (s["air_time"] - 0.5)).sum(dim=-1),
        "termination": s["terminated"].to(real),
    }


def reward_vector(errors, raw_penalties, sigma: R.AdaptiveSigma, alpha: float, dt: float) -> torch.Tensor:
    columns = [
        weight * torch.exp(-errors[name] / sigma.sigma[name])
        for name, (weight, _) in R.TRACKING_TERMS.items()
    ]
    for name, weight in R.PENALTY_TERMS.items():
        scale = alpha if name in R.CURRICULUM_PENALTIES else 1.0
        columns.append(weight * scale * raw_penalties[name])
    return torch.stack(columns, dim=1) * dt
