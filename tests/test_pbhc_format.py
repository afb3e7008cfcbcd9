"""motion.io's PBHC pickle reader and writer: round trips, bad fields, pickles that must not
run, joblib's layout, and the real PBHC clips."""

from __future__ import annotations

import os
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from motion.format import MotionValidationError
from motion.io import (
    UnsafePickleError,
    load_motion,
    read_pbhc,
    read_pbhc_arrays,
    save_motion,
    write_pbhc,
)
from motion.io.pbhc import pose_aa_from_motion, safe_load_pickle
from robot import rotations
from tests.test_motion_io import CFG, PBHC_DIR, T, assert_same, make_motion, needs_pbhc


def test_pbhc_round_trip(tmp_path):
    m = make_motion()
    p = save_motion(m, tmp_path / "m.pkl")
    back = load_motion(p)
    assert_same(m, back, quat_atol=1e-15)
    assert back.meta["pbhc_key"] == "synthetic" and back.name == "m"
    arrays = read_pbhc_arrays(p)["synthetic"]
    assert set(arrays) >= {"root_trans_offset", "root_rot", "dof", "pose_aa", "contact_mask", "fps"}
    assert arrays["fps"] == 30.0 and arrays["pose_aa"].shape == (T, 27, 3)
    assert np.array_equal(arrays["root_rot"], rotations.wxyz_to_xyzw(m.root_quat))
    # writing what was read gives the same motion again
    back2 = read_pbhc(write_pbhc(back, tmp_path / "m2.pkl"))
    assert_same(back, back2, quat_atol=1e-15)


def test_pbhc_multiple_motions_and_key(tmp_path):
    a, b = make_motion(1), make_motion(2, n=10)
    p = tmp_path / "two.pkl"
    write_pbhc(a, tmp_path / "a.pkl", key="first")
    write_pbhc(b, tmp_path / "b.pkl", key="dir/second")
    both = {**safe_load_pickle(tmp_path / "a.pkl"), **safe_load_pickle(tmp_path / "b.pkl")}
    p.write_bytes(pickle.dumps(both, protocol=4))
    assert read_pbhc(p).num_frames == T
    second = read_pbhc(p, key="dir/second")
    assert second.num_frames == 10 and second.name == "second"
    with pytest.raises(MotionValidationError, match="no motion 'third'.*first"):
        read_pbhc(p, key="third")


def _pbhc_dict(**overrides) -> dict:
    m = make_motion()
    fields = {
        "root_trans_offset": m.root_pos.astype(np.float32),
        "root_rot": rotations.wxyz_to_xyzw(m.root_quat).astype(np.float32),
        "dof": m.dof_pos.astype(np.float32),
        "contact_mask": m.contact_mask,
        "fps": 30,
    }
    fields.update(overrides)
    return {"clip": fields}


def _dump(path: Path, obj) -> Path:
    path.write_bytes(pickle.dumps(obj, protocol=4))
    return path


def test_pbhc_bad_fields(tmp_path):
    m = make_motion()
    cases = {
        "shape": (_pbhc_dict(root_rot=np.zeros((T, 3))), ["root_rot", "shape"]),
        "missing": (_pbhc_dict(dof=None), ["dof", "missing"]),
        "quat": (
            _pbhc_dict(root_rot=np.tile([0.0, 0.0, 0.0, 3.0], (T, 1))),
            ["root_quat", "root_rot", "frame 0"],
        ),
        "fps": (_pbhc_dict(fps=0), ["fps", "> 0"]),
    }
    for name, (data, expected) in cases.items():
        if data["clip"].get("dof", 0) is None:
            del data["clip"]["dof"]
        p = _dump(tmp_path / f"{name}.pkl", data)
        with pytest.raises(MotionValidationError) as err:
            read_pbhc(p)
        msg = str(err.value)
        assert f"{name}.pkl" in msg, msg
        for part in expected:
            assert part in msg, msg
    dof = m.dof_pos.copy()
    dof[6, 9] = CFG.dof_lower[9] - 0.02
    p = _dump(tmp_path / "limit.pkl", _pbhc_dict(dof=dof))
    with pytest.raises(MotionValidationError) as err:
        read_pbhc(p)
    assert (
        "limit.pkl" in str(err.value) and "frame 6" in str(err.value) and CFG.joint_names[9] in str(err.value)
    )
    clipped = read_pbhc(p, clip_to_limits=True)
    assert clipped.dof_pos[6, 9] == CFG.dof_lower[9]
    assert clipped.meta["clipped_max_rad"] == pytest.approx(0.02)


class _ShellPayload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _EvalPayload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (eval, (f"open({str(self.marker)!r}, 'w')",))


@pytest.mark.parametrize("payload_cls, refused", [(_ShellPayload, "system"), (_EvalPayload, "builtins.eval")])
def test_pbhc_reduce_payload_is_refused_and_not_run(tmp_path, payload_cls, refused):
    marker = tmp_path / "pwned"
    p = _dump(tmp_path / "evil.pkl", {"clip": {"dof": payload_cls(marker), "fps": 30}})
    with pytest.raises(UnsafePickleError) as err:
        read_pbhc(p)
    msg = str(err.value)
    assert "evil.pkl" in msg and refused in msg and "not allowed" in msg
    assert isinstance(err.value, MotionValidationError)
    assert not marker.exists()
    with pytest.raises(UnsafePickleError):
        load_motion(p)
    assert not marker.exists()


def test_pbhc_object_dtype_refused(tmp_path):
    p = _dump(tmp_path / "obj.pkl", _pbhc_dict(dof=np.array([1, "a"], dtype=object)))
    with pytest.raises(UnsafePickleError, match=r"obj\.pkl.*object dtype"):
        read_pbhc(p)


def test_pbhc_not_a_dict(tmp_path):
    with pytest.raises(MotionValidationError, match=r"list\.pkl.*dict"):
        read_pbhc(_dump(tmp_path / "list.pkl", [1, 2]))


# A joblib-layout writer (NumpyArrayWrapper + raw bytes after the BUILD), so the joblib
# path is tested without joblib and without the shared data.


class _FakeWrapper:
    pass


_FakeWrapper.__module__ = "joblib.numpy_pickle"
_FakeWrapper.__qualname__ = _FakeWrapper.__name__ = "NumpyArrayWrapper"


class _JoblibLikePickler(pickle._Pickler):
    def __init__(self, file, align: bool):
        super().__init__(file, protocol=4)
        self._fh = file
        self._align = align

    def save(self, obj, save_persistent_id=True):
        if type(obj) is not np.ndarray:
            return super().save(obj, save_persistent_id)
        order = "F" if obj.flags.f_contiguous and not obj.flags.c_contiguous else "C"
        wrapper = _FakeWrapper()
        wrapper.__dict__.update(
            subclass=np.ndarray, shape=obj.shape, order=order, dtype=obj.dtype, allow_mmap=True
        )
        if self._align:
            wrapper.numpy_array_alignment_bytes = 16
        super().save(wrapper)
        self.framer.commit_frame(force=True)
        if self._align:
            pad = 16 - (self._fh.tell() + 1) % 16
            self._fh.write(bytes([pad]) + b"\xff" * pad)
        self._fh.write(obj.tobytes(order=order))


@pytest.fixture
def fake_joblib(monkeypatch):
    pkg = types.ModuleType("joblib")
    sub = types.ModuleType("joblib.numpy_pickle")
    sub.NumpyArrayWrapper = _FakeWrapper
    pkg.numpy_pickle = sub
    monkeypatch.setitem(sys.modules, "joblib", pkg)
    monkeypatch.setitem(sys.modules, "joblib.numpy_pickle", sub)


def _joblib_dump(path: Path, obj, align: bool = True) -> Path:
    with open(path, "wb") as f:
        _JoblibLikePickler(f, align).dump(obj)
    return path


@pytest.mark.parametrize("align", [True, False])
def test_joblib_layout_arrays(tmp_path, fake_joblib, align):
    m = make_motion()
    data = _pbhc_dict()
    data["clip"]["smpl_joints"] = np.asfortranarray(np.arange(T * 27 * 3, dtype=np.float32).reshape(T, 27, 3))
    data["clip"]["pose_aa"] = np.asfortranarray(pose_aa_from_motion(m))
    p = _joblib_dump(tmp_path / "jl.pkl", data, align)
    assert b"NumpyArrayWrapper" in p.read_bytes()
    arrays = read_pbhc_arrays(p)["clip"]
    for key, value in data["clip"].items():
        if isinstance(value, np.ndarray):
            assert arrays[key].dtype == value.dtype and np.array_equal(arrays[key], value), key
    back = read_pbhc(p)
    np.testing.assert_allclose(back.dof_pos, m.dof_pos, atol=1e-6)


def test_joblib_layout_truncated(tmp_path, fake_joblib):
    full = _joblib_dump(tmp_path / "full.pkl", _pbhc_dict()).read_bytes()
    for cut in (5, len(full) // 3, len(full) - 2):
        p = tmp_path / f"cut{cut}.pkl"
        p.write_bytes(full[:cut])
        with pytest.raises(MotionValidationError, match=rf"cut{cut}\.pkl: file is truncated"):
            read_pbhc(p)


def test_empty_pickle_file(tmp_path):
    (tmp_path / "empty.pkl").write_bytes(b"")
    with pytest.raises(MotionValidationError, match=r"empty\.pkl: file is truncated"):
        read_pbhc(tmp_path / "empty.pkl")


# ------------------------------------------------------------------------------------------
# the real PBHC files
# ------------------------------------------------------------------------------------------


@needs_pbhc
def test_real_pbhc_horse_stance():
    p = PBHC_DIR / "Horse-stance_pose.pkl"
    m = load_motion(p)
    assert m.fps == 30.0 and m.num_frames == 210 and m.name == "Horse-stance_pose"
    np.testing.assert_allclose(np.linalg.norm(m.root_quat, axis=1), 1.0, atol=1e-12)
    raw = read_pbhc_arrays(p)
    (key,) = raw
    assert m.meta["pbhc_key"] == key
    f = raw[key]
    assert f["smpl_joints"].shape == (210, 27, 3) and f["dof"].shape == (210, 23)
    assert f["fps"] == 30.0
    # xyzw -> wxyz
    np.testing.assert_allclose(m.root_quat, rotations.xyzw_to_wxyz(f["root_rot"]), atol=1e-6)
    np.testing.assert_allclose(pose_aa_from_motion(m), f["pose_aa"], atol=1e-5)
    assert np.array_equal(m.dof_pos, f["dof"].astype(float))


@needs_pbhc
def test_real_pbhc_all_files_load_and_round_trip(tmp_path):
    files = sorted(PBHC_DIR.glob("*.pkl"))
    assert files
    for p in files:
        m = read_pbhc(p)
        assert m.fps == 30.0 and m.num_frames > 100
        assert np.all(m.dof_pos >= CFG.dof_lower) and np.all(m.dof_pos <= CFG.dof_upper)
        smpl = read_pbhc_arrays(p)[m.meta["pbhc_key"]]["smpl_joints"]
        out = write_pbhc(m, tmp_path / p.name, extra={"smpl_joints": smpl})
        back = read_pbhc(out)
        assert_same(m, back, quat_atol=1e-15)
        assert back.meta["pbhc_key"] == m.meta["pbhc_key"]
        assert np.array_equal(read_pbhc_arrays(out)[m.meta["pbhc_key"]]["smpl_joints"], smpl)


@needs_pbhc
def test_real_pbhc_truncated(tmp_path):
    data = (PBHC_DIR / "Horse-stance_pose.pkl").read_bytes()
    p = tmp_path / "Horse-stance_cut.pkl"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(MotionValidationError, match=r"Horse-stance_cut\.pkl: file is truncated"):
        read_pbhc(p)
