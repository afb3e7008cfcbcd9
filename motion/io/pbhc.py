"""PBHC motion pickles (``.pkl``) without joblib and without trusting the pickle.

A PBHC motion file is a joblib pickle of ``{motion_name: dict}``; each dict holds
``root_trans_offset (N, 3)`` world root position, ``root_rot (N, 4)`` root orientation
**xyzw**, ``dof (N, 23)`` joint angles in the config's order, ``pose_aa (N, 27, 3)``,
``smpl_joints (N, 27, 3)``, ``contact_mask (N, 2)`` and ``fps``.

They are read by :mod:`motion.io.safe_pickle` (an allow-list unpickler that refuses
anything but numpy arrays, dtypes, scalars and the joblib wrapper).

:func:`write_pbhc` writes a plain protocol-4 pickle of ndarrays in the same layout, which
this reader (and ``joblib.load``) read back.
"""

from __future__ import annotations

import pickle
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from motion.format import MotionValidationError, RobotMotion, remap_joints, renormalised_quat
from motion.io.safe_pickle import SafeUnpickler, UnsafePickleError, safe_load_pickle
from robot import rotations
from robot.config import ROBOTS, assets_dir, load_robot_config

__all__ = [
    "UnsafePickleError",
    "SafeUnpickler",
    "safe_load_pickle",
    "read_pbhc_arrays",
    "read_pbhc",
    "write_pbhc",
    "pose_aa_from_motion",
]

PBHC_FPS_DEFAULT = 30
NUM_AUGMENT_JOINTS = 3  # PBHC's pose_aa: root + 23 joints + 3 extended links (zero rotation)


# ------------------------------------------------------------------------------------------
# PBHC layout
# ------------------------------------------------------------------------------------------


def pbhc_joint_names() -> tuple[str, ...]:
    """PBHC's ``dof`` columns: the wrist-locked G1's 23 joints (``assets/g1.toml``), whatever
    robot is active."""
    return load_robot_config(assets_dir() / ROBOTS["g1"]).joint_names


def _plain_value(value: Any) -> np.ndarray | float | Any:
    if isinstance(value, np.ndarray):
        return value
    if isinstance(value, (bool, np.bool_)):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    return value


def read_pbhc_arrays(path: str | Path, data: Any = None) -> dict[str, dict[str, np.ndarray | float]]:
    """All motions of a PBHC pickle: ``{motion_name: {field: array or float}}``.

    Arrays keep their stored dtype (PBHC stores float32); numbers (``fps``) become floats.
    Use this for fields :func:`read_pbhc` does not carry (``smpl_joints``, ``pose_aa``).
    """
    path = Path(path)
    if data is None:
        data = safe_load_pickle(path)
    if not isinstance(data, dict) or not data:
        raise MotionValidationError(
            f"{path}: expected a non-empty dict {{motion_name: dict}}, got {type(data).__name__}"
            + (" (empty)" if isinstance(data, dict) else "")
        )
    out: dict[str, dict[str, np.ndarray | float]] = {}
    for name, fields in data.items():
        if not isinstance(name, str) or not isinstance(fields, dict):
            raise MotionValidationError(
                f"{path}: entry {name!r} must map a motion name to a dict of arrays, "
                f"got {type(fields).__name__}"
            )
        out[name] = {str(k): _plain_value(v) for k, v in fields.items()}
    return out


_FIELD_TO_PBHC = {"root_pos": "root_trans_offset", "root_quat": "root_rot (xyzw)", "dof_pos": "dof"}


def read_pbhc(
    path: str | Path, key: str | None = None, *, clip_to_limits: bool = False, data: Any = None
) -> RobotMotion:
    """One motion of a PBHC pickle as a validated :class:`RobotMotion`.

    ``key`` picks the motion when the file holds several (default: the first). The root
    quaternion is converted xyzw -> wxyz and renormalised when its norm is within
    ``QUAT_NORM_TOL`` of 1 (otherwise validation reports the frame). Joint angles are kept
    as stored; validation admits ``JOINT_LIMIT_TOL`` beyond the URDF limits. With
    ``clip_to_limits=True`` they are clipped to the limits and the largest clip is recorded
    in ``meta['clipped_max_rad']``. A missing ``contact_mask`` becomes zeros
    (``meta['contact_mask'] = 'missing'``). ``meta['pbhc_key']`` holds the motion's key.
    """
    path = Path(path)
    motions = read_pbhc_arrays(path, data)
    if key is None:
        key = next(iter(motions))
    elif key not in motions:
        raise MotionValidationError(f"{path}: no motion {key!r}; the file holds {list(motions)}")
    fields = motions[key]
    src = f"{path} [{key}]"
    cfg = load_robot_config()

    def fail(name: str, message: str) -> None:
        raise MotionValidationError(f"{src}: field '{name}' {message}")

    for name in ("root_trans_offset", "root_rot", "dof", "fps"):
        if name not in fields:
            fail(name, f"is missing (fields present: {sorted(fields)})")
    fps = fields["fps"]
    if not isinstance(fps, float):
        fail("fps", f"must be a number, got {type(fps).__name__}")
    arrays: dict[str, np.ndarray] = {}
    n = None
    pbhc_joints = pbhc_joint_names()
    widths = {"root_trans_offset": 3, "root_rot": 4, "dof": len(pbhc_joints), "contact_mask": 2}
    for name, width in widths.items():
        if name not in fields:
            continue
        value = fields[name]
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiub":
            fail(name, f"must be a numeric array, got {type(value).__name__}")
        if value.ndim != 2 or value.shape[1] != width:
            fail(name, f"must have shape (N, {width}), got {value.shape}")
        if n is None:
            n = value.shape[0]
        elif value.shape[0] != n:
            fail(name, f"has {value.shape[0]} frames, root_trans_offset has {n}")
        arrays[name] = value.astype(np.float64)

    meta: dict[str, Any] = {"source_format": "pbhc", "pbhc_key": key}
    quat = rotations.xyzw_to_wxyz(arrays["root_rot"])
    quat = renormalised_quat(quat)
    dof = remap_joints(arrays["dof"], pbhc_joints, source=src)
    if clip_to_limits:
        clipped = np.clip(dof, cfg.dof_lower, cfg.dof_upper)
        meta["clipped_max_rad"] = float(np.max(np.abs(clipped - dof), initial=0.0))
        dof = clipped
    if "contact_mask" in arrays:
        contact = arrays["contact_mask"]
    else:
        contact = np.zeros((len(dof), 2))
        meta["contact_mask"] = "missing"
    motion = RobotMotion(
        fps=fps,
        root_pos=arrays["root_trans_offset"],
        root_quat=quat,
        dof_pos=dof,
        contact_mask=contact,
        joint_names=cfg.joint_names,
        name=path.stem if len(motions) == 1 else Path(key).name,
        meta=meta,
    )
    try:
        return motion.validate(src)
    except MotionValidationError as exc:
        msg = str(exc)
        for ours, theirs in _FIELD_TO_PBHC.items():
            msg = msg.replace(f"field '{ours}'", f"field '{ours}' (PBHC '{theirs}')")
        raise MotionValidationError(msg) from None


def _joint_axes() -> np.ndarray:
    """(23, 3) joint axes from the URDF, in PBHC's joint order."""
    cfg = load_robot_config()
    root = ET.parse(cfg.urdf_path).getroot()
    axes = {}
    for joint in root.findall("joint"):
        axis = joint.find("axis")
        if axis is not None:
            axes[joint.get("name")] = [float(v) for v in axis.get("xyz").split()]
    return np.array([axes[name] for name in pbhc_joint_names()], dtype=float)


def _pbhc_dof(motion: RobotMotion) -> np.ndarray:
    return remap_joints(motion.dof_pos, motion.joint_names, pbhc_joint_names())


def pose_aa_from_motion(motion: RobotMotion) -> np.ndarray:
    """PBHC's ``pose_aa`` (T, 27, 3): root rotation vector, joint axis * angle, 3 zero links."""
    root = rotations.log(motion.root_quat)[:, None, :]
    joints = _pbhc_dof(motion)[:, :, None] * _joint_axes()[None]
    extra = np.zeros((motion.num_frames, NUM_AUGMENT_JOINTS, 3))
    return np.concatenate([root, joints, extra], axis=1)


def write_pbhc(
    motion: RobotMotion,
    path: str | Path,
    key: str | None = None,
    *,
    extra: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write ``motion`` as a PBHC pickle ``{key: {...}}`` (plain protocol-4 pickle of ndarrays).

    Fields: ``root_trans_offset``, ``root_rot`` (xyzw), ``dof``, ``contact_mask``,
    ``pose_aa`` (derived, see :func:`pose_aa_from_motion`) as float64, and ``fps`` (an int
    when integral, as in PBHC's files). ``extra`` adds arrays such as ``smpl_joints``.
    ``key`` defaults to ``motion.meta['pbhc_key']`` or ``motion.name``.
    """
    path = Path(path)
    motion.validate(str(path))
    if key is None:
        key = str(motion.meta.get("pbhc_key", motion.name))
    fps: int | float = int(motion.fps) if float(motion.fps).is_integer() else float(motion.fps)
    fields: dict[str, Any] = {
        "root_trans_offset": np.ascontiguousarray(motion.root_pos, dtype=np.float64),
        "pose_aa": pose_aa_from_motion(motion),
        "dof": np.ascontiguousarray(_pbhc_dof(motion), dtype=np.float64),  # 23: PBHC's robot
        "root_rot": np.ascontiguousarray(rotations.wxyz_to_xyzw(motion.root_quat), dtype=np.float64),
        "contact_mask": np.ascontiguousarray(motion.contact_mask, dtype=np.float64),
    }
    for name, value in (extra or {}).items():
        value = np.asarray(value)
        if value.dtype.hasobject:
            raise MotionValidationError(f"{path}: extra field '{name}' has an object dtype")
        fields[name] = value
    fields["fps"] = fps
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump({key: fields}, f, protocol=4)
    return path
