"""GMR's robot-motion pickle and BeyondMimic's motion npz: round trips, files built from
the documented keys, and one clear error per bad input."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from motion.format import MotionValidationError
from motion.io import load_motion, save_motion
from motion.io.beyondmimic import ORDERS
from motion.io.csv import G1_29DOF_JOINT_NAMES
from motion.io.gmr import G1_BODIES
from robot.config import load_robot_config
from robot.model import default_robot
from tests.test_motion_io import make_motion

CFG = load_robot_config()
OURS_IN_29 = [G1_29DOF_JOINT_NAMES.index(n) for n in CFG.joint_names]


def same_rotation(a: np.ndarray, b: np.ndarray) -> float:
    """Largest quaternion difference up to sign (q and -q are one rotation)."""
    return float(np.minimum(np.abs(a - b).max(axis=1), np.abs(a + b).max(axis=1)).max())


@pytest.mark.parametrize("dof", [29, 23])
def test_gmr_round_trip_is_lossless(tmp_path, dof):
    m = make_motion(3)
    back = load_motion(save_motion(m, tmp_path / "m.pkl", format="gmr", dof=dof))
    assert back.meta["source_format"] == "gmr" and back.meta["gmr_dof"] == dof
    assert back.fps == m.fps
    assert np.array_equal(back.dof_pos, m.dof_pos)
    assert np.array_equal(back.root_pos, m.root_pos)
    assert np.array_equal(back.contact_mask, m.contact_mask)
    assert same_rotation(back.root_quat, m.root_quat) < 1e-15


@pytest.mark.parametrize("order", ["mjlab", "isaac"])
def test_beyondmimic_round_trip_and_bodies_are_our_forward_kinematics(tmp_path, order):
    m = make_motion(4)
    path = save_motion(m, tmp_path / "m.npz", format="beyondmimic", order=order)
    back = load_motion(path)
    assert back.meta["source_format"] == "beyondmimic"
    np.testing.assert_allclose(back.dof_pos, m.dof_pos, rtol=0, atol=1e-6)  # float32 as BeyondMimic
    np.testing.assert_allclose(back.root_pos, m.root_pos, rtol=0, atol=1e-6)
    assert same_rotation(back.root_quat, m.root_quat) < 1e-6
    assert np.array_equal(back.contact_mask, m.contact_mask)

    with np.load(path) as f:
        joints, bodies = ORDERS[order]
        assert tuple(f["body_names"]) == bodies and tuple(f["joint_names"]) == joints
        pos, quat = f["body_pos_w"], f["body_quat_w"]
        fk_pos, fk_rot = default_robot().body_poses(m.root_pos, m.root_quat, m.dof_pos, bodies)
        np.testing.assert_allclose(pos, fk_pos, rtol=0, atol=2e-6)
        # each stored quaternion rotates like the FK rotation matrix
        w, v = quat[..., :1].astype(float), quat[..., 1:].astype(float)
        x = np.array([1.0, 0.0, 0.0])
        rotated = x + 2 * w * np.cross(v, x) + 2 * np.cross(v, np.cross(v, x))
        np.testing.assert_allclose(rotated, fk_rot[..., :, 0], rtol=0, atol=1e-5)
        wrists = [i for i, name in enumerate(joints) if "wrist" in name]
        assert np.all(f["joint_pos"][:, wrists] == 0.0)
        # the velocities are the derivatives of the stored positions
        np.testing.assert_allclose(
            f["body_lin_vel_w"][1:-1], (pos[2:] - pos[:-2]) * m.fps / 2, rtol=0, atol=2e-3
        )


def gmr_as_written(m) -> dict:
    """A GMR pickle's dict exactly as GMR's SMPL-X script writes it (no contact mask)."""
    dof = np.zeros((m.num_frames, 29))
    dof[:, OURS_IN_29] = m.dof_pos
    return {
        "fps": 30,
        "root_pos": m.root_pos.copy(),
        "root_rot": m.root_quat[:, [1, 2, 3, 0]].copy(),  # xyzw
        "dof_pos": dof,
        "local_body_pos": None,
        "link_body_list": None,
    }


def test_a_hand_made_gmr_file_loads_with_contacts_derived(tmp_path):
    """GMR stores no contacts: Eq. 2 on the ankles. A robot standing still at its height
    has both feet down; lifted 0.5 m (frames 10-13) neither is; on the frames where it
    rises or drops (> sqrt(0.002) m a frame) the feet are moving, so not in contact."""
    m = make_motion(5)
    m.root_pos[:] = [0.0, 0.0, 0.793]
    m.root_quat[:] = [1.0, 0.0, 0.0, 0.0]
    m.dof_pos[:] = CFG.default_dof_pos
    m.root_pos[10:14, 2] += 0.5
    path = tmp_path / "gmr.pkl"
    with open(path, "wb") as f:
        pickle.dump(gmr_as_written(m), f)
    back = load_motion(path)
    assert np.array_equal(back.dof_pos, m.dof_pos) and np.array_equal(back.root_pos, m.root_pos)
    assert back.meta["contact_mask"] == "derived (Eq. 2)"
    expected = np.ones((m.num_frames, 2))
    expected[9:14] = 0.0  # frame 9 moves up to frame 10, frames 10-13 are high
    assert np.array_equal(back.contact_mask, expected)


@pytest.mark.parametrize("order", ["mjlab", "isaac"])
def test_a_hand_made_beyondmimic_file_is_read_in_the_order_its_bodies_say(tmp_path, order):
    """Without joint names, the reader picks the joint order whose forward kinematics give
    the file's bodies; the two orders must not be confused."""
    m = make_motion(6)
    joints, bodies = ORDERS[order]
    joint_pos = np.zeros((m.num_frames, 29))
    joint_pos[:, [joints.index(n) for n in CFG.joint_names]] = m.dof_pos
    pos, rot = default_robot().body_poses(m.root_pos, m.root_quat, m.dof_pos, bodies)
    from robot import rotations

    path = tmp_path / "bm.npz"
    np.savez(
        path,
        fps=np.array([50]),
        joint_pos=joint_pos.astype(np.float32),
        joint_vel=np.zeros_like(joint_pos, dtype=np.float32),
        body_pos_w=pos.astype(np.float32),
        body_quat_w=rotations.from_matrix(rot).astype(np.float32),
        body_lin_vel_w=np.zeros_like(pos, dtype=np.float32),
        body_ang_vel_w=np.zeros_like(pos, dtype=np.float32),
    )
    back = load_motion(path)
    assert back.meta["beyondmimic_order"] == order and back.meta["fk_error_mm"] < 0.1
    assert back.fps == 50.0
    np.testing.assert_allclose(back.dof_pos, m.dof_pos, rtol=0, atol=1e-6)
    other = "isaac" if order == "mjlab" else "mjlab"
    with pytest.raises(MotionValidationError, match="match no known joint order"):
        load_motion(path, order=other)


def _bm_arrays(m, **changes) -> dict:
    """Minimal BeyondMimic arrays for ``m``'s frames with ``changes`` (None drops a key)."""
    arrays = dict(
        fps=np.array([50.0]),
        joint_pos=np.zeros((m.num_frames, 29), dtype=np.float32),
        body_pos_w=np.zeros((m.num_frames, 30, 3), dtype=np.float32),
        body_quat_w=np.tile(np.float32([1, 0, 0, 0]), (m.num_frames, 30, 1)),
    )
    arrays.update(changes)
    return {k: v for k, v in arrays.items() if v is not None}


@pytest.mark.parametrize(
    "changes, expected",
    [
        ({"body_quat_w": None}, r"field 'body_quat_w' is missing"),
        ({"fps": np.array([0.0])}, r"field 'fps' must be positive"),
        ({"fps": np.array([30.0, 50.0])}, r"field 'fps' must be one number"),
        (
            {"joint_pos": np.zeros((24, 28), dtype=np.float32)},
            r"field 'joint_pos' must be a numeric array of shape \(T, 29\)",
        ),
        ({"body_pos_w": np.zeros((23, 30, 3), dtype=np.float32)}, r"field 'body_pos_w' has shape \(23, 30\)"),
        ({"joint_names": np.array(["a"] * 29)}, r"field 'joint_names' must list the 29 G1 joints"),
    ],
)
def test_beyondmimic_bad_input_is_one_clear_error(tmp_path, changes, expected):
    path = tmp_path / "bad.npz"
    np.savez(path, **_bm_arrays(make_motion(), **changes))
    with pytest.raises(MotionValidationError, match=expected) as err:
        load_motion(path)
    assert str(path) in str(err.value)


def test_beyondmimic_nan_names_the_frame(tmp_path):
    m = make_motion(7)
    good = save_motion(m, tmp_path / "good.npz", format="beyondmimic")
    with np.load(good) as f:
        arrays = dict(f)
    arrays["joint_pos"][11, 4] = np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(MotionValidationError, match=r"field 'joint_pos' is not finite at frame 11"):
        load_motion(tmp_path / "nan.npz")


@pytest.mark.parametrize(
    "change, expected",
    [
        (lambda d: d.pop("dof_pos"), r"field 'dof_pos' is missing"),
        (lambda d: d.update(fps="30"), r"field 'fps' must be a number"),
        (lambda d: d.update(fps=-1), r"field 'fps' must be positive"),
        (
            lambda d: d.update(dof_pos=np.zeros((24, 27))),
            r"field 'dof_pos' must have shape \(T, 29\) or \(T, 23\)",
        ),
        (lambda d: d.update(root_rot=np.zeros((23, 4))), r"field 'root_rot' has 23 frames, root_pos has 24"),
        (lambda d: d.update(root_pos=[[0, 0, 0]] * 24), r"field 'root_pos' must be a numeric array"),
        (lambda d: d.update(root_rot=np.zeros((24, 4))), r"root_quat"),  # frame validation names the field
    ],
)
def test_gmr_bad_input_is_one_clear_error(tmp_path, change, expected):
    data = gmr_as_written(make_motion())
    change(data)
    path = tmp_path / "bad.pkl"
    with open(path, "wb") as f:
        pickle.dump(data, f)
    with pytest.raises(MotionValidationError, match=expected) as err:
        load_motion(path)
    assert str(path) in str(err.value)


def test_gmr_pickle_payload_never_runs(tmp_path):
    class Payload:
        def __reduce__(self):
            return (exec, ("raise SystemExit('payload ran')",))

    data = gmr_as_written(make_motion())
    data["link_body_list"] = Payload()
    path = tmp_path / "evil.pkl"
    with open(path, "wb") as f:
        pickle.dump(data, f)
    with pytest.raises(MotionValidationError, match="refused|not allowed|unsafe"):
        load_motion(path)


def test_export_command_writes_each_layout(tmp_path, capsys):
    from motion.__main__ import main

    for fmt, name in [("gmr", "a.pkl"), ("beyondmimic", "b.npz"), ("pbhc", "c.pkl"), ("csv", "d.csv")]:
        assert main(["export", "horse_stance_punch", "--format", fmt, "--out", str(tmp_path / name)]) == 0
    original = load_motion("horse_stance_punch")
    assert np.array_equal(load_motion(tmp_path / "a.pkl").dof_pos, original.dof_pos)
    np.testing.assert_allclose(load_motion(tmp_path / "b.npz").dof_pos, original.dof_pos, atol=1e-6)
    assert (
        main(
            [
                "export",
                "horse_stance_punch",
                "--format",
                "pbhc",
                "--dof",
                "29",
                "--out",
                str(tmp_path / "x.pkl"),
            ]
        )
        == 1
    )
    assert "--dof applies to csv and gmr" in capsys.readouterr().err
    assert len(G1_BODIES) == 30
