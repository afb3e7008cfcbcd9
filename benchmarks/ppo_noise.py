"""``python -m benchmarks.ppo_noise RUN [--checkpoint best.pt] [--batches K] [--set FIELD=VALUE ...]
[--std S] [--fit-critic N]``: how much of one PPO update's policy gradient is signal, at a trained
policy.

It rebuilds the run's training env from the configuration its checkpoint recorded (sigma
and the penalty and termination curricula as the checkpoint holds them, a slim ``best.pt``'s
curricula from its iteration's ``progress.csv`` row; no QP teacher), collects ``K`` batches
of the run's PPO size with the policy as it is (one after the other in the same worlds, as
training does: episodes run on across them, so any correlation between neighbours reads as
signal and the signal is, if anything, overestimated), and takes the gradient of PPO's surrogate (at ratio 1, the update's
first step: normalised summed-head advantages times the log-probability) over the actor's
weights on each. With ``g_i = s + n_i`` (``s`` the expected gradient, ``n_i`` the batch's
noise), the mean over pairs ``i != j`` of ``g_i . g_j`` estimates ``|s|^2`` without bias and
the mean ``|g_i|^2`` minus it the noise ``E|n|^2``; a jackknife over batches gives the
estimate's standard error. Printed: the signal's share of one batch gradient's squared
norm, the batches that would bring it to one half (signal = noise), and the mean pairwise
cosine. ``--set`` changes the env or PPO for the measurement (``dr=false``, ``pushes=false``,
``ppo.lam=0.9``), ``--std`` the action std, ``--fit-critic N`` first fits the critic alone
on N batches at ``PPOConfig.lr`` (so a poorly fitted critic's share of the noise shows).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path

import numpy as np
import torch


def gradient_signal(grads: torch.Tensor) -> dict[str, float]:
    """Signal and noise of ``grads`` (K, P), K independent estimates of one gradient."""
    g = grads.double()
    k = g.shape[0]
    if k < 3:
        raise ValueError(f"need at least 3 batches to split signal from noise, got {k}")

    total, squares = g.sum(0), (g * g).sum(1)
    signal_sq = float((total @ total - squares.sum()) / (k * (k - 1)))
    mean_sq = float(squares.mean())
    # without batch i: |T - g_i|^2 - (S - |g_i|^2) over (k - 1)(k - 2) pairs
    rest = total[None] - g
    leave_one_out = (((rest * rest).sum(1) - (squares.sum() - squares)) / ((k - 1) * (k - 2))).numpy()
    stderr = float(np.sqrt((k - 1) / k * np.sum((leave_one_out - leave_one_out.mean()) ** 2)))
    unit = g / g.norm(dim=1, keepdim=True)
    cos = unit @ unit.T
    off = cos[~torch.eye(k, dtype=torch.bool)]
    noise_sq = mean_sq - signal_sq
    return {
        "batches": k,
        "signal_sq": signal_sq,
        "signal_sq_stderr": stderr,
        "noise_sq": noise_sq,
        "signal_share": signal_sq / mean_sq,
        "batches_for_equal": noise_sq / signal_sq if signal_sq > 0 else float("inf"),
        "cosine_mean": float(off.mean()),
        "cosine_std": float(off.std()),
    }


def _build(cls, record: dict):
    """A (nested) dataclass from its recorded dict; lists as tuples, unknown keys an error."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(record) - set(fields))
    if unknown:
        raise ValueError(f"recorded {cls.__name__} has fields this version lacks: {unknown}")
    kwargs = {}
    for name, value in record.items():
        f = fields[name]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default) and isinstance(value, dict):
            value = _build(type(default), value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def _set(config, assignment: str):
    """``config`` with ``FIELD=VALUE`` applied (``ppo.lam=0.9``; VALUE read as JSON, else text)."""
    from robot.config_flags import field_at, replace_at

    path, _, text = assignment.partition("=")
    if not text:
        raise ValueError(f"--set wants FIELD=VALUE, got {assignment!r}")
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    field_at(config, path)  # KeyError naming a field the config lacks
    return replace_at(config, path, value)


def measure(
    run: Path,
    batches: int,
    sets: list[str],
    std: float | None = None,
    fit_critic: int = 0,
    seed: int = 0,
    checkpoint_name: str = "best.pt",
) -> dict:
    from benchmarks.ablate_runs import progress_row
    from rl.ppo import policy_advantages
    from rl.train import Runner, TrainConfig

    checkpoint = torch.load(run / checkpoint_name, weights_only=True)
    recorded = _build(TrainConfig, json.loads(checkpoint["config"]))
    config = dataclasses.replace(recorded, teacher="", workers=1, seed=seed)  # no QP labellers
    for assignment in sets:
        config = _set(config, assignment)
    torch.manual_seed(seed)
    scratch = tempfile.TemporaryDirectory(prefix="ppo_noise_")
    runner = Runner(config, Path(scratch.name))
    # the run's own PPO stage otherwise: a taught actor's input statistics stay frozen
    # (Runner.frozen_obs_norm); kickstarting would need the QP and fails in env.teacher_actions
    runner.config = dataclasses.replace(runner.config, teacher=recorded.teacher)
    try:
        model = runner.model
        model.load_state_dict(checkpoint["model"])
        runner.env.sigma.load_state_dict(checkpoint["sigma"])
        runner.phase = "ppo"
        if "curricula" in checkpoint:  # a full checkpoint; a slim export leaves them to progress.csv
            runner.env.curricula.load_state_dict(checkpoint["curricula"])
        else:
            row = progress_row(run, int(checkpoint["iteration"]))
            if row and row.get("alpha"):
                runner.env.curricula.alpha, runner.env.curricula.theta = (
                    float(row["alpha"]),
                    float(row["theta"]),
                )
        curricula = (runner.env.curricula.alpha, runner.env.curricula.theta)
        if std is not None:
            with torch.no_grad():
                model.log_std.fill_(float(np.log(std)))
        obs, critic = runner.env.reset()
        value_losses = []
        for _ in range(fit_critic):
            obs, critic, batch, _, _ = runner.collect(obs, critic)
            value_losses.append(runner.ppo.update(batch, actor=False)["value_loss"])
        actor = [p for name, p in model.named_parameters() if name.startswith("actor.")]
        grads, episode_lengths = [], []
        for _ in range(batches):
            obs, critic, batch, lengths, _ = runner.collect(obs, critic)
            episode_lengths += list(lengths)
            adv = policy_advantages(batch["advantages"])
            logp = model.distribution_normalized(batch["obs"]).log_prob(batch["actions"]).sum(-1)
            loss = -(torch.exp(logp - batch["logp"]) * adv).mean()
            grads.append(torch.cat([g.reshape(-1) for g in torch.autograd.grad(loss, actor)]))
    finally:
        runner.close()
        scratch.cleanup()
    out = gradient_signal(torch.stack(grads))
    out |= {
        "run": str(run / checkpoint_name),
        "iteration": int(checkpoint["iteration"]),
        "samples_per_batch": config.num_envs * config.ppo_rollout_steps,
        "set": sets,
        "std": float(model.log_std.detach().exp().mean()),
        "alpha_theta": curricula,
        "fit_critic_value_loss": value_losses[-3:],
        "mean_episode_length": float(np.mean(episode_lengths)) if episode_lengths else None,
    }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.ppo_noise", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("run", type=Path, help="a training run folder with best.pt (and progress.csv)")
    parser.add_argument("--batches", type=int, default=32, help="independent batches of the run's size")
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="TrainConfig changes")
    parser.add_argument("--std", type=float, help="the action std to measure at (default: the policy's)")
    parser.add_argument("--fit-critic", type=int, default=0, help="batches of critic-only updates first")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--checkpoint", default="best.pt", help="the run's checkpoint to measure at (model.pt: the latest)"
    )
    parser.add_argument("--json", type=Path, help="write the result here too")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    r = measure(args.run, args.batches, args.set, args.std, args.fit_critic, args.seed, args.checkpoint)
    print(
        f"{r['run']} (PPO iteration {r['iteration']}), {r['batches']} batches of {r['samples_per_batch']} "
        f"samples, std {r['std']:.3f}, set {' '.join(r['set']) or '-'}"
        + (
            f", critic fitted (last value losses {', '.join(f'{v:.3f}' for v in r['fit_critic_value_loss'])})"
            if r["fit_critic_value_loss"]
            else ""
        )  # fmt: skip
    )
    print(
        f"signal |s|^2 {r['signal_sq']:.3g} +- {r['signal_sq_stderr']:.2g}, noise E|n|^2 {r['noise_sq']:.3g} a batch: "
        f"the signal's share of a batch gradient {100 * r['signal_share']:.2f} %, "
        f"batches for signal = noise {r['batches_for_equal']:.0f}; pairwise cosine "
        f"{r['cosine_mean']:.3f} +- {r['cosine_std']:.3f}; mean episode {r['mean_episode_length']:.0f} steps"
    )
    if args.json:
        args.json.write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
