"""Trained policies as Controllers: ``rl:CKPT`` (PBHC policy) and ``residual:CKPT`` (over QP)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from motion.config import load_robot_config
from motion.format import RobotMotion
from rl.env import ACTION_CLIP, ACTION_SCALE, PROPRIO, RESIDUAL_SCALE, proprioception
from rl.ppo import ActorCritic, PPOConfig
from sim.command import Command, State


class PolicyController:
    """Runs the deterministic actor of a ``kungfubot train`` checkpoint."""

    def __init__(self, checkpoint: str | Path, residual: bool | None = None):
        path = Path(checkpoint)
        if path.is_dir():
            path = path / "model.pt"
        if not path.is_file():
            raise FileNotFoundError(f"policy checkpoint not found: {path}")
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        train_config = json.loads(ckpt["config"])
        self.residual = bool(train_config["residual"]) if residual is None else residual
        self.model = ActorCritic(
            int(ckpt["obs_dim"]), int(ckpt["critic_dim"]), 23, int(ckpt["num_terms"]), PPOConfig()
        )
        self.model.load_state_dict(ckpt["model"])
        self.model.eval()
        self.history = (int(ckpt["obs_dim"]) - 1) // PROPRIO
        cfg = load_robot_config()
        self.default, self.kp, self.kd = cfg.default_dof_pos, cfg.kp, cfg.kd
        self.name = ("residual:" if self.residual else "rl:") + str(path)
        self.qp = None
        if self.residual:
            from wbc.controller import QPController

            self.qp = QPController()

    def reset(self, motion: RobotMotion, state: State) -> None:
        self.length = max(motion.duration, 1e-6)
        self.last_action = np.zeros(23)
        self.buffer = np.tile(proprioception(state, self.last_action, self.default), (self.history, 1))
        if self.qp is not None:
            self.qp.reset(motion, state)
        self.stats = {}
        self._fresh = True

    def act(self, state: State, t: float) -> Command:
        if not self._fresh:  # the newest history entry: this state with the previous action
            self.buffer = np.roll(self.buffer, 1, axis=0)
            self.buffer[0] = proprioception(state, self.last_action, self.default)
        self._fresh = False
        obs = np.concatenate([self.buffer.ravel(), [min(t / self.length, 1.0)]]).astype(np.float32)
        with torch.no_grad():
            action = self.model.act_deterministic(torch.from_numpy(obs)[None])[0].numpy().astype(float)
        if self.qp is not None:
            command = self.qp.act(state, t)
            command.q = command.q + RESIDUAL_SCALE * np.clip(action, -ACTION_CLIP, ACTION_CLIP)
            self.stats = self.qp.stats
        else:
            command = Command.position(
                self.default + ACTION_SCALE * np.clip(action, -ACTION_CLIP, ACTION_CLIP), self.kp, self.kd
            )
        self.last_action = action
        return command


def export_policy(checkpoint: str | Path, out: str | Path) -> Path:
    """A slim copy of a training checkpoint (networks, normalisers, dimensions, config; no
    optimiser state) that ``rl:`` / ``residual:`` load, e.g. into ``assets/policies/NAME/``."""
    src = Path(checkpoint)
    src = src / "model.pt" if src.is_dir() else src
    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    slim = {
        k: ckpt[k]
        for k in (
            "model",
            "obs_dim",
            "critic_dim",
            "num_terms",
            "config",
            "total_steps",
            "iteration",
            "sigma",
        )
    }
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(slim, out)
    return out
