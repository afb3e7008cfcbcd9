"""A PBHC-exported ONNX policy as a Controller (``--controller onnx:PATH``).

Deploy contract of PBHC's motion-tracking actor (see ../shared/data/README.md):

* 50 Hz control. Target ``q* = clip(a, +-100) * 0.25 + q_default``; the motor applies
  ``kp (q* - q) - kd dq`` (zero velocity target) with the config gains.
* Observation (380 floats): six terms concatenated in sorted name order --
  ``actions`` (previous action, 23), ``base_ang_vel`` (pelvis frame, x0.25),
  ``dof_pos`` (q - q_default, 23), ``dof_vel`` (x0.05, 23), ``history_actor`` (304),
  ``projected_gravity`` (3), ``ref_motion_phase`` (t / clip length, in [0, 1]).
* ``history_actor``: the same six terms (sorted, without the history itself), each
  holding its 4 previous values newest first, term after term. The current step enters
  the history only after the observation is built. On reset the history holds copies of
  the reset state with the phase history zeroed. Everything is clipped to +-100.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

from motion.format import RobotMotion
from robot.config import load_robot_config
from sim.command import Command, State

ACTION_SCALE = 0.25
ACTION_CLIP = 100.0
OBS_CLIP = 100.0
HISTORY = 4
ANG_VEL_SCALE = 0.25
DOF_VEL_SCALE = 0.05


class OnnxPolicy:
    name = "onnx"

    def __init__(self, path: str | Path):

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"ONNX policy not found: {path}")
        from robot.config import robot_name

        if robot_name() != "g1":
            raise ValueError(
                f"{path}: PBHC's policies drive the 23-DoF G1 (--robot g1), not {robot_name()!r}"
            )
        from rl.policy import CheckpointError, open_onnx

        self.session = open_onnx(path)
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or not inputs[0].shape or not isinstance(inputs[0].shape[-1], int):
            raise CheckpointError(
                f"{path}: PBHC's policy has one input (1, N); this model has {[i.shape for i in inputs]}"
            )
        self.input_name = inputs[0].name
        self.obs_dim = int(inputs[0].shape[-1])
        cfg = load_robot_config()
        self.kp, self.kd = cfg.kp, cfg.kd
        self.default = cfg.default_dof_pos
        self.num_dof = cfg.num_dof
        expected = self._term_dims_total() * (1 + HISTORY)
        if self.obs_dim != expected:
            raise ValueError(
                f"{path}: policy expects {self.obs_dim} observations, PBHC layout gives {expected}"
            )
        self.path = path

    def _term_dims_total(self) -> int:
        return self.num_dof * 3 + 3 + 3 + 1

    def _terms(self, state: State, phase: float) -> dict[str, np.ndarray]:
        return {
            "actions": self.last_action,
            "base_ang_vel": state.root_ang_vel_local * ANG_VEL_SCALE,
            "dof_pos": state.dof_pos - self.default,
            "dof_vel": state.dof_vel * DOF_VEL_SCALE,
            "projected_gravity": state.projected_gravity,
            "ref_motion_phase": np.array([phase]),
        }

    def reset(self, motion: RobotMotion, state: State) -> None:
        self.clip_length = max(motion.duration, 1e-6)
        self.last_action = np.zeros(self.num_dof)
        initial = self._terms(state, 0.0)
        initial["ref_motion_phase"] = np.zeros(1)
        self.history = {k: deque([v.copy()] * HISTORY, maxlen=HISTORY) for k, v in initial.items()}

    def observation(self, state: State, t: float) -> np.ndarray:
        phase = min(max(t / self.clip_length, 0.0), 1.0)
        terms = self._terms(state, phase)
        history = np.concatenate([np.concatenate(list(self.history[k])) for k in sorted(self.history)])
        named = dict(terms, history_actor=history)
        obs = np.concatenate([named[k] for k in sorted(named)])
        for k, v in terms.items():
            self.history[k].appendleft(v.copy())
        return np.clip(obs, -OBS_CLIP, OBS_CLIP).astype(np.float32)

    def act(self, state: State, t: float) -> Command:
        obs = self.observation(state, t)
        action = self.session.run(None, {self.input_name: obs[None]})[0][0].astype(float)
        self.last_action = action
        target = np.clip(action, -ACTION_CLIP, ACTION_CLIP) * ACTION_SCALE + self.default
        return Command.position(target, self.kp, self.kd)
