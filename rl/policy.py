"""Trained policies as Controllers: ``rl:CKPT`` (PBHC policy) and ``residual:CKPT`` (over QP)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import torch

from motion.format import RobotMotion
from rl.ppo import ActorCritic, PPOConfig
from rl.spaces import (
    ACTION_CLIP,
    ACTION_SCALE,
    RESIDUAL_SCALE,
    command_observation,
    proprio_size,
    proprioception,
    reference_obs_size,
)
from robot.config import load_robot_config, robot_name
from sim.command import Command, CommandError, State


class CheckpointError(ValueError):
    """A policy file (checkpoint, ONNX model or its layout) that cannot be used: the message
    names the file and the field."""


def _first_line(exc: Exception) -> str:
    """An exception's first line, cut to 200 characters: one-line errors from long ones."""
    text = str(exc).strip()
    return text.splitlines()[0][:200] if text else ""


CHECKPOINT_FIELDS = {"model": dict, "obs_dim": int, "critic_dim": int, "num_terms": int, "config": str}


def read_checkpoint(path: Path) -> dict:
    """A training or slim checkpoint, loaded with ``weights_only=True`` (no pickled code
    runs) and checked: CheckpointError names the file and the missing or bad field."""
    if not Path(path).is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        # torch's own message advises weights_only=False, which would run the file's code
        raise CheckpointError(
            f"{path}: not a readable checkpoint (not a torch file, or one holding objects other "
            "than tensors and plain data, which are not loaded: no pickled code runs)"
        ) from None
    except Exception as exc:  # noqa: BLE001 -- torn zips, foreign pickles, refused globals
        raise CheckpointError(
            f"{path}: not a readable checkpoint ({type(exc).__name__}: {_first_line(exc)})"
        ) from None
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"{path}: a checkpoint is a dict, this file holds a {type(ckpt).__name__}")
    for name, kind in CHECKPOINT_FIELDS.items():
        if name not in ckpt:
            raise CheckpointError(
                f"{path}: field '{name}' is missing (fields present: {sorted(map(str, ckpt))})"
            )
        if not isinstance(ckpt[name], kind) or (kind is int and isinstance(ckpt[name], bool)):
            raise CheckpointError(
                f"{path}: field '{name}' must be a {kind.__name__}, got {type(ckpt[name]).__name__}"
            )
    try:
        config = json.loads(ckpt["config"])
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: field 'config' is not JSON ({exc})") from None
    if not isinstance(config, dict) or "residual" not in config:
        raise CheckpointError(f"{path}: field 'config' must be a training config with 'residual'")
    return ckpt


def check_robot(trained_on: str, source: str) -> None:
    """A policy runs on the robot it was trained for (its observation and action sizes)."""
    if trained_on != robot_name():
        raise ValueError(
            f"{source}: a policy for robot {trained_on!r}, the active robot is {robot_name()!r} "
            f"(run with --robot {trained_on})"
        )


class PolicyController:
    """Runs the deterministic actor of a ``kungfubot train`` checkpoint."""

    def __init__(self, checkpoint: str | Path, residual: bool | None = None):
        path = Path(checkpoint)
        if path.is_dir():
            path = path / "model.pt"
        if not path.is_file():
            raise FileNotFoundError(f"policy checkpoint not found: {path}")
        ckpt = read_checkpoint(path)
        check_robot(str(ckpt.get("robot", "g1")), str(path))  # checkpoints before the key: the 23-DoF G1
        train_config = json.loads(ckpt["config"])
        sizes = [int(ckpt[k]) for k in ("obs_dim", "critic_dim", "num_terms")]
        if min(sizes) <= 0 or max(sizes) > 100_000:
            raise CheckpointError(
                f"{path}: fields obs_dim, critic_dim, num_terms = {sizes} are not network sizes"
            )
        model = ActorCritic(sizes[0], sizes[1], load_robot_config().num_dof, sizes[2], PPOConfig())
        try:
            model.load_state_dict(ckpt["model"])
        except (RuntimeError, KeyError, TypeError) as exc:
            raise CheckpointError(
                f"{path}: field 'model' does not fit the recorded sizes ({_first_line(exc)})"
            ) from None
        self._setup(model, train_config, str(ckpt.get("base_qp", "")), residual)
        self.name = ("residual:" if self.residual else "rl:") + str(path)

    @classmethod
    def from_model(cls, model: ActorCritic, train_config: dict, base_qp: str = "") -> PolicyController:
        """A controller around a model in memory (a training's periodic evaluation)."""
        controller = cls.__new__(cls)
        controller._setup(model, train_config, base_qp, None)
        controller.name = "rl:(in training)"
        return controller

    def _setup(self, model: ActorCritic, train_config: dict, base_qp: str, residual: bool | None) -> None:
        self.model = model
        self.model.eval()
        self.residual = bool(train_config["residual"]) if residual is None else residual
        self.actor_obs = str(train_config.get("actor_obs", "pbhc"))
        extra = reference_obs_size(self.actor_obs)
        self.history = (int(model.obs_norm.mean.shape[0]) - 1 - extra) // proprio_size()
        cfg = load_robot_config()
        self.default, self.kp, self.kd = cfg.default_dof_pos, cfg.kp, cfg.kd
        self.base_qp = base_qp
        self.qp = None
        if self.residual:
            from wbc.config import qp_config, qp_config_from_json, qp_config_json
            from wbc.controller import QPController

            if not base_qp and not train_config["residual"]:  # a plain policy run as a residual
                self.base_qp = qp_config_json(qp_config(backend="daqp"))  # the base residual runs get
            self.qp = QPController(qp_config_from_json(self.base_qp))

    def _actor(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.model.act_deterministic(torch.from_numpy(obs)[None])[0].numpy().astype(float)

    def reset(self, motion: RobotMotion, state: State) -> None:
        self.length = max(motion.duration, 1e-6)
        self.motion, self.ref_dof_vel = motion, motion.dof_vel
        self.last_action = np.zeros(len(self.default))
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
        blocks = [self.buffer.ravel(), [min(t / self.length, 1.0)]]
        m = self.motion  # the frame the action is scored on, as in the env
        blocks += command_observation(
            self.actor_obs,
            state.root_pos,
            state.root_quat,
            m,
            self.ref_dof_vel,
            lambda s: min(int(round((t + s) * m.fps)) + 1, m.num_frames - 1),
        )
        obs = np.concatenate(blocks).astype(np.float32)
        if not np.isfinite(obs).all():
            bad = np.flatnonzero(~np.isfinite(obs))
            raise CommandError(f"the policy's observation is non-finite at entries {bad[:8].tolist()}")
        action = self._actor(obs)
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
    return _save(_slim(read_checkpoint(src)), out)


def _save(ckpt: dict, out: str | Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, out)
    return out


def _slim(ckpt: dict) -> dict:
    """The fields a policy needs (no optimiser state)."""
    fields = ("model", "obs_dim", "critic_dim", "num_terms", "config", "total_steps", "iteration", "sigma")
    slim = {k: ckpt[k] for k in fields if k in ckpt}
    slim["robot"] = ckpt.get("robot", "g1")
    if ckpt.get("base_qp"):
        slim["base_qp"] = ckpt["base_qp"]
    return slim


def average_actors(members: list[tuple[str, dict]]) -> dict:
    """A "model soup": the first checkpoint with its actor's weights replaced by the mean of
    every member's (``members``: (source, checkpoint) pairs, the first one's critic,
    normalisers and records kept). The actors must be one network seen through one input:
    the same actor tensors and the same observation normaliser, else CheckpointError names
    the member and the field."""
    if len(members) < 2:
        raise CheckpointError(f"a soup needs two checkpoints or more, got {len(members)}")
    first_source, first = members[0]
    model = first["model"]
    norm_keys = [k for k in model if k.startswith("obs_norm.")]
    for source, ckpt in members[1:]:
        if ckpt["obs_dim"] != first["obs_dim"]:
            raise CheckpointError(
                f"{source}: field 'obs_dim' is {ckpt['obs_dim']}, {first_source}'s is {first['obs_dim']}"
            )
        for key, value in model.items():
            other = ckpt["model"].get(key)
            if other is None or other.shape != value.shape:
                raise CheckpointError(f"{source}: field 'model.{key}' differs in shape from {first_source}'s")
        for key in norm_keys:
            if not torch.equal(ckpt["model"][key], model[key]):
                raise CheckpointError(
                    f"{source}: field 'model.{key}' differs from {first_source}'s: the actors see different "
                    "inputs (a taught actor's normaliser is frozen from the hand-over to PPO on)"
                )
    soup = dict(first)
    soup["model"] = {
        key: torch.stack([c["model"][key] for _, c in members]).mean(dim=0)
        if key.startswith("actor.")
        else value
        for key, value in model.items()
    }
    return soup


def soup_policy(checkpoints: list[str | Path], out: str | Path) -> Path:
    """``python -m rl soup A.pt B.pt ... --out FILE.pt``: the checkpoints' actors averaged
    (``average_actors``; the first one's everything else), written slim."""
    paths = [Path(c) / "model.pt" if Path(c).is_dir() else Path(c) for c in checkpoints]
    return save_soup([(str(p), read_checkpoint(p)) for p in paths], out)


def save_soup(members: list[tuple[str, dict]], out: str | Path) -> Path:
    """``average_actors`` of loaded (source, checkpoint) pairs, written slim to ``out``."""
    return _save(_slim(average_actors(members)), out)


class OnnxActorController(PolicyController):
    """An actor exported by ``export_onnx``: the same observation and action mapping as
    ``PolicyController``, run by onnxruntime (``--controller onnx:FILE.onnx`` with its
    ``FILE.json`` layout beside it)."""

    def __init__(self, path: str | Path):
        path = Path(path)
        layout_path = path.with_suffix(".json")
        try:
            layout = json.loads(layout_path.read_text())
            if not isinstance(layout, dict):
                raise ValueError("not a JSON object")
            self.residual = bool(layout["residual"])
            self.history = int(layout["history"])
        except FileNotFoundError:
            raise CheckpointError(f"{layout_path}: the ONNX actor's layout file is missing") from None
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
            raise CheckpointError(
                f"{layout_path}: not an actor layout ({type(exc).__name__}: {exc})"
            ) from None
        check_robot(str(layout.get("robot", "g1")), str(path))
        self.session = open_onnx(path)
        self.actor_obs = str(layout.get("actor_obs", "pbhc"))
        cfg = load_robot_config()
        self.default, self.kp, self.kd = cfg.default_dof_pos, cfg.kp, cfg.kd
        self.name = f"onnx:{path}"
        self.base_qp = str(layout.get("base_qp", ""))
        self.qp = None
        if self.residual:
            from wbc.config import qp_config_from_json
            from wbc.controller import QPController

            self.qp = QPController(qp_config_from_json(self.base_qp))

    def _actor(self, obs: np.ndarray) -> np.ndarray:
        return self.session.run(None, {"actor_obs": obs[None]})[0][0].astype(float)


def open_onnx(path: Path):
    """An onnxruntime session on one thread; CheckpointError names a file it cannot read."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 -- onnxruntime's own exception types
        raise CheckpointError(
            f"{path}: not a readable ONNX model ({type(exc).__name__}: {_first_line(exc)})"
        ) from None


def export_onnx(checkpoint: str | Path, out: str | Path) -> Path:
    """The deterministic actor (observation normalisation included) as ONNX, input
    ``actor_obs`` (1, obs_dim), output ``action`` (1, J) (the robot's joints), and
    ``out.json`` with its layout."""
    from rl.spaces import actor_obs_layout

    controller = PolicyController(checkpoint)

    class Actor(torch.nn.Module):
        def __init__(self, model):
            super().__init__()
            self.model = model

        def forward(self, x):
            return self.model.act_deterministic(x)

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    obs_dim = int(controller.model.obs_norm.mean.shape[0])
    torch.onnx.export(
        Actor(controller.model),
        torch.zeros(1, obs_dim),
        out,
        input_names=["actor_obs"],
        output_names=["action"],
        dynamo=False,
    )
    layout = {
        "format": "kungfubot",
        "robot": robot_name(),
        "residual": controller.residual,
        "history": controller.history,
        "action_scale": ACTION_SCALE,
        "residual_scale": RESIDUAL_SCALE,
        "action_clip": ACTION_CLIP,
        "actor_obs": controller.actor_obs,
        "observation": [
            {"name": n, "size": k} for n, k in actor_obs_layout(controller.history, controller.actor_obs)
        ],
    }
    if controller.base_qp:
        layout["base_qp"] = controller.base_qp
    out.with_suffix(".json").write_text(json.dumps(layout, indent=1))
    return out
