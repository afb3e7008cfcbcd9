"""GMR's retargeted robot-motion pickle (General Motion Retargeting, YanjieZe/GMR).

Layout followed: GMR's ``scripts/smplx_to_robot.py`` and ``scripts/bvh_to_robot.py``
(stored versions 05cc56a and 1fc63aa), which ``pickle.dump`` one plain dict:

* ``fps``: a Python number (GMR's SMPL-X path can write a non-integral one);
* ``root_pos`` (T, 3) float64: the world position of the ``pelvis`` (the free joint's body);
* ``root_rot`` (T, 4) float64: its orientation, **xyzw** (MuJoCo's qpos reordered);
* ``dof_pos`` (T, 29) float64: the G1's joints in its MJCF order
  (``assets/unitree_g1/g1_mocap_29dof.xml``: left leg 6, right leg 6, waist 3, left arm 7,
  right arm 7, the CSV module's ``G1_29DOF_JOINT_NAMES``); GMR's ``nokov`` BVH format
  writes 23 columns (wrists dropped), which is our order too;
* ``local_body_pos`` (T, B, 3) float32 or None: body positions in the pelvis frame;
* ``link_body_list``: B body names, or None.

Our reader takes 29 or 23 columns and maps them to the active robot's joints
(``motion.format.remap_joints``: the wrists dropped on the 23-DoF G1). GMR stores no foot contacts: the reader derives them with the paper's Eq. 2 on
the ankles (``meta['contact_mask'] = 'derived (Eq. 2)'``) unless the file carries our
extension key ``contact_mask`` (T, 2), which :func:`write_gmr` adds and GMR ignores.

The file is read by the restricted unpickler (:mod:`motion.io.safe_pickle`): no payload
runs, whatever the file holds.
"""

from __future__ import annotations

import math
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from motion.format import MotionValidationError, RobotMotion, remap_joints, renormalised_quat
from motion.io.csv import joint_columns
from motion.io.foreign import motion_with_contacts
from motion.io.safe_pickle import safe_load_pickle
from robot import rotations

__all__ = ["GMR_KEYS", "is_gmr", "read_gmr", "write_gmr", "G1_BODIES"]

GMR_KEYS = ("fps", "root_pos", "root_rot", "dof_pos", "local_body_pos", "link_body_list")

# The G1's 30 links in its MJCF's depth-first order (mjlab's g1.xml; GMR's mocap XML adds
# toes, head and hands): the bodies our writers list.
G1_BODIES = (
    "pelvis",
    "left_hip_pitch_link", "left_hip_roll_link", "left_hip_yaw_link",
    "left_knee_link", "left_ankle_pitch_link", "left_ankle_roll_link",
    "right_hip_pitch_link", "right_hip_roll_link", "right_hip_yaw_link",
    "right_knee_link", "right_ankle_pitch_link", "right_ankle_roll_link",
    "waist_yaw_link", "waist_roll_link", "torso_link",
    "left_shoulder_pitch_link", "left_shoulder_roll_link", "left_shoulder_yaw_link",
    "left_elbow_link", "left_wrist_roll_link", "left_wrist_pitch_link", "left_wrist_yaw_link",
    "right_shoulder_pitch_link", "right_shoulder_roll_link", "right_shoulder_yaw_link",
    "right_elbow_link", "right_wrist_roll_link", "right_wrist_pitch_link", "right_wrist_yaw_link",
)  # fmt: skip


def is_gmr(data: Any) -> bool:
    """Whether an unpickled object is meant as GMR's layout (a flat dict with any of its
    keys) rather than PBHC's ``{motion_name: dict}``."""
    return (
        isinstance(data, dict)
        and any(k in data for k in GMR_KEYS[1:])
        and not any(isinstance(v, dict) for v in data.values())
    )


def read_gmr(path: str | Path, data: dict | None = None) -> RobotMotion:
    """A GMR robot-motion pickle as a validated RobotMotion (``data``: the already
    unpickled dict, to spare a second read). Errors name the file and the field; frame
    errors (a bad quaternion, a joint past its limit) name the frame."""
    path = Path(path)
    if data is None:
        data = safe_load_pickle(path)
    src = f"{path} (GMR pickle)"
    if not isinstance(data, dict):
        raise MotionValidationError(
            f"{src}: expected a dict with keys {list(GMR_KEYS[:4])}, got {type(data).__name__}"
        )

    def fail(name: str, message: str):
        raise MotionValidationError(f"{src}: field '{name}' {message}")

    for name in GMR_KEYS[:4]:
        if name not in data:
            fail(name, f"is missing (fields present: {sorted(map(str, data))})")
    fps = data["fps"]
    if isinstance(fps, np.ndarray) and fps.size == 1:
        fps = fps.reshape(()).item()
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)):
        fail("fps", f"must be a number, got {type(fps).__name__}")
    if not math.isfinite(float(fps)) or fps <= 0:
        fail("fps", f"must be positive and finite, got {fps}")

    def array(name: str, widths: tuple[int, ...]) -> np.ndarray:
        value = data[name]
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu":
            fail(name, f"must be a numeric array, got {type(value).__name__}")
        if value.ndim != 2 or value.shape[1] not in widths:
            want = " or ".join(f"(T, {w})" for w in widths)
            fail(name, f"must have shape {want}, got {value.shape}")
        return value.astype(np.float64)

    root_pos = array("root_pos", (3,))
    root_rot = array("root_rot", (4,))
    dof = array("dof_pos", (29, 23))
    n = len(root_pos)
    if n == 0:
        fail("root_pos", "has no frames")
    for name, value in (("root_rot", root_rot), ("dof_pos", dof)):
        if len(value) != n:
            fail(name, f"has {len(value)} frames, root_pos has {n}")
    meta: dict[str, Any] = {"source_format": "gmr", "gmr_dof": dof.shape[1]}
    dof = remap_joints(dof, joint_columns(dof.shape[1]), source=src)
    quat = rotations.xyzw_to_wxyz(root_rot)
    quat = renormalised_quat(quat)
    return motion_with_contacts(
        src, float(fps), root_pos, quat, dof, data.get("contact_mask"), path.stem, meta
    )


def write_gmr(motion: RobotMotion, path: str | Path, dof: int = 29) -> Path:
    """``motion`` as a GMR pickle (plain protocol-4 pickle of a dict of float64 arrays,
    as GMR writes it): ``dof=29`` writes GMR's G1 order (the wrists at 0 from the 23-DoF
    G1), ``dof=23`` the wrist-locked G1's. ``local_body_pos`` holds the 30 links of :data:`G1_BODIES` in the pelvis
    frame (float32, as GMR's BVH path); ``contact_mask`` is our extension key."""
    from robot.model import default_robot

    if dof not in (23, 29):
        raise ValueError(f"dof must be 23 or 29, got {dof}")
    path = Path(path)
    motion.validate(str(path))
    joints = np.asarray(motion.dof_pos, dtype=np.float64)
    n = motion.num_frames
    local = default_robot().body_positions(
        np.zeros((n, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), joints, G1_BODIES
    )
    written = remap_joints(joints, motion.joint_names, joint_columns(dof))
    data = {
        "fps": int(motion.fps) if float(motion.fps).is_integer() else float(motion.fps),
        "root_pos": np.asarray(motion.root_pos, dtype=np.float64).copy(),
        "root_rot": rotations.wxyz_to_xyzw(np.asarray(motion.root_quat, dtype=np.float64)),
        "dof_pos": written,
        "local_body_pos": local.astype(np.float32),
        "link_body_list": list(G1_BODIES),
        "contact_mask": np.asarray(motion.contact_mask, dtype=np.float64).copy(),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(data, f, protocol=4)
    return path
