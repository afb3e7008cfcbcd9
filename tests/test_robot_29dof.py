"""The 29-DoF G1 (``--robot g1_29dof``: the wrists actuated) beside the 23-DoF one: the
motion layer moves motions across, and the world, QP, env and policies follow the
config's joint list."""

from __future__ import annotations

import json

import numpy as np
import pytest

from motion.io import load_motion, save_motion
from motion.io.csv import G1_29DOF_JOINT_NAMES
from robot.config import ROBOT_ENV, load_robot_config


@pytest.fixture
def g1_29dof(monkeypatch):
    """The 29-DoF G1 active for one test (the variable is restored after it)."""
    monkeypatch.setenv(ROBOT_ENV, "g1_29dof")
    return load_robot_config()


def test_the_qp_tracks_front_kick_on_the_29dof_robot(tmp_path, monkeypatch):
    from benchmarks.cli import main

    monkeypatch.setenv(ROBOT_ENV, "g1")  # restored after the test: --robot sets it for the process
    out = tmp_path / "track.json"
    assert (
        main(
            [
                "track",
                "front_kick",
                "--robot",
                "g1_29dof",
                "--controller",
                "qp",
                "--quiet",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    result = json.loads(out.read_text())
    assert result["robot"] == "g1_29dof"
    assert result["mean"]["elr"] == 1.0
    assert result["mean"]["E_mpbpe_mm"] < 10.0  # as on the 23-DoF G1 (2 mm): the wrists held still


def test_motions_cross_between_the_robots(tmp_path, g1_29dof, monkeypatch):
    """A 23-DoF motion on the 29-DoF G1 holds the wrists at their default; a 29-column CSV
    keeps its wrist columns there and drops them on the 23-DoF G1."""
    cfg = g1_29dof
    assert cfg.num_dof == 29 and cfg.joint_names == G1_29DOF_JOINT_NAMES
    kick = load_motion("front_kick")  # stored with the 23-DoF G1's joint names
    wrists = [j for j, n in enumerate(cfg.joint_names) if "wrist" in n]
    assert kick.dof_pos.shape[1] == 29
    np.testing.assert_array_equal(
        kick.dof_pos[:, wrists], np.broadcast_to(cfg.default_dof_pos[wrists], (kick.num_frames, 6))
    )
    kick.dof_pos[:, wrists] = 0.3  # a wrist motion the 29-DoF G1 can perform
    csv = save_motion(kick, tmp_path / "kick.csv", dof=29)
    back = load_motion(csv, fps=kick.fps)
    np.testing.assert_array_equal(back.dof_pos, kick.dof_pos)
    npz = save_motion(kick, tmp_path / "kick.npz")
    monkeypatch.setenv(ROBOT_ENV, "g1")
    on_23 = load_motion(npz)
    assert on_23.dof_pos.shape[1] == 23
    names_23 = load_robot_config().joint_names
    np.testing.assert_array_equal(
        on_23.dof_pos, kick.dof_pos[:, [cfg.joint_names.index(n) for n in names_23]]
    )
    np.testing.assert_array_equal(load_motion(csv, fps=kick.fps).dof_pos, on_23.dof_pos)


def test_env_training_and_policy_follow_the_joint_list(tmp_path, g1_29dof, monkeypatch):
    """On the 29-DoF G1 the PBHC env observes and acts on 29 joints, a training runs end to
    end and its policy drives the 29 joints; on the other robot the checkpoint is refused
    with a message that names the flag."""
    from rl.env import EnvConfig, TrackingEnv
    from rl.policy import PolicyController
    from rl.spaces import proprio_size
    from rl.train import Runner, TrainConfig
    from sim.rollout import rollout

    env = TrackingEnv(load_motion("slow_squat"), EnvConfig(num_envs=2))
    assert proprio_size() == 3 * 29 + 6 and env.obs_dim == 5 * proprio_size() + 1
    env.reset()
    # a wrist action moves that wrist's PD target (q* = q_default + 0.25 a): the joint follows
    wrist = g1_29dof.joint_names.index("left_wrist_pitch_joint")
    action = np.zeros((2, 29))
    action[:, wrist] = 2.0
    for _ in range(10):
        obs, *_ = env.step(action)
    assert obs.shape == (2, env.obs_dim) and np.isfinite(obs).all()
    assert env.batch_state.dof_pos[0, wrist] == pytest.approx(g1_29dof.default_dof_pos[wrist] + 0.5, abs=0.1)

    out = tmp_path / "run"
    Runner(TrainConfig(motion="slow_squat", num_envs=2, steps_per_env=8, max_steps=32), out).train(
        progress=False
    )
    traj = rollout(PolicyController(out / "model.pt"), load_motion("slow_squat").slice(0, 20))
    assert traj.achieved.dof_pos.shape[1] == 29
    from rl.policy import OnnxActorController, export_onnx

    onnx = export_onnx(out / "model.pt", tmp_path / "actor.onnx")
    assert json.loads(onnx.with_suffix(".json").read_text())["robot"] == "g1_29dof"
    exported = rollout(OnnxActorController(onnx), load_motion("slow_squat").slice(0, 20))
    np.testing.assert_allclose(exported.achieved.dof_pos, traj.achieved.dof_pos, atol=1e-4)
    monkeypatch.setenv(ROBOT_ENV, "g1")
    with pytest.raises(ValueError, match="a policy for robot 'g1_29dof'.*--robot g1_29dof"):
        PolicyController(out / "model.pt")
