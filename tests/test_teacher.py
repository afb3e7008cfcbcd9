"""The QP teacher: labels in the policy's action space, PBHC's curricula, DAgger -> PPO."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from rl import rewards as R
from rl.env import EnvConfig, TrackingEnv
from rl.spaces import ACTION_SCALE, actor_obs_layout, reference_obs_size, reference_observation
from rl.teacher import DaggerDataset, action_for_command, command_torque, teacher_share
from sim.command import Command


def test_label_pd_target_reproduces_the_qp_torque_at_the_labelled_state():
    from motion.io import load_motion
    from robot.config import load_robot_config
    from sim.world import World
    from wbc.config import qp_config
    from wbc.controller import QPController

    cfg = load_robot_config()
    motion = load_motion("front_kick").resample(50)
    world = World()
    state = world.reset(
        motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0] + 0.03, motion.root_lin_vel[0],
        motion.root_ang_vel[0], motion.dof_vel[0],
    )  # fmt: skip
    qp = QPController(qp_config(backend="daqp"))
    qp.reset(motion, state)
    checked = 0
    for k in range(40):
        command = qp.act(state, k * motion.dt)
        label = action_for_command(
            command, state.dof_pos, state.dof_vel, cfg.default_dof_pos, cfg.kp, cfg.kd, ACTION_SCALE
        )
        as_policy = Command.position(cfg.default_dof_pos + ACTION_SCALE * label, cfg.kp, cfg.kd)
        tau_qp = command_torque(command, state.dof_pos, state.dof_vel)
        tau_policy = command_torque(as_policy, state.dof_pos, state.dof_vel)
        np.testing.assert_allclose(tau_policy, tau_qp, rtol=0, atol=1e-6)
        # the QP's own impedance adds to its feed-forward: the label is not the feed-forward alone
        checked += np.abs(tau_qp - command.tau).max() > 1e-3
        state = world.step(command)
    assert checked > 0


def test_penalty_and_termination_curricula_level_up_and_down_on_episode_lengths():
    c = R.Curricula(window=10.0)
    c.step()  # nothing has ended yet: nothing moves
    assert (c.alpha, c.theta) == (0.1, 1.5)
    for _ in range(200):  # short episodes: the average settles below 40 steps, the task eases
        c.episodes_ended(np.array([20, 30]))
        c.step()
    assert c.average_length == pytest.approx(25.0, abs=0.1)
    assert c.alpha == pytest.approx(0.1 * (1 - 1e-5) ** 200, rel=1e-9)
    assert c.theta == pytest.approx(1.5 * (1 + 2.5e-5) ** 200, rel=1e-9)
    alpha, theta = c.alpha, c.theta
    c.episodes_ended(np.array([], dtype=int))  # a step without resets moves the average not at all
    assert c.average_length == pytest.approx(25.0, abs=0.1)
    below = band = above = 0
    while above < 50:  # long episodes: the average rises through the band and above it
        c.episodes_ended(np.array([60]))
        below += c.average_length < 40.0
        band += 40.0 <= c.average_length <= 42.0
        above += c.average_length > 42.0
        c.step()
    assert band >= 1  # the EMA's steps are small enough to land in the band
    assert c.alpha == pytest.approx(alpha * (1 - 1e-5) ** below * (1 + 1e-5) ** above, rel=1e-9)
    assert c.theta == pytest.approx(theta * (1 + 2.5e-5) ** below * (1 - 2.5e-5) ** above, rel=1e-9)
    fast = R.Curricula(alpha_degree=0.01, theta_degree=0.01, window=1.0)
    for _ in range(1000):  # alpha saturates at 1 and theta at its floor of 0.3 m
        fast.episodes_ended(np.array([300]))
        fast.step()
    assert fast.alpha == 1.0 and fast.theta == pytest.approx(0.3)
    restored = R.Curricula()
    restored.load_state_dict(c.state_dict())
    assert restored.state_dict() == c.state_dict()
    assert R.Curricula.for_envs(4096).window == 10_000.0 and R.Curricula.for_envs(8).window < 20.0
    capped = R.Curricula.for_envs(8, alpha_max=0.15)
    capped.alpha_degree, capped.window = 0.01, 1.0
    rises = []
    for _ in range(200):  # long episodes: alpha climbs at 1 % a step, then sits at its ceiling
        capped.episodes_ended(np.array([300]))
        capped.step()
        rises.append(capped.alpha)
    assert rises[0] == pytest.approx(0.1 * 1.01) and max(rises) == rises[-1] == 0.15
    assert R.Curricula.for_envs(8, alpha_max=0.05).alpha == 0.05  # a ceiling below the start holds it there
    with pytest.raises(ValueError, match="alpha_max"):
        R.Curricula.for_envs(8, alpha_max=0.0)


def test_curriculum_scales_only_pbhc_penalty_terms():
    sigma = R.AdaptiveSigma()
    errors = {k: np.zeros(1) for k in R.TRACKING_TERMS}
    raw = {k: np.ones(1) for k in R.PENALTY_TERMS}
    full = R.reward_vector(errors, raw, sigma, 1.0, 1.0)[0]
    half = R.reward_vector(errors, raw, sigma, 0.5, 1.0)[0]
    scaled = {name for name, a, b in zip(R.TERM_NAMES, full, half, strict=True) if a != b}
    assert scaled == R.CURRICULUM_PENALTIES


def test_reference_observation_is_zero_error_at_the_reference_and_rotates_with_the_robot():
    from robot import rotations

    yaw = rotations.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(np.pi / 2))
    ident = np.array([1.0, 0.0, 0.0, 0.0])
    dof = np.linspace(-0.5, 0.5, 23)
    at_ref = reference_observation(
        np.array([1.0, 2.0, 0.8]), yaw, np.array([1.0, 2.0, 0.8]), yaw, dof, 2 * dof
    )
    assert at_ref.shape == (reference_obs_size(),)
    np.testing.assert_allclose(at_ref[:23], dof)
    np.testing.assert_allclose(at_ref[23:46], 0.1 * dof)
    np.testing.assert_allclose(at_ref[46:49], 0.0, atol=1e-12)
    np.testing.assert_allclose(at_ref[49:], [1, 0, 0, 1, 0, 0], atol=1e-12)  # identity's two columns
    # the reference 1 m ahead in the world's x, the robot facing +y: it is on the robot's right
    ahead = reference_observation(np.zeros(3), yaw, np.array([1.0, 0, 0]), ident, dof, dof)
    np.testing.assert_allclose(ahead[46:49], [0.0, -1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("actor_obs", ["reference", "preview"])
def test_reference_actor_observation_is_the_same_in_the_env_and_the_controller(actor_obs):
    from motion.io import load_motion
    from rl.policy import PolicyController
    from rl.ppo import ActorCritic, PPOConfig
    from rl.spaces import PREVIEW_SECONDS

    motion = load_motion("slow_squat")
    env = TrackingEnv(motion, EnvConfig(num_envs=1, rsi=False, actor_obs=actor_obs))
    layout = actor_obs_layout(5, actor_obs)
    assert env.obs_dim == sum(size for _, size in layout)
    obs, _ = env.reset()
    if actor_obs == "preview":  # each preview block is the reference that far after the scored frame
        starts = np.cumsum([0] + [size for _, size in layout])
        names = [name for name, _ in layout]
        for s in PREVIEW_SECONDS:
            i = names.index(f"ref_dof_pos[+{s}s]")
            frame = min(1 + int(round(s / env.dt)), env.T - 1)
            np.testing.assert_allclose(obs[0, starts[i] : starts[i + 1]], env.ref.dof_pos[frame], atol=1e-6)
            assert not np.allclose(env.ref.dof_pos[frame], env.ref.dof_pos[1])  # the clip moves by then
    model = ActorCritic(env.obs_dim, env.critic_dim, 23, env.num_terms, PPOConfig())
    seen = []
    model.act_deterministic = lambda o: (seen.append(o.numpy()[0].copy()), torch.zeros(1, 23))[1]
    controller = PolicyController.from_model(model, {"residual": False, "actor_obs": actor_obs})
    controller.reset(env.ref, env.states[0])
    for k in range(3):
        controller.act(env.states[0], k * env.dt)
        np.testing.assert_allclose(seen[-1], obs[0], atol=1e-5)
        obs, *_ = env.step(np.zeros((1, 23)))


def test_dagger_aggregate_keeps_the_newest_labels_and_the_share_falls_to_zero():
    data = DaggerDataset(obs_dim=2, action_dim=1, capacity=5)
    for i in range(3):
        data.add(np.full((2, 2), i, dtype=np.float32), np.full((2, 1), i, dtype=np.float32))
    assert data.size == 5 and data.total == 6
    assert sorted(data.actions[:, 0].tolist()) == [0, 1, 1, 2, 2]  # the first label was dropped
    assert teacher_share(0, 100) == 1.0 and teacher_share(50, 100) == 0.5 and teacher_share(200, 100) == 0.0
    assert teacher_share(50, 100, floor=0.2) == pytest.approx(0.6) and teacher_share(500, 100, 0.2) == 0.2


def test_teacher_run_clones_the_qp_then_hands_over_to_ppo(tmp_path):
    from benchmarks.track import track
    from motion.io import load_motion
    from rl.teacher import TeacherConfig
    from rl.train import Runner, TrainConfig

    out = tmp_path / "teacher"
    config = TrainConfig(
        motion="slow_squat", num_envs=4, steps_per_env=24, ppo_steps_per_env=48, max_steps=96 * 9 + 192 * 3,
        save_every=100, teacher="qp", actor_obs="reference", eval_every=10, workers=2, rerate_seeds=2,
        teacher_config=TeacherConfig(
            max_samples=96 * 9, mix_samples=96 * 6, critic_warmup=1, grad_steps=30, batch_size=128,
            anchor_coef=0.1,
        ),
    )  # fmt: skip
    runner = Runner(config, out)
    try:
        runner.train(progress=False)
    finally:
        runner.close()
    rows = list(csv.DictReader((out / "progress.csv").open()))
    phases = [r["phase"] for r in rows]
    assert phases == ["dagger"] * 9 + ["warmup"] + ["ppo"] * 2
    # DAgger's iterations are 4 worlds x 24 steps, PPO's (the critic's warm-up too) 4 x 48
    steps = np.diff([0] + [int(r["total_steps"]) for r in rows])
    assert list(steps) == [96] * 9 + [192] * 3
    losses = [float(r["clone_loss"]) for r in rows[:9]]
    assert losses[-1] < 0.5 * losses[0]  # the regression learns the QP's labels
    shares = [float(r["teacher_share"]) for r in rows[:9]]
    assert shares[0] > 0.8 and shares[-1] == 0.0
    assert rows[9]["eval/elr"] != ""  # the periodic evaluation ran
    rerated = list(csv.DictReader((out / "rerate.csv").open()))  # and its checkpoint was re-rated
    assert [r["iteration"] for r in rerated] == ["10"] and rerated[0]["chosen"] == "yes"
    assert (out / "best.pt").read_bytes() == (out / "top" / "iteration_000010.pt").read_bytes()
    assert all(float(r["anchor_loss"]) > 0 for r in rows[10:])  # PPO anchored to DAgger's aggregate
    assert float(runner.model.log_std.detach().exp()[0]) == pytest.approx(
        config.teacher_config.ppo_std, rel=0.2
    )
    from benchmarks.ppo_noise import measure

    noise = measure(out, batches=3, sets=[])  # the gradient-noise probe rebuilds this run's PPO batches
    assert noise["samples_per_batch"] == 4 * 48 and noise["iteration"] == 10
    assert noise["alpha_theta"] == pytest.approx((float(rows[9]["alpha"]), float(rows[9]["theta"])))
    assert noise["noise_sq"] > 0 and noise["signal_sq_stderr"] > 0
    result = track(load_motion("slow_squat"), f"rl:{out}", seeds=1)  # an ordinary rl: policy
    assert result["rollouts"][0]["frames"] > 10
    from rl.policy import export_onnx

    onnx = track(load_motion("slow_squat"), f"onnx:{export_onnx(out, tmp_path / 'a.onnx')}", seeds=1)
    assert onnx["rollouts"][0]["metrics"] == pytest.approx(result["rollouts"][0]["metrics"], rel=1e-3)


def test_worker_processes_step_exactly_as_one_env_labels_included():
    """Two worker processes over 4 worlds against one in-process env over the same 4:
    without RSI and DR every world starts alike, so observations, rewards, teacher
    labels, and the batch-wide sigma and curricula must agree."""
    from motion.io import load_motion
    from rl.vec_env import ParallelTrackingEnv

    config = EnvConfig(num_envs=4, rsi=False, teacher=True, actor_obs="reference")
    single = TrackingEnv(load_motion("front_kick"), config)
    parallel = ParallelTrackingEnv("front_kick", config, workers=2)
    try:
        rng = np.random.default_rng(3)
        obs_a, critic_a = single.reset()
        obs_b, critic_b = parallel.reset()
        np.testing.assert_allclose(obs_a, obs_b)
        for _ in range(25):
            labels_a, labels_b = single.teacher_actions(), parallel.teacher_actions()
            np.testing.assert_allclose(labels_a, labels_b, atol=1e-9)
            actions = labels_a + rng.normal(0.0, 0.5, labels_a.shape)
            obs_a, critic_a, rewards_a, dones_a, info_a = single.step(actions)
            obs_b, critic_b, rewards_b, dones_b, info_b = parallel.step(actions)
            np.testing.assert_allclose(obs_a, obs_b, atol=1e-6)
            np.testing.assert_allclose(critic_a, critic_b, atol=1e-6)
            np.testing.assert_allclose(rewards_a, rewards_b, atol=1e-6)
            np.testing.assert_array_equal(dones_a, dones_b)
        for key in ("sigma", "x_hat"):
            assert getattr(single.sigma, key) == pytest.approx(getattr(parallel.sigma, key), rel=1e-9)
        assert single.curricula.state_dict() == pytest.approx(parallel.curricula.state_dict())
        assert single.sigma.x_hat != R.AdaptiveSigma().x_hat  # the errors did move it
    finally:
        parallel.close()


@pytest.mark.slow
def test_teacher_policy_tracks_the_slow_squat_without_the_qp(tmp_path):
    """A real (short) run: 8 minutes of DAgger from the QP on slow_squat, evaluated every
    10 iterations; the best evaluation's policy, run with no QP, finishes the clip on 3 of
    3 noisy bench seeds (none of them the evaluation's seed) within 3x the QP's error."""
    from benchmarks.track import track
    from motion.io import load_motion
    from rl.teacher import TeacherConfig
    from rl.train import Runner, TrainConfig

    out = tmp_path / "squat"
    config = TrainConfig(
        motion="slow_squat", max_steps=None, minutes=8.0, teacher="qp", actor_obs="reference",
        eval_every=10, teacher_config=TeacherConfig(minutes=8.0),
    )  # fmt: skip
    runner = Runner(config, out)
    runner.train(progress=False)
    motion = load_motion("slow_squat")
    policy = track(motion, f"rl:{out / 'best.pt'}", seeds=3, init_dof_noise=0.02)
    qp = track(motion, "qp:daqp", seeds=3, init_dof_noise=0.02)
    assert policy["mean"]["elr"] == 1.0
    assert policy["mean"]["E_mpbpe_mm"] < 3.0 * qp["mean"]["E_mpbpe_mm"]


def test_the_teacher_tracks_its_own_motion_and_the_student_is_scored_on_the_clip(tmp_path):
    """``--teacher-motion``: the QP labels for another motion of the same length (here
    slow_squat with the elbows bent 0.4 rad more), the env's reference and rewards stay the
    clip's. The labels' elbow targets move towards the teacher's motion; a motion of
    another length is refused."""
    import dataclasses

    from motion.io import load_motion

    motion = load_motion("slow_squat")
    elbows = [i for i, n in enumerate(motion.joint_names) if "elbow" in n]
    bent = dataclasses.replace(motion, dof_pos=motion.dof_pos.copy())
    bent.dof_pos[:, elbows] += 0.4
    bent.save(tmp_path / "bent.npz")
    labels = {}
    for name, teacher_motion in (("own", ""), ("bent", str(tmp_path / "bent.npz"))):
        env = TrackingEnv(
            motion, EnvConfig(num_envs=1, rsi=False, teacher=True, teacher_motion=teacher_motion)
        )
        env.reset()
        for _ in range(15):  # the QP's impedance pulls the elbows over a few steps
            action = env.teacher_actions()
            env.step(action)
        labels[name] = action[0]
        np.testing.assert_array_equal(env.ref.dof_pos, motion.resample(env.ref.fps).dof_pos)
    shift = (labels["bent"] - labels["own"])[elbows] * ACTION_SCALE  # rad of PD target
    assert np.all(shift > 0.1), shift
    others = np.delete(labels["bent"] - labels["own"], elbows)
    assert np.abs(others).max() * ACTION_SCALE < np.abs(shift).min()
    short = dataclasses.replace(motion.slice(0, 40))
    short.save(tmp_path / "short.npz")
    with pytest.raises(ValueError, match="must last as long"):
        TrackingEnv(motion, EnvConfig(num_envs=1, teacher=True, teacher_motion=str(tmp_path / "short.npz")))


def test_the_teacher_recipe_trains_in_the_randomised_world_by_default():
    """``--teacher qp`` implies ``--dr`` (measured on three clips, docs/teacher.md), which
    ``--no-dr`` switches off; without a teacher the world stays nominal unless ``--dr``."""
    from rl.__main__ import parse_command_line

    def dr(*flags: str) -> bool:
        return parse_command_line(["slow_squat", "--minutes", "1", *flags])[0].dr

    assert dr("--teacher", "qp") is True
    assert dr("--teacher", "qp", "--no-dr") is False
    assert dr() is False and dr("--dr") is True


def test_the_teacher_recipe_sets_its_flags_unless_the_command_line_gives_them():
    """``--teacher qp`` brings the committed recipe (``TEACHER_RECIPE``); a flag on the
    command line wins, in either spelling; without a teacher every default is PBHC's."""
    from rl.__main__ import TEACHER_RECIPE, parse_command_line
    from rl.train import TrainConfig

    def config(*flags: str):
        return parse_command_line(["slow_squat", "--minutes", "1", *flags])[0]

    taught, plain = config("--teacher", "qp"), config()
    fields = {"--envs": "num_envs", "--eval-every": "eval_every", "--body-frame": "body_pos_frame"}
    for flag, name in fields.items():
        assert (
            getattr(taught, name)
            == TEACHER_RECIPE[flag]
            != getattr(plain, name)
            == getattr(TrainConfig(), name)
        )
    assert taught.teacher_config.minutes == TEACHER_RECIPE["--teacher-minutes"]
    own = config("--teacher", "qp", "--envs", "4", "--body-frame=world")
    assert (
        own.num_envs == 4
        and own.body_pos_frame == "world"
        and own.eval_every == TEACHER_RECIPE["--eval-every"]
    )
    # an abbreviation argparse resolves to the flag counts as giving it
    short = config("--teacher", "qp", "--env", "4", "--body-f=world")
    assert short.num_envs == 4 and short.body_pos_frame == "world"
    # PPO's passes over a batch: PBHC's 5 unless given
    assert taught.ppo.epochs == 5 and config("--teacher", "qp", "--ppo-epochs", "2").ppo.epochs == 2


def test_a_handover_checkpoint_branches_into_reseeded_ppo_runs(tmp_path):
    """The hand-over saves ``handover.pt``; copies of the run resumed from it with ``--reseed``
    are PPO branches of the same clone: the same weights at the start, the same result for the
    same seed, different ones for different seeds."""
    import shutil

    from rl.__main__ import train_main

    tiny = "--envs 2 --steps-per-env 24 --teacher-samples 96 --eval-every 0 --rerate-top 0 --critic-warmup 1"
    run = tmp_path / "run"
    argv = ["slow_squat", "--teacher", "qp", "--no-dr", *tiny.split(), "--seed", "3"]
    assert train_main([*argv, "--steps", "144", "--out", str(run)]) == 0
    handover = torch.load(run / "handover.pt", weights_only=True)
    assert handover["phase"] in ("warmup", "ppo") and handover["labels"] >= 96

    def branch(name: str, seed: int) -> dict:
        folder = tmp_path / name
        shutil.copytree(run, folder)
        shutil.copy(folder / "handover.pt", folder / "model.pt")
        (folder / "progress.csv").unlink()
        assert train_main([*argv, "--steps", "240", "--resume", str(folder), "--reseed", str(seed)]) == 0
        return torch.load(folder / "model.pt", weights_only=True)["model"]

    a, a_again, b = branch("a", 1), branch("a_again", 1), branch("b", 2)
    moved = [k for k in a if k.startswith("actor") and not torch.equal(a[k], handover["model"][k])]
    assert moved  # PPO moved the actor from the clone
    assert all(torch.equal(a[k], a_again[k]) for k in a)  # one seed, one branch
    assert any(not torch.equal(a[k], b[k]) for k in moved)  # another seed, another branch
