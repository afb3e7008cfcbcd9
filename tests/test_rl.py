"""RL pieces: adaptive sigma, per-head GAE, observation layout, resume, a short end-to-end run."""

import csv

import numpy as np
import pytest
import torch

from motion.io import load_motion
from rl import rewards as R
from rl.env import EnvConfig, TrackingEnv
from rl.ppo import gae
from rl.spaces import actor_layout, critic_extra_size, proprio_size


def test_adaptive_sigma_is_non_increasing_and_follows_the_ema():
    sigma = R.AdaptiveSigma(initial={"a": 1.0, "b": 1.0}, ema=0.1)
    history = []
    errors = [0.5, 2.0, 0.2, 3.0, 0.1]
    x_hat = 1.0
    for e in errors:
        sigma.update({"a": e, "b": 5.0})
        x_hat = 0.9 * x_hat + 0.1 * e
        assert sigma.x_hat["a"] == pytest.approx(x_hat)
        assert sigma.sigma["a"] == pytest.approx(min(history[-1] if history else 1.0, x_hat))
        history.append(sigma.sigma["a"])
    assert all(b <= a for a, b in zip(history, history[1:], strict=False))
    assert sigma.sigma["b"] == 1.0  # errors above sigma never raise it
    fixed = R.AdaptiveSigma(initial={"a": 1.0}, ema=0.5, fixed=True)
    fixed.update({"a": 0.0})
    assert fixed.sigma["a"] == 1.0 and fixed.x_hat["a"] == 0.5


def test_gae_per_head_matches_a_hand_computed_case():
    gamma, lam = 0.9, 0.5
    rewards = np.array([[[1.0, 0.0]], [[0.0, 2.0]]])  # (T=2, N=1, K=2)
    values = np.array([[[0.5, 1.0]], [[0.2, 0.4]]])
    last = np.array([[1.0, 3.0]])
    dones = np.array([[0.0], [1.0]])  # the second transition ends the episode
    adv, ret = gae(rewards, values, last, dones, gamma, lam)
    d1 = rewards[1, 0] - values[1, 0]  # no bootstrap after the end
    d0 = rewards[0, 0] + gamma * values[1, 0] - values[0, 0]
    np.testing.assert_allclose(adv[1, 0], d1)
    np.testing.assert_allclose(adv[0, 0], d0 + gamma * lam * d1)
    np.testing.assert_allclose(ret, adv + values)
    assert adv.shape[-1] == 2  # one advantage per reward term


@pytest.fixture(scope="module")
def env():
    from motion.io import load_motion

    return TrackingEnv(load_motion("slow_squat"), EnvConfig(num_envs=2, seed=1))


def test_observation_layout_matches_its_documentation(env):
    obs, critic = env.reset()
    layout = actor_layout(env.config.history)
    assert obs.shape == (2, sum(size for _, size in layout)) == (2, env.obs_dim)
    assert critic.shape == (2, env.obs_dim + critic_extra_size())
    state = env.states[0]
    np.testing.assert_allclose(obs[0, :23], state.dof_pos - env.cfg.default_dof_pos, atol=1e-6)
    np.testing.assert_allclose(obs[0, 46:49], 0.25 * state.root_ang_vel_local, atol=1e-6)
    np.testing.assert_allclose(obs[0, 49:52], state.projected_gravity, atol=1e-6)
    np.testing.assert_allclose(
        obs[0, proprio_size() : 2 * proprio_size()], obs[0, : proprio_size()]
    )  # reset history = copies
    assert obs[0, -1] == pytest.approx(env.frame[0] / (env.T - 1))
    action = np.full((2, 23), 0.1)
    obs2, _, rewards, dones, info = env.step(action)
    assert rewards.shape == (2, len(R.TERM_NAMES))
    np.testing.assert_allclose(obs2[0, 52:75], 0.1, atol=1e-6)  # last action
    np.testing.assert_allclose(
        obs2[0, proprio_size() : 2 * proprio_size()], obs[0, : proprio_size()], atol=1e-6
    )  # shifted history


def test_train_resume_and_track(tmp_path):
    from benchmarks.track import track
    from motion.io import load_motion
    from rl.train import Runner, TrainConfig

    out = tmp_path / "run"
    config = TrainConfig(motion="slow_squat", num_envs=2, steps_per_env=8, max_steps=32, save_every=1)
    runner = Runner(config, out)
    runner.train(progress=False)
    assert runner.total_steps == 32 and runner.iteration == 2
    rows = list(csv.DictReader((out / "progress.csv").open()))
    assert len(rows) == 2 and "sigma/body_pos_upper" in rows[0]
    assert float(rows[0]["start/entropy"]) == pytest.approx(1.0, abs=1e-3)  # uniform RSI by default
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    board = EventAccumulator(str(out / "tensorboard"))
    board.Reload()
    tags = board.Tags()["scalars"]
    assert {"alpha", "theta", "steps_per_s", "lr", "sigma/feet_pos", "reward/stumble"} <= set(tags)
    assert [e.step for e in board.Scalars("alpha")] == [16, 32]  # logged by environment step
    saved = torch.load(out / "model.pt", weights_only=True)
    # resume: counters, optimiser state and sigma continue
    again = Runner(TrainConfig(motion="slow_squat", num_envs=2, steps_per_env=8, max_steps=64), out)
    again.load(out / "model.pt")
    assert again.total_steps == 32 and again.iteration == 2
    state = again.ppo.optimizer.state_dict()["state"]
    first = next(iter(state))
    torch.testing.assert_close(state[first]["exp_avg"], saved["optimizer"]["state"][first]["exp_avg"])
    assert again.env.sigma.sigma == runner.env.sigma.sigma
    for changed in (
        {"sigma": "lower"}, {"reward_off": ("contact_mask",)}, {"body_pos_frame": "root"}, {"penalty_alpha_max": 0.2},
    ):  # fmt: skip
        other = Runner(
            TrainConfig(motion="slow_squat", num_envs=2, steps_per_env=8, max_steps=64, **changed), out
        )
        with pytest.raises(ValueError, match=f"trained with {next(iter(changed))}"):
            other.load(out / "model.pt")  # a resume never changes the rewards the run learned
    again.train(progress=False)
    assert again.total_steps == 64 and again.iteration == 4
    assert len(list(csv.DictReader((out / "progress.csv").open()))) == 4
    result = track(load_motion("slow_squat").slice(0, 40), f"rl:{out / 'model.pt'}", seeds=1)
    assert result["rollouts"][0]["frames"] > 1
    from rl.policy import export_policy

    slim = export_policy(out, tmp_path / "slim" / "model.pt")
    assert slim.stat().st_size < (out / "model.pt").stat().st_size  # no optimiser state
    residual = track(load_motion("slow_squat").slice(0, 40), f"residual:{slim}", seeds=1)
    assert residual["rollouts"][0]["elr"] == 1.0  # an untrained residual barely moves the QP


def test_gym_wrapper_passes_sb3_check_env():
    from stable_baselines3.common.env_checker import check_env

    from motion.io import load_motion
    from rl.gym_env import TrackingGymEnv

    env = TrackingGymEnv(load_motion("slow_squat").slice(0, 60))
    check_env(env, warn=True)
    obs, _ = env.reset(seed=3)
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert obs.shape == env.observation_space.shape and np.isfinite(reward)


def test_sb3_stock_ppo_trains_on_the_env():
    from stable_baselines3 import PPO as SB3PPO

    from motion.io import load_motion
    from rl.gym_env import TrackingGymEnv

    model = SB3PPO(
        "MlpPolicy",
        TrackingGymEnv(load_motion("slow_squat").slice(0, 60)),
        n_steps=64,
        batch_size=32,
        n_epochs=1,
        seed=0,
    )
    model.learn(total_timesteps=128)
    assert model.num_timesteps >= 128


def test_onnx_export_runs_as_a_controller(tmp_path):
    from benchmarks.controllers import make_controller
    from motion.io import load_motion
    from rl.policy import PolicyController, export_onnx
    from rl.train import Runner, TrainConfig
    from sim.rollout import rollout

    out = tmp_path / "run"
    Runner(TrainConfig(motion="slow_squat", num_envs=1, steps_per_env=4, max_steps=4), out).train(
        progress=False
    )
    onnx_path = export_onnx(out, tmp_path / "actor.onnx")
    motion = load_motion("slow_squat").slice(0, 20)
    a = rollout(make_controller(f"onnx:{onnx_path}"), motion)
    b = rollout(PolicyController(out), motion)
    np.testing.assert_allclose(a.achieved.dof_pos, b.achieved.dof_pos, atol=1e-4)  # same policy, two runtimes


COMMITTED = {  # results/rl run -> the motion it was trained on
    "pbhc_horse_stance": "pbhc_motions/Horse-stance_pose.pkl",
    "pbhc_human_squat": "human_squat",
    "residual_human_squat_root_nodr": "human_squat",
    "residual_hooks_root_nodr": "pbhc_motions/Hooks_punch.pkl",
    "residual_charleston_root_nodr": "pbhc_motions/Charleston_dance.pkl",
    "residual_horse_stance_root_nodr_qp2": "pbhc_motions/Horse-stance_pose.pkl",
}


@pytest.mark.parametrize("name", sorted(COMMITTED))
def test_committed_policies_keep_the_robot_up_on_their_motion(name, request):
    """Each committed checkpoint loads with weights_only and holds the G1 up through the
    first 2 s of the motion it was trained on (PD replay falls before 2 s on both motions)."""
    from pathlib import Path

    from benchmarks.track import track
    from motion.io import load_motion

    ckpt = Path(__file__).resolve().parents[1] / "results" / "rl" / name / "model.pt"
    if not ckpt.exists():
        pytest.skip(f"{ckpt} not committed")
    source = COMMITTED[name]
    if source.endswith(".pkl"):
        source = str(request.getfixturevalue("shared_data") / source)
    motion = load_motion(source).resample(50.0).slice(0, 100)
    kind = "residual" if name.startswith("residual") else "rl"
    result = track(motion, f"{kind}:{ckpt}", seeds=1)
    assert result["rollouts"][0]["elr"] == 1.0


def test_air_time_stumble_and_collision_terms_on_a_known_case():
    """A foot that was in the air for 0.8 s and lands earns 0.3; a sideways shove 6x the
    vertical load is a stumble; two knee contacts are two collisions."""
    motion = load_motion("slow_squat")
    env = TrackingEnv(motion, EnvConfig(num_envs=1, rsi=False))
    env.reset()
    env.last_contact[:] = [[False, True]]
    env.air_time[:] = [[0.8 - env.dt, 0.0]]
    *_, info = env.step(np.zeros((1, 23)))  # one step of ordinary stance: both feet down
    s = {
        "foot_force_xyz": np.array([[[60.0, 0.0, 10.0], [0.0, 0.0, 150.0]]]),
        "collisions": np.array([2]),
        "touchdown": np.array([[1.0, 0.0]]),
        "air_time": np.array([[0.8, 0.02]]),
        "foot_contact": np.array([[True, True]]),
        "ref_contact": np.ones((1, 2)),
        "foot_vel_xy": np.zeros((1, 2, 2)),
        "foot_force": np.array([[10.0, 150.0]]),
        "torque": np.zeros((1, 23)),
        "action": np.zeros((1, 23)),
        "last_action": np.zeros((1, 23)),
        "dof_pos": env.cfg.default_dof_pos[None],
        "dof_vel": np.zeros((1, 23)),
        "terminated": np.array([False]),
    }
    p = R.penalties(s, env.limits)
    assert p["feet_air_time"][0] == pytest.approx(0.3)
    assert p["stumble"][0] == 1.0
    assert p["collision"][0] == 2.0
    assert info["penalties"]["feet_air_time"] == pytest.approx(0.3, abs=1e-9)
    assert info["penalties"]["collision"] == 0.0


def test_update_sees_the_policy_that_collected_the_batch(tmp_path):
    """The KL the adaptive learning rate reacts to must be the policy's own change: with a
    learning rate of 0 it is exactly 0, although the observation statistics moved during
    the rollout (before storing normalised observations it measured 0.05 here)."""
    from rl.train import Runner, TrainConfig

    runner = Runner(TrainConfig(motion="slow_squat", num_envs=2, steps_per_env=16), tmp_path)
    obs, critic = runner.env.reset()
    obs, critic, batch, *_ = runner.collect(obs, critic)
    runner.ppo.lr = 0.0
    stats = runner.ppo.update(batch)
    assert stats["kl"] == pytest.approx(0.0, abs=1e-9)
    assert runner.model.obs_norm.count > 30  # the statistics did move


def test_residual_policy_starts_as_the_base_controller():
    from rl.ppo import ActorCritic, PPOConfig

    model = ActorCritic(10, 12, 23, 3, PPOConfig(zero_action_init=True))
    assert torch.count_nonzero(model.act_deterministic(torch.randn(5, 10))) == 0


def _body_sets(seed: int):
    """A random reference pose of 24 bodies, and upper-body and feet masks over them."""
    ref = np.random.default_rng(seed).normal(size=(1, 24, 3))
    upper = np.zeros(24, dtype=bool)
    upper[15:] = True
    feet = np.zeros(24, dtype=bool)
    feet[[6, 12]] = True
    return ref, upper, feet


def test_root_frame_body_rewards_ignore_a_whole_body_shift():
    """A robot that tracks the pose exactly but stands 10 cm to the side: the world-frame
    position errors are 0.01 m^2 per body, the root-relative ones zero; a bent arm counts
    in both."""
    ref, upper, feet = _body_sets(0)
    s = {
        "ref_body_pos": ref,
        "body_pos": ref + [0.1, 0.0, 0.0],
        "body_rot_angle": np.zeros((1, 24)),
        "body_vel": np.zeros((1, 24, 3)),
        "ref_body_vel": np.zeros((1, 24, 3)),
        "body_ang_vel": np.zeros((1, 24, 3)),
        "ref_body_ang_vel": np.zeros((1, 24, 3)),
        "dof_pos": np.zeros((1, 23)),
        "ref_dof_pos": np.zeros((1, 23)),
        "dof_vel": np.zeros((1, 23)),
        "ref_dof_vel": np.zeros((1, 23)),
    }
    world = R.tracking_errors(s, upper, ~upper, feet, "world")
    root = R.tracking_errors(s, upper, ~upper, feet, "root")
    mixed = R.tracking_errors(s, upper, ~upper, feet, "mixed")
    for name in ("body_pos_upper", "body_pos_lower", "feet_pos"):
        assert world[name][0] == pytest.approx(0.01)
        assert root[name][0] == pytest.approx(0.0, abs=1e-15)
        assert mixed[name][0] == pytest.approx(0.01 if name == "feet_pos" else 0.0, abs=1e-15)
    s["body_pos"] = s["body_pos"].copy()
    s["body_pos"][0, 20] += [0.0, 0.0, 0.2]  # one upper-body point 20 cm off its pose
    root = R.tracking_errors(s, upper, ~upper, feet, "root")
    assert root["body_pos_upper"][0] == pytest.approx(0.04 / 9)
    assert root["body_pos_lower"][0] == pytest.approx(0.0, abs=1e-15)
    with pytest.raises(ValueError, match="body_pos_frame"):
        R.tracking_errors(s, upper, ~upper, feet, "pelvis")


def test_root_xy_frame_ignores_a_drift_over_the_floor_but_not_a_deeper_squat():
    """root-xy: the whole body 10 cm to the side costs nothing; the whole body 3 cm lower
    (the pose exact, the root lower) costs 9e-4 m^2 in every body, as in the world frame,
    where the root frame sees nothing."""
    ref, upper, feet = _body_sets(1)
    zeros3, zeros23 = np.zeros((1, 24, 3)), np.zeros((1, 23))
    s = {"ref_body_pos": ref, "body_rot_angle": np.zeros((1, 24)), "body_vel": zeros3, "ref_body_vel": zeros3,
         "body_ang_vel": zeros3, "ref_body_ang_vel": zeros3, "dof_pos": zeros23, "ref_dof_pos": zeros23,
         "dof_vel": zeros23, "ref_dof_vel": zeros23}  # fmt: skip
    for shift, expected in (([0.1, -0.05, 0.0], 0.0), ([0.0, 0.0, -0.03], 9e-4), ([0.1, 0.0, -0.03], 9e-4)):
        s["body_pos"] = ref + shift
        errors = R.tracking_errors(s, upper, ~upper, feet, "root-xy")
        root = R.tracking_errors(s, upper, ~upper, feet, "root")
        for name in ("body_pos_upper", "body_pos_lower", "feet_pos"):
            assert errors[name][0] == pytest.approx(expected, abs=1e-15)
            assert root[name][0] == pytest.approx(0.0, abs=1e-15)


def test_residual_checkpoint_rebuilds_the_base_qp_it_was_trained_over(tmp_path):
    """A residual run records its base QP's configuration; the exported policy rebuilds
    that base (not today's defaults), and a record with unknown fields is refused."""
    import json

    from rl.policy import PolicyController, export_policy
    from rl.train import Runner, TrainConfig
    from wbc.config import QPConfig, qp_config, qp_config_from_json, qp_config_json

    out = tmp_path / "run"
    Runner(
        TrainConfig(motion="slow_squat", num_envs=1, steps_per_env=4, max_steps=4, residual=True), out
    ).train(progress=False)
    ckpt = torch.load(out / "model.pt", weights_only=True)
    assert ckpt["base_qp"] == qp_config_json(qp_config(backend="daqp"))
    slim = export_policy(out, tmp_path / "slim.pt")
    assert PolicyController(slim).qp.config == qp_config(backend="daqp")
    changed = torch.load(slim, weights_only=True)
    changed["base_qp"] = qp_config_json(qp_config(backend="daqp", com_weight=33.0))
    torch.save(changed, tmp_path / "changed.pt")
    assert PolicyController(tmp_path / "changed.pt").qp.config.tasks.com_weight == 33.0
    del changed["base_qp"]  # a residual without its base's record cannot be rebuilt
    torch.save(changed, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="base_qp"):
        PolicyController(tmp_path / "old.pt")
    record = json.loads(qp_config_json(QPConfig()))
    record["tasks"]["no_such_field"] = 1.0
    with pytest.raises(ValueError, match="no_such_field"):
        qp_config_from_json(json.dumps(record))
    partial = json.loads(qp_config_json(qp_config(backend="daqp")))
    del partial["schedule"]["liftoff_capture_point"]  # a record must name every field: no silent defaults
    with pytest.raises(ValueError, match="liftoff_capture_point"):
        qp_config_from_json(json.dumps(partial))
    before = json.loads(qp_config_json(qp_config(backend="daqp")))
    del before["schedule"]["clean_schedule"]  # added later, its default the behaviour before it
    assert qp_config_from_json(json.dumps(before)) == qp_config(backend="daqp")
    flat = {
        leaf: value
        for group in json.loads(qp_config_json(QPConfig())).values()
        for leaf, value in group.items()
    }
    with pytest.raises(ValueError, match="flat record"):  # the layout before the groups
        qp_config_from_json(json.dumps(flat))
