"""Episode starts: uniform RSI and BeyondMimic's adaptive sampling (rl.sampling)."""

import numpy as np
import pytest
import torch

from rl.sampling import AdaptiveSamplingConfig, StartSampler


def test_uniform_rsi_is_the_draw_the_env_always_made():
    last_start = 247
    sampler = StartSampler(last_start, 50.0, None, np.random.default_rng(3))
    reference = np.random.default_rng(3)
    assert [sampler.sample() for _ in range(200)] == [int(reference.integers(0, 248)) for _ in range(200)]
    sampler.record(np.array([10, 11]))  # ignored without adaptive sampling
    np.testing.assert_allclose(sampler.probabilities(), sampler.bin_sizes / 248)


def test_without_failures_adaptive_sampling_is_uniform_over_frames():
    sampler = StartSampler(119, 50.0, AdaptiveSamplingConfig(), np.random.default_rng(0))
    assert sampler.num_bins == 3 and list(sampler.bin_sizes) == [50, 50, 20]
    np.testing.assert_allclose(sampler.probabilities(), [50 / 120, 50 / 120, 20 / 120])
    sampler.record(np.array([], dtype=int))
    np.testing.assert_allclose(sampler.probabilities(), [50 / 120, 50 / 120, 20 / 120])


def test_failures_in_one_second_draw_starts_there_and_the_second_before():
    """A steady failure at frame 190 (bin 3 of 1 s bins at 50 Hz): the start distribution is
    the uniform share plus the look-ahead kernel (0.8 on bin 2, 1 on bin 3), and the starts
    drawn follow it within binomial noise."""
    config = AdaptiveSamplingConfig()
    sampler = StartSampler(497, 50.0, config, np.random.default_rng(1))
    for _ in range(3000):
        sampler.record(np.array([190]))
    u = config.uniform_ratio
    expected = u * sampler.bin_sizes / sampler.bin_sizes.sum()
    expected[2] += (1 - u) * 0.8 / 1.8
    expected[3] += (1 - u) * 1.0 / 1.8
    np.testing.assert_allclose(sampler.probabilities(), expected, rtol=1e-12)
    n = 20_000
    starts = np.array([sampler.sample() for _ in range(n)])
    assert starts.min() >= 0 and starts.max() <= 497
    shares = np.bincount(starts // 50, minlength=10) / n
    assert np.all(np.abs(shares - expected) < 4 * np.sqrt(expected * (1 - expected) / n))


def test_failure_profile_is_an_exponential_average_per_step():
    alpha = 0.01
    sampler = StartSampler(499, 50.0, AdaptiveSamplingConfig(alpha=alpha), np.random.default_rng(0))
    sampler.record(np.array([5, 7, 260]))  # two failures in bin 0, one in bin 5
    np.testing.assert_allclose(sampler.failures[[0, 5]], [2 * alpha, alpha])
    for _ in range(100):
        sampler.record(np.array([], dtype=int))
    np.testing.assert_allclose(sampler.failures[[0, 5]], np.array([2, 1]) * alpha * (1 - alpha) ** 100)
    assert sampler.failures[[1, 2, 3, 4, 6, 7, 8, 9]].sum() == 0.0
    with pytest.raises(ValueError, match="bins saved"):
        sampler.load_state_dict({"failures": [0.0, 1.0]})


def test_env_records_terminations_at_the_frame_they_happen_and_resumes_the_profile(tmp_path):
    from motion.io import load_motion
    from rl.env import EnvConfig, TrackingEnv
    from rl.train import Runner, TrainConfig

    env = TrackingEnv(
        load_motion("slow_squat"),
        EnvConfig(num_envs=2, adaptive_sampling=AdaptiveSamplingConfig(alpha=0.5), seed=0),
    )
    env.reset()
    frames = env.frame.copy()
    env.curricula.theta = -1.0  # every body is "too far": both episodes terminate on this step
    _, _, _, dones, infos = env.step(np.zeros((2, env.cfg.num_dof)))
    assert dones.all() and not infos["time_outs"].any()
    expected = np.bincount(env.start_sampler.bin_of(frames + 1), minlength=env.start_sampler.num_bins) * 0.5
    np.testing.assert_allclose(env.start_sampler.failures, expected)

    out = tmp_path / "run"
    config = TrainConfig(
        motion="slow_squat", num_envs=2, steps_per_env=8, max_steps=16, adaptive_sampling=True
    )
    runner = Runner(config, out)
    runner.env.start_sampler.failures[1] = 0.25  # as if episodes had failed in the second second
    runner.save()
    again = Runner(config, out)
    again.load(out / "model.pt")
    np.testing.assert_allclose(again.env.start_sampler.failures, runner.env.start_sampler.failures)
    assert torch.load(out / "model.pt", weights_only=True)["start_sampler"]["failures"][1] == 0.25
