"""Built-in motions: stance feet pinned by FK, committed files reproducible."""

import numpy as np
import pytest

from motion.builtin import BUILTIN_CLIPS, SOLE_BELOW_ANKLE, make_builtin
from motion.format import RobotMotion
from robot.config import assets_dir
from robot.model import default_robot


@pytest.mark.parametrize("name", sorted(BUILTIN_CLIPS))
def test_stance_feet_neither_slide_nor_float(name):
    motion = make_builtin(name)
    robot = default_robot()
    pos, rot = robot.body_poses(motion.root_pos, motion.root_quat, motion.dof_pos, robot.config.feet_bodies)
    stance = motion.contact_mask > 0.5
    both = stance[1:] & stance[:-1]
    slide = np.linalg.norm(np.diff(pos, axis=0), axis=-1)
    for foot in range(2):
        assert slide[both[:, foot], foot].max(initial=0.0) < 1e-6  # m per frame
        np.testing.assert_allclose(pos[stance[:, foot], foot, 2], SOLE_BELOW_ANKLE, atol=1e-6)
        np.testing.assert_allclose(rot[stance[:, foot], foot, 2, 2], 1.0, atol=1e-9)  # flat
    # swing feet stay above the floor
    assert (pos[~stance, 2] >= SOLE_BELOW_ANKLE - 1e-6).all()


def test_kick_lifts_the_right_foot():
    motion = make_builtin("front_kick")
    assert motion.meta["tier"] == "medium"
    assert motion.contact_mask[:, 0].min() == 1.0  # left stands throughout
    assert motion.contact_mask[:, 1].min() == 0.0
    robot = default_robot()
    pos = robot.body_positions(motion.root_pos, motion.root_quat, motion.dof_pos, robot.config.feet_bodies)
    assert pos[:, 1, 2].max() > 0.3  # kick height of the right ankle


@pytest.mark.parametrize("name", sorted(BUILTIN_CLIPS))
def test_committed_file_is_what_the_code_makes(name):
    committed = RobotMotion.load(assets_dir() / "motions" / f"{name}.npz")
    fresh = make_builtin(name)
    for key in ("root_pos", "root_quat", "dof_pos", "contact_mask"):
        np.testing.assert_allclose(getattr(committed, key), getattr(fresh, key), atol=1e-9, err_msg=key)
    assert committed.meta == fresh.meta


def test_human_library_files_are_what_the_pipeline_makes():
    from motion.builtin import make_human_builtins

    fresh = make_human_builtins()
    assert len(fresh) >= 6
    tiers = {m.meta["tier"] for m in fresh.values()}
    assert {"easy", "medium", "hard"} <= tiers
    for name, motion in fresh.items():
        committed = RobotMotion.load(assets_dir() / "motions" / f"{name}.npz")
        np.testing.assert_allclose(committed.dof_pos, motion.dof_pos, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(committed.root_pos, motion.root_pos, atol=1e-6, err_msg=name)
        assert "stable" in motion.meta["filter"]  # every authored clip passes the physics filter


def test_qp_tracks_the_easy_human_clips():
    from benchmarks.track import track
    from motion.io import load_motion

    for name in ("human_squat", "human_jab_cross"):
        result = track(load_motion(name), "qp", seeds=1)
        assert result["mean"]["elr"] == 1.0, name
