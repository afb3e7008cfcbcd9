"""Asymmetric actor-critic PPO with one value head per reward term (PBHC / rsl_rl shape).

Actor: MLP [512, 256, 128] ELU on the actor observation, Gaussian with a learned log-std
(initial std 0.8). Critic: MLP [768, 512, 128] ELU on the critic observation with K
outputs, one value per reward term. GAE runs per head,
``delta_k = r_k + gamma V_k(s') (1 - d) - V_k(s)``, ``A_k = delta_k + gamma lambda (1 - d) A_k'``,
and the policy uses the sum of the heads' advantages, normalised. Time-outs bootstrap
(``d`` is 0 there and ``V(s')`` is the value of the time-out state). The value loss is the
clipped MSE summed over heads. Adam with a KL-adaptive learning rate (desired KL 0.01),
adapted before every mini-batch step as rsl_rl does (``lr_mean`` in the log is its mean
over one update; ``lr`` its value at the end).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass
class PPOConfig:
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2
    epochs: int = 5
    minibatches: int = 4
    entropy_coef: float = 0.01
    value_coef: float = 1.0
    max_grad_norm: float = 1.0
    lr: float = 1e-3
    min_lr: float = 1e-5  # the KL-adaptive rate's range (rsl_rl's)
    max_lr: float = 1e-2
    desired_kl: float = 0.01
    init_std: float = 0.8
    # > 0: the action std's own Adam rate, outside the KL-adaptive one. After a hand-over the
    # adaptive rate sits near 1e-6 (docs/teacher.md) and holds the std where it was set
    std_lr: float = 0.0
    # > 0: the critic's own (fixed) Adam rate, outside the KL-adaptive one, which is the actor's
    # trust region and after a hand-over holds the critic near 1e-6 too (docs/teacher.md)
    critic_lr: float = 0.0
    # the critic's forward and backward passes in the update under bfloat16 autocast (weights,
    # Adam and the loss stay float32; the collection's values too): the critic is ~70 % of the
    # update's arithmetic, and bf16 matrix multiplies run ~3x float32's on CPUs with AVX512-BF16
    # (kungfubot perf --train --critic-bf16). The actor stays float32: its log-probabilities
    # feed the PPO ratio, which bf16's 8-bit mantissa would make noise
    critic_bf16: bool = False
    zero_action_init: bool = False  # last actor layer at zero: the first policy's mean is 0
    actor_hidden: tuple[int, ...] = (512, 256, 128)
    critic_hidden: tuple[int, ...] = (768, 512, 128)


def annealed_kl(desired_kl: float, final_kl: float, budget_fraction: float, anneal_from: float) -> float:
    """The KL target at ``budget_fraction`` of a run's budget (wall time or samples): ``desired_kl``
    until ``anneal_from``, then falling geometrically to ``final_kl`` at the budget's end.

    One PPO update's gradient is ~99 % noise here (benchmarks.ppo_noise), so the KL-adaptive
    step is mostly a random step of fixed size; as with SGD's learning rate, a smaller step late
    in the run lowers the spread the walk keeps around where the drift leads (docs/teacher.md).
    ``final_kl`` <= 0 holds ``desired_kl`` throughout."""
    if final_kl <= 0 or budget_fraction <= anneal_from:
        return desired_kl
    progress = min(1.0, (budget_fraction - anneal_from) / max(1e-9, 1.0 - anneal_from))
    return desired_kl * (final_kl / desired_kl) ** progress


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-2], sizes[1:-1], strict=True):
        layers += [nn.Linear(a, b), nn.ELU()]
    layers.append(nn.Linear(sizes[-2], sizes[-1]))
    return nn.Sequential(*layers)


def policy_advantages(advantages: torch.Tensor) -> torch.Tensor:
    """The advantage the policy follows: the heads' (N, heads) summed, normalised over the batch."""
    adv = advantages.sum(dim=-1)
    return (adv - adv.mean()) / (adv.std() + 1e-8)


class RunningNorm(nn.Module):
    """Observation normalisation by a running mean and variance (kept in the state dict)."""

    def __init__(self, dim: int, eps: float = 1e-5):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(1e-4))
        self.eps = eps

    def update(self, x: torch.Tensor) -> None:
        batch_mean, batch_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        self.var = (self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp((x - self.mean) / torch.sqrt(self.var + self.eps), -10.0, 10.0)


class ActorCritic(nn.Module):
    def __init__(self, obs_dim: int, critic_dim: int, action_dim: int, num_heads: int, config: PPOConfig):
        super().__init__()
        self.obs_norm, self.critic_norm = RunningNorm(obs_dim), RunningNorm(critic_dim)
        self.actor = mlp([obs_dim, *config.actor_hidden, action_dim])
        self.critic = mlp([critic_dim, *config.critic_hidden, num_heads])
        self.log_std = nn.Parameter(torch.full((action_dim,), float(np.log(config.init_std))))
        if config.zero_action_init:  # a residual then starts as exactly the base controller
            nn.init.zeros_(self.actor[-1].weight)
            nn.init.zeros_(self.actor[-1].bias)

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return self.distribution_normalized(self.obs_norm(obs))

    def value(self, critic_obs: torch.Tensor) -> torch.Tensor:
        return self.value_normalized(self.critic_norm(critic_obs))

    # The update works on observations normalised at collection time: re-normalising them
    # with the since-updated statistics shifts the old policy by itself (a KL of 0.05 on a
    # 32-sample batch before any gradient step, measured), which the KL-adaptive learning
    # rate then reacts to as if the policy had moved.
    def distribution_normalized(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.actor(obs), self.log_std.exp())

    def value_normalized(self, critic_obs: torch.Tensor) -> torch.Tensor:
        return self.critic(critic_obs)

    def act_deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(self.obs_norm(obs))


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    last_values: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    lam: float,
):
    """Per-head GAE. rewards, values (T, N, K); last_values (N, K); dones (T, N) for the
    step's transition (1 where the episode truly ended, not on time-outs).
    Returns advantages and returns, both (T, N, K)."""
    steps = rewards.shape[0]
    zeros_like = torch.zeros_like if isinstance(rewards, torch.Tensor) else np.zeros_like  # either kind
    adv = zeros_like(rewards)
    running = zeros_like(last_values)
    for t in reversed(range(steps)):
        next_values = last_values if t == steps - 1 else values[t + 1]
        not_done = (1.0 - dones[t])[:, None]
        delta = rewards[t] + gamma * next_values * not_done - values[t]
        running = delta + gamma * lam * not_done * running
        adv[t] = running
    return adv, adv + values


class PPO:
    def __init__(self, model: ActorCritic, config: PPOConfig):
        self.model, self.config = model, config
        groups: list = list(model.parameters())  # one group: the optimiser state of older runs loads
        own = {}  # parameters with a rate of their own (group 0 keeps the KL-adaptive one)
        if config.std_lr > 0:
            own["std"] = ([model.log_std], config.std_lr)
        if config.critic_lr > 0:
            own["critic"] = (list(model.critic.parameters()), config.critic_lr)
        if own:
            separate = {id(p) for params, _ in own.values() for p in params}
            rest = [p for p in model.parameters() if id(p) not in separate]
            groups = [{"params": rest}] + [{"params": params, "lr": lr} for params, lr in own.values()]
        self.optimizer = torch.optim.Adam(groups, lr=config.lr, foreach=True)
        self.lr = config.lr

    def values(self, critic_obs: torch.Tensor) -> torch.Tensor:
        """The critic's heads on normalised observations, in float32 (``critic_bf16``:
        computed under bfloat16 autocast)."""
        if not self.config.critic_bf16:
            return self.model.value_normalized(critic_obs)
        with torch.autocast(critic_obs.device.type, dtype=torch.bfloat16):
            values = self.model.value_normalized(critic_obs)
        return values.float()

    def update(
        self,
        batch: dict[str, torch.Tensor],
        actor: bool = True,
        bc_coef: float = 0.0,
        anchor: Callable[[int], tuple[torch.Tensor, torch.Tensor]] | None = None,
        anchor_coef: float = 0.0,
    ) -> dict[str, float]:
        """One PPO update on a collected batch. ``actor=False`` moves only the critic (the
        value loss alone, the learning rate held): a warm-up for a policy that was cloned.
        ``bc_coef`` > 0 adds ``bc_coef * mean((mu - labels)^2)`` to the loss, with the
        teacher's actions in ``batch["labels"]`` (kickstarting). ``anchor_coef`` > 0 adds
        ``anchor_coef`` times the same squared distance on ``anchor(n)``'s (raw observations,
        labels): samples of a fixed labelled set, such as DAgger's aggregate."""
        c, model = self.config, self.model
        n = batch["obs"].shape[0]
        adv = policy_advantages(batch["advantages"])
        stats = {
            "policy_loss": 0.0,
            "value_loss": 0.0,
            "entropy": 0.0,
            "kl": 0.0,
            "lr_mean": 0.0,
            "bc_loss": 0.0,
            "anchor_loss": 0.0,
        }
        updates = 0
        for _ in range(c.epochs):
            order = torch.randperm(n)
            for idx in order.chunk(c.minibatches):
                dist = model.distribution_normalized(batch["obs"][idx])
                logp = dist.log_prob(batch["actions"][idx]).sum(-1)
                ratio = torch.exp(logp - batch["logp"][idx])
                a = adv[idx]
                policy_loss = -torch.min(ratio * a, torch.clamp(ratio, 1 - c.clip, 1 + c.clip) * a).mean()
                values = self.values(batch["critic_obs"][idx])
                old = batch["values"][idx]
                clipped = old + torch.clamp(values - old, -c.clip, c.clip)
                ret = batch["returns"][idx]
                value_loss = torch.max((values - ret) ** 2, (clipped - ret) ** 2).sum(-1).mean()
                entropy = dist.entropy().sum(-1).mean()
                loss = policy_loss + c.value_coef * value_loss - c.entropy_coef * entropy
                bc_loss = torch.zeros(())
                if bc_coef > 0:
                    bc_loss = torch.mean((dist.mean - batch["labels"][idx]) ** 2)
                    loss = loss + bc_coef * bc_loss
                anchor_loss = torch.zeros(())
                if actor and anchor is not None and anchor_coef > 0:
                    anchor_obs, anchor_labels = anchor(len(idx))
                    anchor_loss = torch.mean((model.act_deterministic(anchor_obs) - anchor_labels) ** 2)
                    loss = loss + anchor_coef * anchor_loss
                if not actor:
                    loss = c.value_coef * value_loss
                with torch.no_grad():  # KL of the new Gaussian from the old one, per sample
                    old_mu, old_sigma = batch["mu"][idx], batch["sigma"][idx]
                    mu, sigma = dist.mean, dist.stddev
                    kl = (
                        (
                            torch.log(sigma / old_sigma)
                            + (old_sigma**2 + (old_mu - mu) ** 2) / (2 * sigma**2)
                            - 0.5
                        )
                        .sum(-1)
                        .mean()
                    )
                if actor and kl > 2.0 * c.desired_kl:
                    self.lr = max(c.min_lr, self.lr / 1.5)
                elif actor and 0.0 < kl < c.desired_kl / 2.0:
                    self.lr = min(c.max_lr, self.lr * 1.5)
                self.optimizer.param_groups[0]["lr"] = self.lr
                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(model.parameters(), c.max_grad_norm)
                self.optimizer.step()
                for key, value in (
                    ("policy_loss", policy_loss),
                    ("value_loss", value_loss),
                    ("entropy", entropy),
                    ("kl", kl),
                    ("lr_mean", torch.tensor(self.lr)),
                    ("bc_loss", bc_loss),
                    ("anchor_loss", anchor_loss),
                ):
                    stats[key] += float(value.detach())
                updates += 1
        return {k: v / updates for k, v in stats.items()} | {"lr": self.lr}
