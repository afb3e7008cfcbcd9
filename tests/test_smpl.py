"""SMPL/AMASS reader: a synthetic SMPL-structured model gives known joints; bad inputs fail clearly."""

import numpy as np
import pytest

from motion.format import MotionValidationError
from motion.io.smpl import SMPL_PARENTS, read_smpl_motion


def synthetic_model(path, joints=24, vertices=6890, seed=0):
    """An SMPL-shaped model (SMPL's 6890 vertices, so smplx's extra-joint vertex ids exist): each
    joint regresses to one vertex, rigidly skinned to it."""
    rng = np.random.default_rng(seed)
    v_template = rng.normal(scale=0.3, size=(vertices, 3))
    regressor = np.zeros((joints, vertices))
    regressor[np.arange(joints), np.arange(joints)] = 1.0
    weights = np.zeros((vertices, joints))
    weights[np.arange(vertices), np.arange(vertices) % joints] = 1.0
    kintree = np.array(
        [[4294967295 if p < 0 else p for p in SMPL_PARENTS], list(range(joints))], dtype=np.int64
    )
    np.savez(
        path,
        v_template=v_template,
        shapedirs=np.zeros((vertices, 3, 10), np.float32),
        posedirs=np.zeros((vertices, 3, 207), np.float32),
        J_regressor=regressor,
        weights=weights,
        kintree_table=kintree,
        f=np.zeros((1, 3), dtype=np.int64),
    )
    return v_template


def test_rest_pose_joints_are_the_regressed_template_plus_translation(tmp_path):
    template = synthetic_model(tmp_path / "SMPL_NEUTRAL.npz")
    frames = 5
    trans = np.linspace([0, 0, 0], [1.0, 0.5, 0.2], frames)
    np.savez(
        tmp_path / "clip.npz", poses=np.zeros((frames, 156)), trans=trans, mocap_framerate=np.float64(60.0)
    )
    motion = read_smpl_motion(tmp_path / "clip.npz", model=tmp_path)
    assert motion.fps == 60.0 and motion.positions.shape == (frames, 24, 3)
    np.testing.assert_allclose(motion.positions, template[None, :24] + trans[:, None], atol=1e-5)


def test_global_orientation_rotates_about_the_root(tmp_path):
    template = synthetic_model(tmp_path / "SMPL_NEUTRAL.npz")
    poses = np.zeros((1, 72))
    poses[0, 2] = np.pi / 2  # 90 deg about z
    np.savez(tmp_path / "clip.npz", poses=poses, trans=np.zeros((1, 3)), mocap_framerate=np.float64(30.0))
    motion = read_smpl_motion(tmp_path / "clip.npz", model=tmp_path / "SMPL_NEUTRAL.npz")
    rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    root = template[0]
    expected = (template[:24] - root) @ rz.T + root
    np.testing.assert_allclose(motion.positions[0], expected, atol=1e-5)


def test_bad_inputs(tmp_path):
    synthetic_model(tmp_path / "SMPL_NEUTRAL.npz")
    np.savez(tmp_path / "noposes.npz", trans=np.zeros((3, 3)), mocap_framerate=np.float64(30.0))
    with pytest.raises(MotionValidationError, match="noposes.npz.*'poses' is missing"):
        read_smpl_motion(tmp_path / "noposes.npz", model=tmp_path)
    np.savez(
        tmp_path / "ok.npz", poses=np.zeros((3, 72)), trans=np.zeros((3, 3)), mocap_framerate=np.float64(30.0)
    )
    with pytest.raises(FileNotFoundError, match="SMPL model not found: .*nowhere.npz"):
        read_smpl_motion(tmp_path / "ok.npz", model=tmp_path / "nowhere.npz")
    nan = np.zeros((3, 72))
    nan[1, 5] = np.nan
    np.savez(tmp_path / "nan.npz", poses=nan, trans=np.zeros((3, 3)), mocap_framerate=np.float64(30.0))
    with pytest.raises(MotionValidationError, match="frame 1"):
        read_smpl_motion(tmp_path / "nan.npz", model=tmp_path)
    (tmp_path / "model.pkl").write_bytes(b"\x80\x04N.")
    with pytest.raises(MotionValidationError, match="pickled SMPL models are refused"):
        read_smpl_motion(tmp_path / "ok.npz", model=tmp_path / "model.pkl")


def test_process_cli_on_an_amass_style_file(tmp_path):
    """A synthetic SMPL body through the whole pipeline: the command runs and validates."""
    from benchmarks.cli import main

    synthetic_model(tmp_path / "SMPL_NEUTRAL.npz")
    frames = 40
    np.savez(
        tmp_path / "clip.npz",
        poses=np.zeros((frames, 156)),
        trans=np.zeros((frames, 3)),
        mocap_framerate=np.float64(30.0),
    )
    out = tmp_path / "out.npz"
    rc = main(
        [
            "motion",
            "process",
            str(tmp_path / "clip.npz"),
            "--smpl",
            str(tmp_path),
            "--out",
            str(out),
            "--transition",
            "0",
        ]
    )
    assert rc == 0 and out.is_file()


def test_gvhmr_result_is_read_with_y_up_converted(tmp_path):
    import torch

    from motion.io.smpl import read_gvhmr

    template = synthetic_model(tmp_path / "SMPL_NEUTRAL.npz")
    frames = 4
    transl = torch.tensor([[0.0, 1.0, 0.0]] * frames)  # 1 m up in GVHMR's Y-up world
    params = {
        "global_orient": torch.zeros(frames, 3),
        "body_pose": torch.zeros(frames, 63),
        "transl": transl,
        "betas": torch.zeros(frames, 10),
    }
    torch.save({"smpl_params_global": params}, tmp_path / "hmr4d_results.pt")
    motion = read_gvhmr(tmp_path / "hmr4d_results.pt", model=tmp_path)
    expected = (template[:24] + [0.0, 1.0, 0.0])[:, [2, 0, 1]]  # Y-up -> Z-up
    np.testing.assert_allclose(motion.positions[0], expected, atol=1e-5)
    assert motion.positions[0, :, 2].mean() > 0.5  # the 1 m lift is now along z
    torch.save({"other": 1}, tmp_path / "bad.pt")
    with pytest.raises(MotionValidationError, match="smpl_params_global"):
        read_gvhmr(tmp_path / "bad.pt", model=tmp_path)
