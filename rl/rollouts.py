"""The rollouts of one training iteration: PPO's (sampled actions, values, GAE) and
DAgger's (the teacher's and the student's actions mixed, every state labelled). Each part of
the wall time goes into ``runner.timing`` (``kungfubot perf --train`` prints it per sample)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np
import torch

from rl.ppo import gae
from rl.teacher import teacher_share

if TYPE_CHECKING:
    from rl.train import Runner


def ppo_rollouts(runner: Runner, obs: np.ndarray, critic: np.ndarray):
    """One PPO iteration's rollouts: ``ppo_rollout_steps`` sampled actions in every world, with
    their log-probabilities, values and GAE advantages (time-outs bootstrapped), and the
    kickstarting labels where the teacher still labels."""
    n, steps, model = runner.config.num_envs, runner.config.ppo_rollout_steps, runner.model
    buf = {
        k: [] for k in ("obs", "critic_obs", "actions", "logp", "values", "rewards", "dones", "mu", "sigma")
    }
    episode_lengths, errors = [], []
    timing, clock = runner.timing, time.perf_counter
    kickstart = runner.kickstarting
    on_device = getattr(runner.env, "on_device", False)  # rl.torch_env: tensors in and out
    if kickstart:
        buf["labels"] = []
    for _ in range(steps):
        t0 = clock()
        if kickstart:  # the teacher's action at the state the policy acts in
            buf["labels"].append(torch.from_numpy(runner.env.teacher_actions()).float())
            timing["teacher"] += clock() - t0
            t0 = clock()
        o, co = torch.as_tensor(obs), torch.as_tensor(critic)
        with torch.no_grad():
            if not runner.frozen_obs_norm:
                model.obs_norm.update(o)
            model.critic_norm.update(co)
            o, co = model.obs_norm(o), model.critic_norm(co)  # stored normalised (see ppo.py)
            dist = model.distribution_normalized(o)
            action = dist.sample()
            values = model.value_normalized(co)
        t1, physics = clock(), runner.env.batch.physics_seconds
        next_obs, next_critic, rewards, dones, info = runner.env.step(
            action if on_device else action.numpy().astype(float)
        )
        t2 = clock()
        rewards = rewards.clone() if on_device else rewards.copy()
        time_outs = info["time_outs"]
        if time_outs.any():  # a time-out is not a failure: bootstrap from the state it reached
            with torch.no_grad():
                boot = model.value(torch.as_tensor(info["terminal_critic_obs"]))
            rewards[time_outs] += runner.config.ppo.gamma * (boot if on_device else boot.numpy())
        physics = runner.env.batch.physics_seconds - physics
        timing["physics"] += physics
        timing["env"] += t2 - t1 - physics
        timing["inference"] += (t1 - t0) + (clock() - t2)
        for key, value in (
            ("obs", o),
            ("critic_obs", co),
            ("actions", action),
            ("values", values),
            ("mu", dist.mean),
            ("sigma", dist.stddev),
        ):
            buf[key].append(value)
        buf["logp"].append(dist.log_prob(action).sum(-1))
        buf["rewards"].append(torch.as_tensor(rewards))
        buf["dones"].append(torch.as_tensor(dones).float())
        episode_lengths += info["episode_steps"][dones].tolist()
        errors.append(info["errors"])
        obs, critic = next_obs, next_critic
    with torch.no_grad():
        last_values = model.value(torch.as_tensor(critic))
    stacked = {k: torch.stack(v) for k, v in buf.items()}
    # on tensors, either device: the same float32 bits as on numpy arrays
    adv, ret = gae(
        stacked["rewards"],
        stacked["values"],
        last_values,
        stacked["dones"],
        runner.config.ppo.gamma,
        runner.config.ppo.lam,
    )
    flat = {k: v.reshape(steps * n, *v.shape[2:]) for k, v in stacked.items()}
    flat["advantages"] = adv.reshape(steps * n, -1).float()
    flat["returns"] = ret.reshape(steps * n, -1).float()
    mean_errors = {k: float(np.mean([e[k] for e in errors])) for k in errors[0]}
    return obs, critic, flat, episode_lengths, mean_errors


def dagger_rollouts(runner: Runner, obs: np.ndarray, critic: np.ndarray):
    """One DAgger iteration's rollouts: the teacher's action is executed with probability
    ``teacher_share`` per world and step, the student's deterministic one otherwise;
    every visited state goes into the aggregate with the teacher's label."""
    n, model, env = runner.config.num_envs, runner.model, runner.env
    episode_lengths, errors, executed = [], [], 0
    timing, clock = runner.timing, time.perf_counter
    for _ in range(runner.config.steps_per_env):
        t0 = clock()
        labels = env.teacher_actions()
        t1 = clock()
        timing["teacher"] += t1 - t0
        o = torch.from_numpy(obs)
        with torch.no_grad():
            model.obs_norm.update(o)
            model.critic_norm.update(torch.from_numpy(critic))
            student = model.act_deterministic(o).numpy().astype(float)
        tc = runner.config.teacher_config
        beta = teacher_share(runner.dagger.total, tc.mix_samples, tc.min_share)
        use_teacher = runner.rng.random(n) < beta
        executed += int(use_teacher.sum())
        runner.dagger.add(obs, labels.astype(np.float32))
        actions = np.where(use_teacher[:, None], labels, student)
        if runner.config.teacher_config.explore_std > 0:
            actions = actions + runner.rng.normal(
                0.0, runner.config.teacher_config.explore_std, actions.shape
            )
        t2, physics = clock(), env.batch.physics_seconds
        obs, critic, _, dones, info = env.step(actions)
        physics = env.batch.physics_seconds - physics
        timing["physics"] += physics
        timing["env"] += clock() - t2 - physics
        timing["inference"] += t2 - t1
        episode_lengths += list(info["episode_steps"][dones])
        errors.append(info["errors"])
    mean_errors = {k: float(np.mean([e[k] for e in errors])) for k in errors[0]}
    return obs, critic, episode_lengths, mean_errors, executed / (n * runner.config.steps_per_env)
