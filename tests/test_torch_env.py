"""The torch env (``rl.torch_env``) against the numpy env (``rl.env``, the reference): its
quaternion helpers and PBHC terms on random inputs, then the whole env on the same states
(MuJoCo Warp's CPU device against MuJoCo; the gpu extra, skipped without it)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from rl import rewards as R
from robot import rotations
from robot import rotations_torch as rt


def _quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_the_torch_quaternion_helpers_are_the_numpy_ones():
    rng = np.random.default_rng(0)
    a, b, v = _quats(rng, 50), _quats(rng, 50), rng.normal(size=(50, 3))
    ta, tb, tv = (torch.from_numpy(x) for x in (a, b, v))
    np.testing.assert_allclose(rt.conjugate(ta).numpy(), rotations.conjugate(a), atol=1e-12)
    np.testing.assert_allclose(rt.multiply(ta, tb).numpy(), rotations.multiply(a, b), atol=1e-12)
    np.testing.assert_allclose(rt.rotate(ta, tv).numpy(), rotations.rotate(a, v), atol=1e-12)
    np.testing.assert_allclose(rt.rotate_inverse(ta, tv).numpy(), rotations.rotate_inverse(a, v), atol=1e-12)
    np.testing.assert_allclose(rt.to_matrix(ta).numpy(), rotations.to_matrix(a), atol=1e-12)
    np.testing.assert_allclose(rt.yaw(ta).numpy(), rotations.yaw(a), atol=1e-12)
    from rl.env import _rot_angle

    np.testing.assert_allclose(rt.angle_between(ta, tb).numpy(), _rot_angle(a, b), atol=1e-9)


def _random_step(rng, n=6, bodies=24, joints=23):
    """A step's arrays as the env builds them, random but in their ranges."""
    s = {
        "body_pos": rng.normal(size=(n, bodies, 3)),
        "ref_body_pos": rng.normal(size=(n, bodies, 3)),
        "body_rot_angle": rng.uniform(0, 1, size=(n, bodies)),
        "body_vel": rng.normal(size=(n, bodies, 3)),
        "ref_body_vel": rng.normal(size=(n, bodies, 3)),
        "body_ang_vel": rng.normal(size=(n, bodies, 3)),
        "ref_body_ang_vel": rng.normal(size=(n, bodies, 3)),
        "dof_pos": rng.normal(size=(n, joints)) * 2,
        "ref_dof_pos": rng.normal(size=(n, joints)),
        "dof_vel": rng.normal(size=(n, joints)) * 30,
        "ref_dof_vel": rng.normal(size=(n, joints)),
        "torque": rng.normal(size=(n, joints)) * 80,
        "foot_contact": rng.random((n, 2)) < 0.5,
        "ref_contact": (rng.random((n, 2)) < 0.5).astype(float),
        "foot_vel_xy": rng.normal(size=(n, 2, 2)),
        "foot_force": rng.uniform(0, 800, size=(n, 2)),
        "foot_force_xyz": rng.normal(size=(n, 2, 3)) * 100,
        "collisions": rng.integers(0, 3, size=n),
        "touchdown": (rng.random((n, 2)) < 0.3).astype(float),
        "air_time": rng.uniform(0, 1, size=(n, 2)),
        "terminated": rng.random(n) < 0.2,
        "action": rng.normal(size=(n, joints)),
        "last_action": rng.normal(size=(n, joints)),
    }
    return s


@pytest.mark.parametrize("frame", R.BODY_POS_FRAMES)
def test_the_torch_reward_terms_are_the_numpy_ones(frame):
    from rl import torch_env as T
    from robot.config import load_robot_config

    cfg = load_robot_config()
    rng = np.random.default_rng(1)
    s = _random_step(rng)
    upper = np.zeros(24, dtype=bool)
    upper[12:] = True
    feet = np.zeros(24, dtype=bool)
    feet[[5, 11]] = True
    limits = {
        "dof_lower": cfg.dof_lower,
        "dof_upper": cfg.dof_upper,
        "velocity": cfg.velocity_limit,
        "effort": cfg.effort_limit,
    }
    ts = {k: torch.as_tensor(v) for k, v in s.items()}
    tl = {k: torch.as_tensor(v) for k, v in limits.items()}
    sigma = R.AdaptiveSigma()
    errors = R.tracking_errors(s, upper, ~upper, feet, frame)
    terrors = T.tracking_errors(
        ts, torch.as_tensor(upper), torch.as_tensor(~upper), torch.as_tensor(feet), frame
    )
    for name in errors:
        np.testing.assert_allclose(terrors[name].numpy(), errors[name], rtol=1e-10, err_msg=name)
    pen, tpen = R.penalties(s, limits), T.penalties(ts, tl)
    assert set(pen) == set(tpen)
    for name in pen:
        np.testing.assert_allclose(tpen[name].numpy(), pen[name], rtol=1e-10, atol=1e-12, err_msg=name)
    assert pen["dof_pos_limits"].max() > 0 and pen["stumble"].max() > 0  # the clipped terms were active
    np.testing.assert_allclose(
        T.reward_vector(terrors, tpen, sigma, 0.37, 0.02).numpy(),
        R.reward_vector(errors, pen, sigma, 0.37, 0.02),
        rtol=1e-10,
        atol=1e-14,
    )


pytest.importorskip("mujoco_warp", reason='the gpu extra is not installed (pip install -e ".[gpu]")')


def _squat(frames: int | None = None):
    """slow_squat (its first ``frames``) 2 mm lower: its soles in the floor
    (tests/test_warp_batch.py says why)."""
    from motion.io import load_motion

    motion = load_motion("slow_squat").slice(0, frames)
    return dataclasses.replace(motion, root_pos=motion.root_pos - np.array([0.0, 0.0, 0.002]))


@pytest.mark.parametrize("actor_obs, frame", [("reference", "root-xy"), ("preview", "world")])
def test_the_torch_env_observes_and_rewards_as_the_numpy_env(actor_obs, frame):
    from rl.env import EnvConfig, TrackingEnv
    from rl.torch_env import TorchTrackingEnv

    def config(backend):
        return EnvConfig(num_envs=3, backend=backend, actor_obs=actor_obs, body_pos_frame=frame, seed=4)

    # 16 frames: episodes time out and restart within the 30 steps
    ref, dev = TrackingEnv(_squat(16), config("mujoco")), TorchTrackingEnv(_squat(16), config("warp"))
    assert (dev.obs_dim, dev.critic_dim, dev.num_terms) == (ref.obs_dim, ref.critic_dim, ref.num_terms)
    (obs_a, critic_a), (obs_b, critic_b) = ref.reset(), dev.reset()
    np.testing.assert_array_equal(dev.frame.numpy(), ref.frame)  # the same RSI draws
    np.testing.assert_allclose(obs_b.numpy(), obs_a, atol=1e-4)
    np.testing.assert_allclose(critic_b.numpy(), critic_a, atol=1e-4)
    actions = np.random.default_rng(2).normal(scale=0.3, size=(30, 3, ref.cfg.num_dof))
    resets = 0
    for a in actions:
        obs_a, critic_a, rew_a, done_a, info_a = ref.step(a)
        obs_b, critic_b, rew_b, done_b, info_b = dev.step(torch.as_tensor(a, dtype=torch.float32))
        np.testing.assert_array_equal(done_b.numpy(), done_a)
        resets += int(done_a.sum())
        if info_a["terminal_critic_obs"] is not None:
            np.testing.assert_allclose(
                info_b["terminal_critic_obs"].numpy(), info_a["terminal_critic_obs"], atol=5e-3
            )
        np.testing.assert_allclose(obs_b.numpy(), obs_a, atol=5e-3)
        np.testing.assert_allclose(critic_b.numpy(), critic_a, atol=5e-3)
        np.testing.assert_allclose(rew_b.numpy(), rew_a, atol=5e-4, rtol=2e-3)
        for name, value in info_a["errors"].items():
            assert info_b["errors"][name] == pytest.approx(value, rel=5e-3, abs=1e-6), name
    assert dev.sigma.sigma == pytest.approx(ref.sigma.sigma, rel=1e-3)
    assert dev.curricula.alpha == pytest.approx(ref.curricula.alpha, rel=1e-9)
    assert np.abs(rew_a).sum() > 0 and resets >= 3


def test_domain_randomisation_draws_each_reset_from_the_bank():
    from rl.env import EnvConfig
    from rl.torch_env import TorchTrackingEnv
    from sim.randomization import DomainRandomization
    from sim.warp_batch import RANDOMISED_FIELDS

    env = TorchTrackingEnv(
        _squat(),
        EnvConfig(num_envs=4, backend="warp", domain_randomization=DomainRandomization(), dr_bank=16),
    )
    _, critic = env.reset()
    picks = env.bank_index.clone()
    for name in RANDOMISED_FIELDS:
        np.testing.assert_allclose(
            env.views[name].numpy(),
            env.bank.fields[name][picks].numpy().reshape(env.views[name].shape),
            rtol=1e-6,
        )
    np.testing.assert_allclose(critic[:, -8:].numpy(), env.bank.physical[picks].numpy(), rtol=1e-6)
    assert len(set(env.bank.physical[:, 0].tolist())) == 16  # the bank's frictions differ
    env._reset_envs(torch.arange(4))
    assert not torch.equal(env.bank_index, picks)  # a reset draws again
    before = env.bank.physical.clone()
    env.rng.bit_generator.state = np.random.default_rng(9).bit_generator.state  # as rl.checkpoint.reseed
    env.reseed(9)
    assert not torch.equal(env.bank.physical, before)  # a reseeded branch draws another bank
