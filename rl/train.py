"""``kungfubot train MOTION [--residual] [--envs N] [--minutes M | --steps S] [--out DIR] [--resume DIR]``.

The runner owns the loop: collect ``steps_per_env`` transitions from every env, one PPO
update (with the adaptive sigma and the curricula stepping once), a CSV row of the
learning curve (``progress.csv``, and the same scalars as TensorBoard logs in
``tensorboard/``: rewards per term, sigma per term, alpha, theta, episode length, steps/s) and a checkpoint every ``save_every`` iterations (``model.pt`` with the
networks, normalisers, optimiser, sigma, curricula and counters; loaded with
``torch.load(weights_only=True)``). ``--resume DIR`` continues from DIR's checkpoint: the
step count, iteration, optimiser state and sigma carry on.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from rl import rewards as R
from rl.env import EnvConfig, TrackingEnv
from rl.ppo import PPO, ActorCritic, PPOConfig, gae


@dataclass
class TrainConfig:
    motion: str = "slow_squat"
    num_envs: int = 8
    steps_per_env: int = 96
    max_steps: int | None = None
    minutes: float | None = None
    save_every: int = 20
    residual: bool = False
    dr: bool = False
    pushes: bool = False  # with dr: PBHC's random pushes (0.1 m/s every 5-10 s)
    body_pos_frame: str = "world"  # rl.rewards.BODY_POS_FRAMES
    seed: int = 0
    ppo: PPOConfig = field(default_factory=PPOConfig)


class Runner:
    def __init__(self, config: TrainConfig, out: Path):
        from motion.io import load_motion
        from sim.randomization import DomainRandomization

        self.config, self.out = config, out
        torch.manual_seed(config.seed)
        motion = load_motion(config.motion)
        self.env = TrackingEnv(
            motion,
            EnvConfig(
                num_envs=config.num_envs,
                residual=config.residual,
                domain_randomization=DomainRandomization(pushes=config.pushes) if config.dr else None,
                body_pos_frame=config.body_pos_frame,
                seed=config.seed,
            ),
        )
        env = self.env
        self.model = ActorCritic(env.obs_dim, env.critic_dim, 23, env.num_terms, config.ppo)
        self.ppo = PPO(self.model, config.ppo)
        self.iteration, self.total_steps = 0, 0
        out.mkdir(parents=True, exist_ok=True)

    # ------------------------------------------------------------------ checkpoints
    def save(self) -> Path:
        path = self.out / "model.pt"
        torch.save(
            {
                "model": self.model.state_dict(),
                "optimizer": self.ppo.optimizer.state_dict(),
                "lr": self.ppo.lr,
                "iteration": self.iteration,
                "total_steps": self.total_steps,
                "sigma": self.env.sigma.state_dict(),
                "curricula": self.env.curricula.state_dict(),
                "obs_dim": self.env.obs_dim,
                "critic_dim": self.env.critic_dim,
                "num_terms": self.env.num_terms,
                "config": json.dumps(asdict(self.config), default=str),
                "base_qp": self._base_qp_record(),
            },
            path,
        )
        return path

    def _base_qp_record(self) -> str:
        """The residual's base QP configuration, so evaluation rebuilds the same base."""
        if not self.config.residual:
            return ""
        from wbc.controller import qp_config_json

        return qp_config_json(self.env.qp[0].config)

    def load(self, path: Path) -> None:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        self.model.load_state_dict(ckpt["model"])
        self.ppo.optimizer.load_state_dict(ckpt["optimizer"])
        self.ppo.lr = float(ckpt["lr"])
        self.iteration, self.total_steps = int(ckpt["iteration"]), int(ckpt["total_steps"])
        self.env.sigma.load_state_dict(ckpt["sigma"])
        self.env.curricula.load_state_dict(ckpt["curricula"])
        log = self.out / "progress.csv"
        if log.exists():  # iterations after the checkpoint were lost with the kill: drop their rows
            lines = log.read_text().splitlines(keepends=True)
            kept = [lines[0]] + [r for r in lines[1:] if int(r.split(",", 1)[0]) <= self.iteration]
            log.write_text("".join(kept))

    # ------------------------------------------------------------------ loop
    def collect(self, obs: np.ndarray, critic: np.ndarray):
        n, steps, model = self.config.num_envs, self.config.steps_per_env, self.model
        buf = {
            k: []
            for k in ("obs", "critic_obs", "actions", "logp", "values", "rewards", "dones", "mu", "sigma")
        }
        episode_lengths, errors = [], []
        for _ in range(steps):
            o, co = torch.from_numpy(obs), torch.from_numpy(critic)
            with torch.no_grad():
                model.obs_norm.update(o)
                model.critic_norm.update(co)
                o, co = model.obs_norm(o), model.critic_norm(co)  # stored normalised (see ppo.py)
                dist = model.distribution_normalized(o)
                action = dist.sample()
                values = model.value_normalized(co)
            next_obs, next_critic, rewards, dones, info = self.env.step(action.numpy().astype(float))
            rewards = rewards.copy()
            time_outs = info["time_outs"]
            if time_outs.any():  # a time-out is not a failure: bootstrap from the state it reached
                with torch.no_grad():
                    boot = model.value(torch.from_numpy(info["terminal_critic_obs"])).numpy()
                rewards[time_outs] += self.config.ppo.gamma * boot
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
            buf["rewards"].append(torch.from_numpy(rewards))
            buf["dones"].append(torch.from_numpy(dones.astype(np.float32)))
            episode_lengths += list(info["episode_steps"][dones])
            errors.append(info["errors"])
            obs, critic = next_obs, next_critic
        with torch.no_grad():
            last_values = model.value(torch.from_numpy(critic)).numpy()
        stacked = {k: torch.stack(v) for k, v in buf.items()}
        adv, ret = gae(
            stacked["rewards"].numpy(), stacked["values"].numpy(), last_values, stacked["dones"].numpy(),
            self.config.ppo.gamma, self.config.ppo.lam,
        )  # fmt: skip
        flat = {k: v.reshape(steps * n, *v.shape[2:]) for k, v in stacked.items()}
        flat["advantages"] = torch.from_numpy(adv.reshape(steps * n, -1)).float()
        flat["returns"] = torch.from_numpy(ret.reshape(steps * n, -1)).float()
        mean_errors = {k: float(np.mean([e[k] for e in errors])) for k in errors[0]}
        return obs, critic, flat, episode_lengths, mean_errors

    def train(self, progress: bool = True) -> Path:
        c = self.config
        log_path = self.out / "progress.csv"
        new_log = not log_path.exists()
        log = log_path.open("a", newline="")
        columns = [
            "iteration",
            "total_steps",
            "wall_s",
            "steps_per_s",
            "episode_length",
            "lr",
            "alpha",
            "theta",
        ]
        columns += [f"reward/{k}" for k in R.TERM_NAMES] + [f"sigma/{k}" for k in R.TRACKING_TERMS]
        columns += ["policy_loss", "value_loss", "entropy", "kl", "lr_mean"]
        writer = csv.DictWriter(log, fieldnames=columns)
        board = SummaryWriter(str(self.out / "tensorboard"))  # same scalars as the CSV, by step
        if new_log:
            writer.writeheader()
        obs, critic = self.env.reset()
        start = time.perf_counter()
        deadline = start + 60.0 * c.minutes if c.minutes else None
        bar = tqdm(
            total=c.max_steps, initial=self.total_steps, disable=not progress, unit="step", desc="train"
        )
        while True:
            if c.max_steps is not None and self.total_steps >= c.max_steps:
                break
            if deadline is not None and time.perf_counter() >= deadline:
                break
            t0 = time.perf_counter()
            obs, critic, batch, lengths, errors = self.collect(obs, critic)
            stats = self.ppo.update(batch)
            self.env.curricula.step()
            steps = c.num_envs * c.steps_per_env
            self.iteration += 1
            self.total_steps += steps
            bar.update(steps)
            row = {
                "iteration": self.iteration,
                "total_steps": self.total_steps,
                "wall_s": round(time.perf_counter() - start, 2),
                "steps_per_s": round(steps / (time.perf_counter() - t0), 1),
                "episode_length": float(np.mean(lengths)) if lengths else "",
                "lr": stats["lr"],
                "alpha": self.env.curricula.alpha,
                "theta": self.env.curricula.theta,
                **{k: stats[k] for k in ("policy_loss", "value_loss", "entropy", "kl", "lr_mean")},
            }
            mean_rewards = batch["rewards"].mean(0).numpy() / self.env.dt
            row.update({f"reward/{k}": float(v) for k, v in zip(R.TERM_NAMES, mean_rewards, strict=True)})
            row.update({f"sigma/{k}": self.env.sigma.sigma[k] for k in R.TRACKING_TERMS})
            writer.writerow(row)
            log.flush()
            for key, value in row.items():
                if key not in ("iteration", "total_steps") and value != "":
                    board.add_scalar(key, float(value), self.total_steps)
            if self.iteration % c.save_every == 0:
                self.save()
        bar.close()
        log.close()
        board.close()
        return self.save()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kungfubot train", description=__doc__.split("\n\n")[0])
    parser.add_argument("motion")
    parser.add_argument(
        "--residual", action="store_true", help="learn a residual on top of the QP controller"
    )
    parser.add_argument("--envs", type=int, default=8)
    parser.add_argument("--steps-per-env", type=int, default=96, help="transitions per env per PPO update")
    parser.add_argument("--minutes", type=float)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--out", type=Path, default=Path("runs/train"))
    parser.add_argument("--resume", type=Path, help="a previous --out folder to continue")
    parser.add_argument(
        "--dr", action="store_true", help="domain randomisation (resampled at every episode start)"
    )
    parser.add_argument(
        "--pushes", action="store_true", help="with --dr: random pushes of 0.1 m/s every 5-10 s"
    )
    parser.add_argument(
        "--body-frame",
        choices=R.BODY_POS_FRAMES,
        default="world",
        help="frame of the body-position rewards: PBHC's world frame, or relative to the root (as E_mpbpe)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: run one training per core)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.minutes is None and args.steps is None:
        parser.error("give --minutes or --steps")
    config = TrainConfig(
        motion=args.motion, num_envs=args.envs, max_steps=args.steps, minutes=args.minutes,
        steps_per_env=args.steps_per_env,
        residual=args.residual, dr=args.dr, pushes=args.pushes, seed=args.seed,
        body_pos_frame=args.body_frame,
        ppo=PPOConfig(zero_action_init=args.residual),  # a residual starts as the QP itself
    )  # fmt: skip
    out = args.resume or args.out
    runner = Runner(config, out)
    if args.resume:
        runner.load(args.resume / "model.pt")
        print(f"resumed {args.resume}: iteration {runner.iteration}, {runner.total_steps} steps")
    with (out / "command.txt").open("a") as f:  # every command that contributed to this run
        f.write("kungfubot train " + " ".join(argv if argv is not None else sys.argv[1:]) + "\n")
    path = runner.train()
    print(
        f"wrote {path} ({runner.total_steps} steps, {runner.iteration} iterations), curve {out / 'progress.csv'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
