"""Training checkpoints (``model.pt``): what a run writes and how ``--resume`` takes it up.

Written to ``model.pt.partial`` and renamed, so a killed run never leaves half a file;
loaded with ``torch.load(weights_only=True)``. A checkpoint holds the networks, the
optimiser, the learning rate, the counters, sigma, the curricula, the teacher's phase,
the random streams (trainer, env, torch) and, for a residual, its base QP's configuration.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from robot.config import robot_name

if TYPE_CHECKING:
    from rl.train import Runner


def save(runner: Runner, path: Path | None = None) -> Path:
    path = path or runner.out / "model.pt"
    partial = path.with_suffix(".pt.partial")  # written whole, then renamed: never half a checkpoint
    torch.save(
        {
            "model": runner.model.state_dict(),
            "optimizer": runner.ppo.optimizer.state_dict(),
            "lr": runner.ppo.lr,
            "iteration": runner.iteration,
            "total_steps": runner.total_steps,
            "sigma": runner.env.sigma.state_dict(),
            "curricula": runner.env.curricula.state_dict(),
            "obs_dim": runner.env.obs_dim,
            "critic_dim": runner.env.critic_dim,
            "num_terms": runner.env.num_terms,
            "robot": robot_name(),
            "phase": runner.phase,
            "phase_iterations": runner.phase_iterations,
            "labels": runner.dagger.total if runner.dagger is not None else 0,
            "config": json.dumps(asdict(runner.config), default=str),
            "base_qp": base_qp_record(runner),
            "rng": rng_states(runner),
            **start_sampler_record(runner),
            **({"actor_ema": runner.ema_actor.state_dict()} if runner.ema_actor is not None else {}),
        },
        partial,
    )
    partial.replace(path)
    return path


def rng_states(runner: Runner) -> dict:
    """The random streams a resumed run continues (the env's where it runs in-process)."""
    states = {"train": runner.rng.bit_generator.state, "torch": torch.get_rng_state()}
    device = getattr(runner.env, "device", None)
    if device is not None and device.type == "cuda":  # PPO's action noise on the device
        states["cuda"] = torch.cuda.get_rng_state(device)
    env_rng = getattr(runner.env, "rng", None)
    if env_rng is not None:
        states["env"] = env_rng.bit_generator.state
    return states


def start_sampler_record(runner: Runner) -> dict:
    """The failure profile of adaptive sampling (in-process env only: workers keep their own)."""
    sampler = getattr(runner.env, "start_sampler", None)
    return {"start_sampler": sampler.state_dict()} if sampler is not None and sampler.adaptive else {}


def set_rng_states(runner: Runner, states: dict) -> None:
    runner.rng.bit_generator.state = states["train"]
    torch.set_rng_state(states["torch"])
    device = getattr(runner.env, "device", None)
    if "cuda" in states and device is not None and device.type == "cuda":
        torch.cuda.set_rng_state(states["cuda"], device)
    if "env" in states and getattr(runner.env, "rng", None) is not None:
        runner.env.rng.bit_generator.state = states["env"]


def reseed(runner: Runner, seed: int) -> None:
    """New random streams for a resumed run (``--reseed``): the training's, torch's and the
    env's generators (set in place: the env's start sampler draws from the same one), as a
    fresh run of ``seed`` seeds them. Two resumes of one checkpoint with different seeds are
    two branches of the same policy (a hand-over's ``handover.pt``)."""
    runner.rng.bit_generator.state = np.random.default_rng(seed + 1).bit_generator.state
    torch.manual_seed(seed)  # every device's generator
    if getattr(runner.env, "rng", None) is not None:
        runner.env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
    env_reseed = getattr(runner.env, "reseed", None)  # rl.torch_env: its DR bank and noise seeds
    if env_reseed is not None:
        env_reseed(seed)


def base_qp_record(runner: Runner) -> str:
    """The residual's base QP configuration, so evaluation rebuilds the same base."""
    if not runner.config.residual:
        return ""
    from wbc.config import qp_config_json

    return qp_config_json(runner.env.base_qp_config)


# what the rewards are: a resumed run must keep them (its sigma and critic learned them)
REWARD_FIELDS = ("sigma", "reward_off", "body_pos_frame", "penalty_alpha_max")


def check_same_rewards(runner: Runner, recorded: dict, path: Path) -> None:
    from rl.train import TrainConfig

    for name in REWARD_FIELDS:
        was = recorded.get(name, getattr(TrainConfig(), name))  # a checkpoint before the field: its default
        now = getattr(runner.config, name)
        if (list(was) if isinstance(was, list | tuple) else was) != (
            list(now) if isinstance(now, tuple) else now
        ):
            raise ValueError(
                f"{path}: the run trained with {name} = {was!r}; resume it with the same, not {now!r}"
            )


def restore_weights(runner: Runner, ckpt: dict) -> None:
    """A checkpoint's networks (actor, critic, action std, normalisers), Adam state and
    learning rate into the runner, in place: what ``load`` and a rollback
    (``rl.evaluation.Evaluation.roll_back``) both restore."""
    runner.model.load_state_dict(ckpt["model"])
    runner.ppo.optimizer.load_state_dict(ckpt["optimizer"])
    runner.ppo.lr = float(ckpt["lr"])


def load(runner: Runner, path: Path) -> None:
    from rl.policy import check_robot, read_checkpoint

    ckpt = read_checkpoint(path)
    check_robot(str(ckpt.get("robot", "g1")), str(path))
    check_same_rewards(runner, json.loads(ckpt["config"]), path)
    if runner.config.backend == "warp" and str(ckpt.get("phase")) == "dagger":
        raise ValueError(
            f"{path}: a DAgger-stage checkpoint; the warp backend has no QP teacher (resume the hand-over's "
            "handover.pt, or a checkpoint past it)"
        )
    if runner.config.backend == "warp" and runner.config.teacher and runner.config.teacher_config.bc_coef > 0:
        raise ValueError("--backend warp has no QP teacher for kickstarting's labels (bc_coef > 0)")
    restore_weights(runner, ckpt)
    runner.iteration, runner.total_steps = int(ckpt["iteration"]), int(ckpt["total_steps"])
    runner.env.sigma.load_state_dict(ckpt["sigma"])
    runner.env.curricula.load_state_dict(ckpt["curricula"])
    if "rng" in ckpt:
        set_rng_states(runner, ckpt["rng"])
    sampler = getattr(runner.env, "start_sampler", None)
    if "start_sampler" in ckpt and sampler is not None and sampler.adaptive:
        sampler.load_state_dict(ckpt["start_sampler"])
    runner.phase = str(ckpt.get("phase", "ppo"))
    if "actor_ema" in ckpt:
        runner.ema_actor = copy.deepcopy(runner.model.actor).requires_grad_(False)
        runner.ema_actor.load_state_dict(ckpt["actor_ema"])
    runner.phase_iterations = int(ckpt.get("phase_iterations", 0))
    if runner.config.teacher and runner.phase != "dagger":
        runner.env.set_labelling(runner.config.teacher_config.bc_coef > 0)
        runner.ppo.config = dataclasses.replace(
            runner.ppo.config, min_lr=runner.config.teacher_config.ppo_min_lr
        )
    if runner.dagger is not None:  # the aggregate itself is not saved: a resumed DAgger starts it anew
        runner.dagger.total = int(ckpt.get("labels", 0))
        if runner.learner is not None:  # the regression goes on from the saved (averaged) actor
            runner.learner.load_state_dict(runner.model.actor.state_dict())
    log = runner.out / "progress.csv"
    if log.exists():  # iterations after the checkpoint were lost with the kill: drop their rows
        lines = log.read_text().splitlines(keepends=True)
        kept = [lines[0]] + [r for r in lines[1:] if int(r.split(",", 1)[0]) <= runner.iteration]
        log.write_text("".join(kept))
        from rl.evaluation import best_evaluation

        runner.best = best_evaluation(kept)  # best.pt is replaced only by a better evaluation
    runner.evaluation.load_top()
