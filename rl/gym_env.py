"""A gymnasium view of one tracking env, for stable-baselines3 as a plain symmetric baseline.

``TrackingGymEnv`` wraps a one-world ``TrackingEnv``: the observation is the actor
observation, the reward the sum of the reward terms, ``terminated`` a fall or a strayed
body, ``truncated`` the end of the clip. It passes SB3's ``check_env``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from motion.format import RobotMotion
from rl.env import EnvConfig, TrackingEnv
from rl.spaces import num_actions


class TrackingGymEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, motion: RobotMotion, config: EnvConfig | None = None):
        config = config or EnvConfig()
        config.num_envs = 1
        self.env = TrackingEnv(motion, config)
        high = np.full(self.env.obs_dim, np.inf, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(num_actions(),), dtype=np.float32)
        self.action_gain = 4.0  # SB3 squashes to [-1, 1]; 4 x 0.25 = 1 rad of joint offset at most

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.rng = np.random.default_rng(seed)
        obs, _ = self.env.reset()
        return obs[0], {}

    def step(self, action):
        obs, _, rewards, dones, info = self.env.step(self.action_gain * np.asarray(action, dtype=float)[None])
        truncated = bool(info["time_outs"][0])
        terminated = bool(dones[0]) and not truncated
        return obs[0], float(rewards[0].sum()), terminated, truncated, {"errors": info["errors"]}
