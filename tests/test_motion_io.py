"""motion.io: npz / PBHC pickle / CSV readers and writers, and their error messages."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import motion.io as mio
from motion.format import MotionValidationError, RobotMotion
from motion.io import (
    MotionNotFoundError,
    load_motion,
    read_csv,
    save_motion,
    write_csv,
)
from motion.io.csv import G1_29DOF_JOINT_NAMES
from robot import rotations
from robot.config import load_robot_config

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
PBHC_DIR = SHARED_DATA / "pbhc_motions"
needs_pbhc = pytest.mark.skipif(not PBHC_DIR.is_dir(), reason=f"{PBHC_DIR} absent")

CFG = load_robot_config()
T = 24


def make_motion(seed: int = 0, n: int = T) -> RobotMotion:
    rng = np.random.default_rng(seed)
    lo, hi = CFG.dof_lower, CFG.dof_upper
    return RobotMotion(
        fps=30.0,
        root_pos=rng.normal(size=(n, 3)) + [0.0, 0.0, 0.8],
        root_quat=rotations.normalize(rng.normal(size=(n, 4))),
        dof_pos=lo + (hi - lo) * rng.uniform(0.05, 0.95, size=(n, CFG.num_dof)),
        contact_mask=rng.integers(0, 2, size=(n, 2)).astype(float),
        name="synthetic",
        meta={"origin": "test", "n": n},
    )


def assert_same(a: RobotMotion, b: RobotMotion, quat_atol: float = 0.0) -> None:
    assert a.fps == b.fps
    assert np.array_equal(a.root_pos, b.root_pos)
    assert np.array_equal(a.dof_pos, b.dof_pos)
    assert np.array_equal(a.contact_mask, b.contact_mask)
    if quat_atol:
        np.testing.assert_allclose(a.root_quat, b.root_quat, rtol=0, atol=quat_atol)
    else:
        assert np.array_equal(a.root_quat, b.root_quat)
    assert tuple(a.joint_names) == tuple(b.joint_names)


def raw_npz(path: Path, **overrides) -> Path:
    """An .npz written without validation (RobotMotion.save would refuse bad data)."""
    m = make_motion()
    fields = dict(
        fps=np.float64(m.fps),
        root_pos=m.root_pos,
        root_quat=m.root_quat,
        dof_pos=m.dof_pos,
        contact_mask=m.contact_mask,
    )
    fields.update(overrides)
    np.savez(path, **fields)
    return path


# ------------------------------------------------------------------------------------------
# npz
# ------------------------------------------------------------------------------------------


def test_npz_round_trip_lossless(tmp_path):
    m = make_motion()
    p = save_motion(m, tmp_path / "m.npz")
    back = load_motion(p)
    assert_same(m, back)
    assert back.name == "synthetic" and back.meta == m.meta
    p2 = save_motion(back, tmp_path / "m2.npz")
    assert_same(back, load_motion(str(p2)))


def test_a_planned_contact_wrench_survives_the_file_slicing_and_resampling(tmp_path):
    m = make_motion()
    wrench = np.random.default_rng(0).normal(size=(m.num_frames, 2, 6))
    planned = replace(m, contact_wrench=wrench)
    back = load_motion(save_motion(planned, tmp_path / "planned.npz"))
    np.testing.assert_array_equal(back.contact_wrench, wrench)
    np.testing.assert_array_equal(back.slice(3, 9).contact_wrench, wrench[3:9])
    half = back.resample(back.fps / 2)  # every second frame: the samples themselves
    np.testing.assert_allclose(half.contact_wrench, wrench[::2][: half.num_frames])
    assert load_motion(save_motion(m, tmp_path / "kinematic.npz")).contact_wrench is None


@pytest.mark.parametrize(
    "override, expected",
    [
        ("nan", ["dof_pos", "frame 5", "non-finite"]),
        ("wrench_nan", ["contact_wrench", "frame 6", "non-finite"]),
        ("wrench_shape", ["contact_wrench", "shape"]),
        ("shape", ["root_pos", "shape"]),
        ("quat", ["root_quat", "frame 7", "norm"]),
        ("fps0", ["fps", "> 0"]),
        ("fpsneg", ["fps", "> 0"]),
        ("limit", ["dof_pos", "frame 4", CFG.joint_names[3], "outside"]),
    ],
)
def test_npz_bad_inputs_name_file_field_frame(tmp_path, override, expected):
    m = make_motion()
    if override == "nan":
        dof = m.dof_pos.copy()
        dof[5, 2] = np.nan
        kw = {"dof_pos": dof}
    elif override == "shape":
        kw = {"root_pos": m.root_pos[:, :2]}
    elif override == "quat":
        q = m.root_quat.copy()
        q[7] *= 1.1
        kw = {"root_quat": q}
    elif override == "fps0":
        kw = {"fps": np.float64(0.0)}
    elif override == "fpsneg":
        kw = {"fps": np.float64(-30.0)}
    elif override.startswith("wrench"):
        wrench = np.zeros((m.num_frames, 2, 6))
        wrench[6, 1, 4] = np.nan
        kw = {"contact_wrench": wrench if override == "wrench_nan" else wrench[:, :, :3]}
    else:
        dof = m.dof_pos.copy()
        dof[4, 3] = CFG.dof_upper[3] + 0.01
        kw = {"dof_pos": dof}
    p = raw_npz(tmp_path / f"bad_{override}.npz", **kw)
    with pytest.raises(MotionValidationError) as err:
        load_motion(p)
    msg = str(err.value)
    assert f"bad_{override}.npz" in msg
    for part in expected:
        assert part in msg, msg


def test_joint_within_tolerance_is_accepted(tmp_path):
    m = make_motion()
    dof = m.dof_pos.copy()
    dof[0, 0] = CFG.dof_upper[0] + 5e-4  # validation admits 1e-3 rad
    p = raw_npz(tmp_path / "tol.npz", dof_pos=dof)
    assert load_motion(p).dof_pos[0, 0] == dof[0, 0]  # kept, not clipped


# ------------------------------------------------------------------------------------------
# built-in names, dispatch
# ------------------------------------------------------------------------------------------


def test_builtin_name_lookup_and_unknown_name(tmp_path, monkeypatch):
    (tmp_path / "motions").mkdir()
    make_motion().save(tmp_path / "motions" / "wave.npz")
    monkeypatch.setattr(mio, "assets_dir", lambda: tmp_path)
    assert load_motion("wave").num_frames == T
    assert load_motion("wave.npz").num_frames == T
    with pytest.raises(MotionNotFoundError) as err:
        load_motion("no_such_motion")
    assert "no_such_motion" in str(err.value) and "wave" in str(err.value)
    with pytest.raises(MotionNotFoundError, match="missing.pkl"):
        load_motion(tmp_path / "missing.pkl")


def test_unknown_extension(tmp_path):
    p = tmp_path / "m.txt"
    p.write_text("x")
    with pytest.raises(MotionValidationError, match=r"m\.txt.*extension"):
        load_motion(p)
    with pytest.raises(MotionValidationError, match="extension"):
        save_motion(make_motion(), tmp_path / "m.bvh")


# ------------------------------------------------------------------------------------------
# CSV
# ------------------------------------------------------------------------------------------


def _csv_values(path: Path) -> np.ndarray:
    return np.array([[float(v) for v in line.split(",")] for line in path.read_text().splitlines()])


def test_csv_round_trip_lossless(tmp_path):
    m = make_motion()
    p1 = write_csv(m, tmp_path / "a.csv")
    back = read_csv(p1, fps=30.0)
    assert back.num_frames == T and back.fps == 30.0
    assert back.meta["csv_dof"] == 23 and not back.contact_mask.any()
    assert np.array_equal(back.root_pos, m.root_pos) and np.array_equal(back.dof_pos, m.dof_pos)
    np.testing.assert_allclose(back.root_quat, m.root_quat, rtol=0, atol=1e-15)
    p2 = write_csv(back, tmp_path / "b.csv")
    a, b = _csv_values(p1), _csv_values(p2)
    assert a.shape == (T, 7 + 23)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert np.array_equal(np.delete(a, range(3, 7), axis=1), np.delete(b, range(3, 7), axis=1))
    # quaternion columns are x y z w
    assert np.array_equal(a[:, 3:7], rotations.wxyz_to_xyzw(m.root_quat))


def test_csv_29_columns_map_to_23(tmp_path):
    m = make_motion()
    idx = [G1_29DOF_JOINT_NAMES.index(n) for n in CFG.joint_names]
    joints29 = np.full((T, 29), 0.123)  # wrists get a recognisable value, then are dropped
    joints29[:, idx] = m.dof_pos
    data = np.concatenate([m.root_pos, rotations.wxyz_to_xyzw(m.root_quat), joints29], axis=1)
    p = tmp_path / "g1_29.csv"
    p.write_text("".join(",".join(map(repr, row)) + "\n" for row in data.tolist()))
    back = read_csv(p)
    assert back.meta["csv_dof"] == 29
    assert np.array_equal(back.dof_pos, m.dof_pos)
    out = _csv_values(write_csv(back, tmp_path / "out29.csv", dof=29))
    assert out.shape == (T, 36)
    wrists = [i for i, n in enumerate(G1_29DOF_JOINT_NAMES) if "wrist" in n]
    assert len(wrists) == 6 and not out[:, 7:][:, wrists].any()
    assert np.array_equal(read_csv(tmp_path / "out29.csv").dof_pos, m.dof_pos)
    with pytest.raises(ValueError, match="23 or 29"):
        write_csv(back, tmp_path / "x.csv", dof=27)


def test_29dof_order_is_the_urdf_order():
    root = ET.parse(CFG.urdf_path).getroot()
    movable = tuple(
        j.get("name") for j in root.findall("joint") if j.get("type") in ("revolute", "continuous")
    )
    assert movable == G1_29DOF_JOINT_NAMES


def test_csv_contact_mask_supplied(tmp_path):
    m = make_motion()
    back = read_csv(write_csv(m, tmp_path / "c.csv"), contact_mask=m.contact_mask, fps=50.0)
    assert np.array_equal(back.contact_mask, m.contact_mask) and back.fps == 50.0


def _write_rows(path: Path, rows: list[list[str]]) -> Path:
    path.write_text("".join(",".join(r) + "\n" for r in rows))
    return path


def _good_row() -> list[str]:
    m = make_motion(n=1)
    vals = [*m.root_pos[0], *rotations.wxyz_to_xyzw(m.root_quat)[0], *m.dof_pos[0]]
    return [repr(float(v)) for v in vals]


def test_csv_wrong_column_count_names_row(tmp_path):
    row = _good_row()
    p = _write_rows(tmp_path / "cols.csv", [row, row, row[:-1]])
    with pytest.raises(MotionValidationError) as err:
        read_csv(p)
    msg = str(err.value)
    assert "cols.csv" in msg and "row 3" in msg and "frame 2" in msg and "29 columns" in msg
    p = _write_rows(tmp_path / "first.csv", [row[:12]])
    with pytest.raises(
        MotionValidationError, match=r"first\.csv: row 1 \(frame 0\) has 12 columns; expected 30"
    ):
        read_csv(p)


def test_csv_non_numeric_names_row_and_column(tmp_path):
    row = _good_row()
    bad = list(row)
    bad[10] = "abc"
    p = _write_rows(tmp_path / "text.csv", [row, bad])
    with pytest.raises(MotionValidationError) as err:
        read_csv(p)
    msg = str(err.value)
    assert "text.csv" in msg and "row 2 (frame 1)" in msg and f"column 11 ({CFG.joint_names[3]})" in msg
    assert "'abc'" in msg
    header = ["x"] * len(row)
    with pytest.raises(MotionValidationError, match="no header"):
        read_csv(_write_rows(tmp_path / "hdr.csv", [header, row]))


def test_csv_bad_quaternion_and_empty(tmp_path):
    row = _good_row()
    bad = list(row)
    bad[3:7] = ["0.0", "0.0", "0.0", "2.0"]
    p = _write_rows(tmp_path / "quat.csv", [row, row, bad])
    with pytest.raises(MotionValidationError, match=r"quat\.csv: field 'root_quat' frame 2"):
        read_csv(p)
    (tmp_path / "empty.csv").write_text("\n")
    with pytest.raises(MotionValidationError, match=r"empty\.csv.*no frames"):
        read_csv(tmp_path / "empty.csv")


# ------------------------------------------------------------------------------------------
# PBHC pickles
