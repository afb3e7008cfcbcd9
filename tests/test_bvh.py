"""BVH reader (motion.io.bvh) and HumanMotion: real CMU clips, a hand-computed chain, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from motion.format import MotionValidationError
from motion.human import HumanMotion
from motion.io.bvh import Y_UP_TO_Z_UP, read_bvh

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CMU = DATA / "cmu_bvh"
CMU_CLIPS = {"scaled_131_01": 995, "scaled_131_03": 1248}  # walk, hop: frame counts


@pytest.fixture(scope="module")
def cmu() -> dict[str, HumanMotion]:
    if not CMU.is_dir():
        pytest.skip(f"development data not found at {CMU}")
    return {name: read_bvh(CMU / f"{name}.bvh", end_sites=True) for name in CMU_CLIPS}


@pytest.mark.parametrize("name", sorted(CMU_CLIPS))
def test_cmu_clip(cmu: dict[str, HumanMotion], name: str) -> None:
    m = cmu[name]
    assert m.fps == 120.0
    assert m.num_frames == CMU_CLIPS[name]
    assert m.meta["scale"] == 1.0 and m.meta["scale_source"] == "auto"
    joints = [n for n in m.joint_names if not n.endswith("_end")]
    assert len(joints) == 31 and joints[0] == "Hips" and m.parents[0] == -1
    for required in ("Hips", "Head", "LeftAnkle", "RightAnkle", "LeftToe", "RightToe", "LeftWrist"):
        assert required in joints
    # Z-up: head above hips above feet, every frame
    head, hips = m.joint("Head")[:, 2], m.joint("Hips")[:, 2]
    feet = np.stack([m.joint(n)[:, 2] for n in ("LeftAnkle", "RightAnkle", "LeftToe", "RightToe")], axis=1)
    assert (head > hips + 0.2).all() and (hips > feet.max(axis=1) + 0.2).all()
    # on the floor at the start: toe tips within a few cm of z = 0
    toe_tips = np.stack([m.joint("LeftToe_end")[0, 2], m.joint("RightToe_end")[0, 2]])
    assert -0.03 < toe_tips.min() < 0.05
    assert 1.3 < m.height() < 2.0  # head top (end site) to lowest foot point, metres
    assert m.lowest_point_z().shape == (m.num_frames,)
    # the stored rotations reproduce the positions: p_child = p_parent + R_parent @ offset
    child = m.joint_names.index("LeftKnee")
    parent = m.parents[child]
    step = m.positions[:, child] - m.positions[:, parent]
    local = np.einsum("tba,tb->ta", m.rotations[:, parent], step)  # R^T @ step
    np.testing.assert_allclose(local, np.broadcast_to(local[0], local.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(m.rotations), 1.0, atol=1e-9)


def test_cmu_default_drops_end_sites(cmu: dict[str, HumanMotion]) -> None:
    m = read_bvh(CMU / "scaled_131_01.bvh", required_joints=("Hips", "Head"))
    with_ends = cmu["scaled_131_01"]
    assert m.num_joints == 31 and not any(n.endswith("_end") for n in m.joint_names)
    assert "Head_end" in m.meta["end_sites"] and m.meta["end_sites"]["Head_end"]["parent"] == "Head"
    keep = [with_ends.joint_names.index(n) for n in m.joint_names]
    np.testing.assert_array_equal(m.positions, with_ends.positions[:, keep])
    assert all(
        m.joint_names[p] == with_ends.joint_names[with_ends.parents[k]]
        for p, k in zip(m.parents[1:], keep[1:], strict=True)
    )


# --- a hand-computed 3-joint chain ------------------------------------------------------

# Y-up file, rotation order Z X Y. Frame 0: rest pose at root (0.1, 1, 0.2). Frame 1: root at
# (0, 1, 0) turned Rz(90); Spine Z=90 then X=90; Head X=90.
CHAIN_HIERARCHY = """HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {{
    OFFSET 0 {spine} 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {{
      OFFSET 0 {head} 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {{
        OFFSET 0 {tip} 0
      }}
    }}
  }}
}}
"""
CHAIN_FRAMES = [
    [0.1, 1.0, 0.2, 0, 0, 0, 0, 0, 0, 0, 0, 0],
    [0.0, 1.0, 0.0, 90, 0, 0, 90, 90, 0, 0, 90, 0],
]
# Expected global positions, Y-up file axes, metres: Hips, Spine, Head, Head_end.
CHAIN_Y_UP = np.array(
    [
        [[0.1, 1.0, 0.2], [0.1, 1.5, 0.2], [0.1, 1.8, 0.2], [0.1, 2.0, 0.2]],
        # Rz90 @ (0,.5,0) = (-.5,0,0); Rz90 Rz90 Rx90 @ (0,.3,0) = (0,0,.3);
        # Rz90 Rz90 Rx90 Rx90 @ (0,.2,0) = (0,.2,0)
        [[0.0, 1.0, 0.0], [-0.5, 1.0, 0.0], [-0.5, 1.0, 0.3], [-0.5, 1.2, 0.3]],
    ]
)


def write_chain(
    path: Path, unit: float = 1.0, frames: list[list] | None = None, header: str | None = None
) -> Path:
    frames = CHAIN_FRAMES if frames is None else frames
    text = header or CHAIN_HIERARCHY.format(spine=0.5 * unit, head=0.3 * unit, tip=0.2 * unit)
    lines = []
    for row in frames:
        row = [v * unit if i < 3 else v for i, v in enumerate(row)]
        lines.append(" ".join(str(v) for v in row))
    path.write_text(text + f"MOTION\nFrames: {len(frames)}\nFrame Time: 0.1\n" + "\n".join(lines) + "\n")
    return path


def test_chain_y_up(tmp_path: Path) -> None:
    m = read_bvh(write_chain(tmp_path / "chain.bvh"), end_sites=True)
    assert m.joint_names == ("Hips", "Spine", "Head", "Head_end") and m.parents == (-1, 0, 1, 2)
    assert m.fps == 10.0 and m.num_frames == 2 and m.meta["scale"] == 1.0
    # (x, y, z) Y-up -> (z, x, y) Z-up
    expected = CHAIN_Y_UP[..., [2, 0, 1]]
    np.testing.assert_allclose(m.positions, expected, atol=1e-12)
    # root turned Rz(90) in the Y-up file is Rx(90) about the Z-up world's x axis
    rx90 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    np.testing.assert_allclose(m.rotations[1, 0], rx90, atol=1e-12)
    np.testing.assert_allclose(m.rotations[0], np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-12)
    assert m.joint("Head_end")[0, 2] == pytest.approx(2.0)


def test_chain_z_up(tmp_path: Path) -> None:
    m = read_bvh(write_chain(tmp_path / "chain.bvh"), up="z", end_sites=True)
    np.testing.assert_allclose(m.positions, CHAIN_Y_UP, atol=1e-12)
    rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(m.rotations[1, 0], rz90, atol=1e-12)
    y = read_bvh(tmp_path / "chain.bvh", end_sites=True)
    p = Y_UP_TO_Z_UP
    np.testing.assert_allclose(y.rotations, p @ m.rotations @ p.T, atol=1e-12)


def test_unit_autoscale(tmp_path: Path) -> None:
    metres = read_bvh(write_chain(tmp_path / "m.bvh"))
    cm = read_bvh(write_chain(tmp_path / "cm.bvh", unit=100.0))
    assert cm.meta["scale"] == 0.01 and cm.meta["scale_source"] == "auto"
    assert cm.meta["height_file_units"] > 3.0 > metres.meta["height_file_units"]
    np.testing.assert_allclose(cm.positions, metres.positions, atol=1e-12)
    np.testing.assert_allclose(cm.rotations, metres.rotations, atol=1e-12)
    given = read_bvh(tmp_path / "cm.bvh", scale=0.01, fps=30.0)
    assert given.meta["scale_source"] == "given" and given.fps == 30.0
    np.testing.assert_allclose(given.positions, metres.positions, atol=1e-12)


def test_position_channels_on_every_joint(tmp_path: Path) -> None:
    """LAFAN1 style: 6 channels per joint, the position values repeat the offsets."""
    header = CHAIN_HIERARCHY.format(spine=0.5, head=0.3, tip=0.2).replace(
        "CHANNELS 3 Zrotation", "CHANNELS 6 Xposition Yposition Zposition Zrotation"
    )
    frames = [r[:6] + [0, 0.5, 0] + r[6:9] + [0, 0.3, 0] + r[9:] for r in CHAIN_FRAMES]
    m = read_bvh(write_chain(tmp_path / "lafan.bvh", frames=frames, header=header), end_sites=True)
    np.testing.assert_allclose(m.positions, CHAIN_Y_UP[..., [2, 0, 1]], atol=1e-12)


# --- bad files: one clear error each ------------------------------------------------------


def test_missing_required_joint(tmp_path: Path) -> None:
    path = write_chain(tmp_path / "chain.bvh")
    with pytest.raises(MotionValidationError) as err:
        read_bvh(path, required_joints=("Hips", "LeftFoot"))
    message = str(err.value)
    assert str(path) in message and "LeftFoot" in message and "Hips, Spine, Head" in message


def test_unknown_channel(tmp_path: Path) -> None:
    header = CHAIN_HIERARCHY.format(spine=0.5, head=0.3, tip=0.2).replace(
        "CHANNELS 3 Zrotation Xrotation Yrotation\n      End",
        "CHANNELS 3 Zrotation Wrotation Yrotation\n      End",
    )
    path = write_chain(tmp_path / "chain.bvh", header=header)
    with pytest.raises(MotionValidationError, match="unknown channel 'Wrotation'") as err:
        read_bvh(path)
    assert str(path) in str(err.value) and "line 13" in str(err.value) and "'Head'" in str(err.value)


def test_nan_value(tmp_path: Path) -> None:
    frames = [CHAIN_FRAMES[0], CHAIN_FRAMES[1][:7] + ["nan"] + CHAIN_FRAMES[1][8:]]
    path = write_chain(tmp_path / "chain.bvh", frames=frames)
    with pytest.raises(MotionValidationError, match="frame 1: non-finite value 'nan'") as err:
        read_bvh(path)
    assert str(path) in str(err.value) and "Spine" in str(err.value)


def test_zero_frames(tmp_path: Path) -> None:
    path = write_chain(tmp_path / "chain.bvh", frames=[])
    with pytest.raises(MotionValidationError, match="zero frames") as err:
        read_bvh(path)
    assert str(path) in str(err.value)


def test_wrong_value_count(tmp_path: Path) -> None:
    frames = [CHAIN_FRAMES[0], CHAIN_FRAMES[1][:-1]]
    path = write_chain(tmp_path / "chain.bvh", frames=frames)
    with pytest.raises(MotionValidationError, match="frame 1: expected 12 values .* got 11") as err:
        read_bvh(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (lambda t: t.replace("HIERARCHY\n", ""), "missing HIERARCHY"),
        (lambda t: t[: t.index("MOTION")], "missing MOTION"),
        (lambda t: t.rsplit("\n", 2)[0] + "\n", "Frames: 2 but the file has 1 frame lines"),
        (lambda t: t.replace("90 90 0 0 90 0", "90 90 0 0 x 0"), "frame 1: value 'x'"),
    ],
)
def test_other_bad_files(tmp_path: Path, edit, problem: str) -> None:
    path = write_chain(tmp_path / "chain.bvh")
    path.write_text(edit(path.read_text()))
    with pytest.raises(MotionValidationError) as err:
        read_bvh(path)
    assert str(path) in str(err.value) and problem in str(err.value)


# --- HumanMotion --------------------------------------------------------------------------


def test_human_motion_methods(tmp_path: Path) -> None:
    m = read_bvh(write_chain(tmp_path / "chain.bvh"))
    with pytest.raises(KeyError, match="available joints: Hips, Spine, Head"):
        m.joint("Neck")
    assert m.slice(1).num_frames == 1 and m.duration == pytest.approx(0.1)
    r = m.resample(20.0)  # one extra frame halfway
    assert r.num_frames == 3 and r.fps == 20.0
    np.testing.assert_allclose(r.positions[1], m.positions.mean(axis=0), atol=1e-12)
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    np.testing.assert_allclose(r.rotations[1, 0], [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-12)
    nearest = m.resample(20.0, rotation_method="nearest")
    assert nearest.rotations.shape == r.rotations.shape
    bad = HumanMotion(fps=10.0, joint_names=m.joint_names, parents=m.parents, positions=m.positions.copy())
    bad.positions[1, 2, 0] = np.nan
    with pytest.raises(MotionValidationError, match="src: field 'positions' frame 1: non-finite"):
        bad.validate("src")
    with pytest.raises(MotionValidationError, match="parent index 7 out of range"):
        HumanMotion(fps=10.0, joint_names=m.joint_names, parents=(-1, 0, 7), positions=m.positions).validate()
    with pytest.raises(MotionValidationError, match="'fps'"):
        HumanMotion(fps=0.0, joint_names=m.joint_names, parents=m.parents, positions=m.positions).validate()
    with pytest.raises(MotionValidationError, match="no frames"):
        m.slice(5).validate()
