"""Acceptance of the simulator: a PBHC policy trained elsewhere keeps the G1 up here."""

import numpy as np
import pytest

from benchmarks.track import track
from motion.io import load_motion


@pytest.fixture(scope="module")
def horse_stance(shared_data):
    return load_motion(shared_data / "pbhc_motions" / "Horse-stance_pose.pkl")


@pytest.fixture(scope="module")
def policy_spec(shared_data):
    return "onnx:" + str(shared_data / "pbhc_policies" / "horse_stance_pose" / "model_50000.onnx")


def test_pbhc_onnx_policy_tracks_horse_stance(horse_stance, policy_spec):
    result = track(horse_stance, policy_spec, seeds=2, init_dof_noise=0.02)
    for r in result["rollouts"]:
        assert not r["fell"]
        assert r["elr"] == 1.0
        # PBHC's own MuJoCo model: E_mpbpe ~ 23 mm, E_g-mpbpe ~ 45 mm
        assert r["metrics"]["E_mpbpe_mm"] < 30.0
        assert r["metrics"]["E_g_mpbpe_mm"] < 70.0
    assert result["rollouts"][0]["metrics"] != result["rollouts"][1]["metrics"]  # seeds differ


def test_observation_layout(horse_stance, policy_spec):
    from benchmarks.controllers import make_controller
    from sim.world import World

    policy = make_controller(policy_spec)
    world = World()
    ref = horse_stance.resample(world.control_hz)
    state = world.reset(ref.root_pos[0], ref.root_quat[0], ref.dof_pos[0])
    policy.reset(ref, state)
    obs = policy.observation(state, 0.0)
    assert obs.shape == (380,)
    # sorted terms: actions 0:23, base_ang_vel 23:26, dof_pos 26:49, dof_vel 49:72,
    # history 72:376, projected_gravity 376:379, phase 379
    np.testing.assert_allclose(obs[376:379], state.projected_gravity, atol=1e-6)
    np.testing.assert_allclose(obs[26:49], state.dof_pos - policy.default, atol=1e-6)
    assert obs[379] == 0.0
    # history of dof_pos (third history term: 4 x 76 layout, term-major) holds the reset state
    hist = obs[72:376]
    dof_hist = hist[4 * 26 : 4 * 26 + 4 * 23].reshape(4, 23)
    np.testing.assert_allclose(dof_hist, np.tile(state.dof_pos - policy.default, (4, 1)), atol=1e-6)
    phase_hist = hist[-4:]
    np.testing.assert_allclose(phase_hist, 0.0)


def test_pd_replay_falls_on_horse_stance(horse_stance):
    """Reported, not hidden: PD replay of the reference joints cannot balance the G1."""
    result = track(horse_stance, "pd", seeds=1)
    assert result["rollouts"][0]["fell"]
