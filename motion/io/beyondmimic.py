"""BeyondMimic's motion ``.npz`` (HybridRobotics/whole_body_tracking, mujocolab/mjlab).

Layout followed: ``scripts/csv_to_npz.py`` of mjlab (stored version c013358) and of
whole_body_tracking (627cb2d), which ``np.savez`` these arrays (no pickle):

* ``fps``: shape (1,) (int in whole_body_tracking, float in mjlab);
* ``joint_pos``, ``joint_vel`` (T, 29) float32, in the simulator's joint order;
* ``body_pos_w``, ``body_lin_vel_w``, ``body_ang_vel_w`` (T, B, 3) and ``body_quat_w``
  (T, B, 4, **wxyz**) float32, world frame, in the simulator's body order (B = 30 for
  the G1, the pelvis first).

The two simulators order joints and bodies differently: mjlab by its MJCF, depth first
(left leg, right leg, waist, left arm, right arm: ``ORDERS['mjlab']``), Isaac Lab
breadth first (``ORDERS['isaac']``, as third-party converters list it; upstream does not
write it down). The file does not say which; :func:`read_beyondmimic` takes
``joint_names`` / ``body_names`` keys when present (our writer adds them), else
``order=``, else picks the order whose forward kinematics reproduce the file's body
positions (wrist links left out: our G1 holds its wrists at 0), and refuses the file when
neither does. The root is body 0 (the pelvis), as mjlab's tracking command resets it.
BeyondMimic stores no foot contacts: they are derived with the paper's Eq. 2 unless the
file carries our extension key ``contact_mask``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from motion.format import MotionValidationError, RobotMotion, read_npz, remap_joints, renormalised_quat
from motion.io.csv import G1_29DOF_JOINT_NAMES
from motion.io.foreign import motion_with_contacts
from motion.io.gmr import G1_BODIES
from robot import rotations
from robot.config import load_robot_config

__all__ = ["ORDERS", "is_beyondmimic", "read_beyondmimic", "write_beyondmimic"]

_ISAAC_JOINTS = (
    "left_hip_pitch_joint", "right_hip_pitch_joint", "waist_yaw_joint",
    "left_hip_roll_joint", "right_hip_roll_joint", "waist_roll_joint",
    "left_hip_yaw_joint", "right_hip_yaw_joint", "waist_pitch_joint",
    "left_knee_joint", "right_knee_joint",
    "left_shoulder_pitch_joint", "right_shoulder_pitch_joint",
    "left_ankle_pitch_joint", "right_ankle_pitch_joint",
    "left_shoulder_roll_joint", "right_shoulder_roll_joint",
    "left_ankle_roll_joint", "right_ankle_roll_joint",
    "left_shoulder_yaw_joint", "right_shoulder_yaw_joint",
    "left_elbow_joint", "right_elbow_joint",
    "left_wrist_roll_joint", "right_wrist_roll_joint",
    "left_wrist_pitch_joint", "right_wrist_pitch_joint",
    "left_wrist_yaw_joint", "right_wrist_yaw_joint",
)  # fmt: skip
_ISAAC_BODIES = (
    "pelvis", "left_hip_pitch_link", "right_hip_pitch_link", "waist_yaw_link",
    "left_hip_roll_link", "right_hip_roll_link", "waist_roll_link",
    "left_hip_yaw_link", "right_hip_yaw_link", "torso_link",
    "left_knee_link", "right_knee_link", "left_shoulder_pitch_link", "right_shoulder_pitch_link",
    "left_ankle_pitch_link", "right_ankle_pitch_link", "left_shoulder_roll_link", "right_shoulder_roll_link",
    "left_ankle_roll_link", "right_ankle_roll_link", "left_shoulder_yaw_link", "right_shoulder_yaw_link",
    "left_elbow_link", "right_elbow_link", "left_wrist_roll_link", "right_wrist_roll_link",
    "left_wrist_pitch_link", "right_wrist_pitch_link", "left_wrist_yaw_link", "right_wrist_yaw_link",
)  # fmt: skip

# order name -> (joint names, body names)
ORDERS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "mjlab": (G1_29DOF_JOINT_NAMES, G1_BODIES),
    "isaac": (_ISAAC_JOINTS, _ISAAC_BODIES),
}
FK_TOLERANCE_M = 0.02  # mean body-position error under which an order counts as the file's
_REQUIRED = ("fps", "joint_pos", "body_pos_w", "body_quat_w")


def is_beyondmimic(arrays: dict[str, np.ndarray]) -> bool:
    """Whether an npz's arrays are meant as BeyondMimic's layout (any of its arrays)."""
    return any(k in arrays for k in ("joint_pos", "body_pos_w", "body_quat_w"))


def write_beyondmimic(motion: RobotMotion, path: str | Path, order: str = "mjlab") -> Path:
    """``motion`` as a BeyondMimic motion npz in ``order`` (``mjlab`` or ``isaac``), the
    wrists at 0; float32 as BeyondMimic writes it. Extension keys (BeyondMimic's loaders
    ignore them): ``joint_names``, ``body_names``, ``contact_mask``."""
    from robot.model import default_robot

    if order not in ORDERS:
        raise ValueError(f"order must be one of {sorted(ORDERS)}, got {order!r}")
    path = Path(path)
    motion.validate(str(path))
    joints, bodies = ORDERS[order]
    joint_pos = remap_joints(motion.dof_pos, motion.joint_names, joints)
    joint_vel = remap_joints(motion.dof_vel, motion.joint_names, joints, velocities=True)
    pos, rot = default_robot().body_poses(motion.root_pos, motion.root_quat, motion.dof_pos, bodies)
    quat = rotations.from_matrix(rot)
    lin = np.gradient(pos, motion.dt, axis=0) if motion.num_frames > 1 else np.zeros_like(pos)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:  # np.savez would append .npz to another suffix
        np.savez(
            f,
            fps=np.array([motion.fps]),
            joint_pos=joint_pos.astype(np.float32),
            joint_vel=joint_vel.astype(np.float32),
            body_pos_w=pos.astype(np.float32),
            body_quat_w=quat.astype(np.float32),
            body_lin_vel_w=lin.astype(np.float32),
            body_ang_vel_w=np.stack(
                [rotations.angular_velocity(quat[:, b], motion.dt) for b in range(len(bodies))], axis=1
            ).astype(np.float32),
            joint_names=np.array(joints, dtype=str),
            body_names=np.array(bodies, dtype=str),
            contact_mask=np.asarray(motion.contact_mask, dtype=np.float64),
        )
    return path


def _fk_error(
    root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray, body_pos: np.ndarray, order: str
) -> float:
    """Mean distance [m] between the file's bodies and our FK of its joints read in
    ``order`` (a few frames; wrist links left out)."""
    from robot.model import default_robot

    joints, bodies = ORDERS[order]
    ours = load_robot_config().joint_names
    dof = joint_pos[:, [joints.index(n) for n in ours]]
    keep = [i for i, b in enumerate(bodies) if "wrist" not in b]
    fk = default_robot().body_positions(root_pos, root_quat, dof, tuple(bodies[i] for i in keep))
    return float(np.linalg.norm(fk - body_pos[:, keep], axis=-1).mean())


def read_beyondmimic(
    path: str | Path, arrays: dict[str, np.ndarray] | None = None, order: str | None = None
) -> RobotMotion:
    """A BeyondMimic motion npz as a validated RobotMotion (the order rules in the module
    doc). ``arrays``: the file's arrays when already read. Errors name the file and the
    field (frame errors the frame)."""
    path = Path(path)
    arrays = read_npz(path, "BeyondMimic motion") if arrays is None else arrays
    src = f"{path} (BeyondMimic npz)"

    def fail(name: str, message: str):
        raise MotionValidationError(f"{src}: field '{name}' {message}")

    for name in _REQUIRED:
        if name not in arrays:
            fail(name, f"is missing (fields present: {sorted(arrays)})")
    fps = arrays["fps"]
    if fps.size != 1 or fps.dtype.kind not in "fiu":
        fail("fps", f"must be one number, got shape {fps.shape} of {fps.dtype}")
    fps = float(fps.reshape(()))
    if not math.isfinite(fps) or fps <= 0:
        fail("fps", f"must be positive and finite, got {fps}")
    shapes = {"joint_pos": (2, 29), "body_pos_w": (3, 3), "body_quat_w": (3, 4)}
    for name, (ndim, last) in shapes.items():
        value = arrays[name]
        if value.dtype.kind not in "fiu" or value.ndim != ndim or value.shape[-1] != last:
            want = "(T, 29)" if ndim == 2 else f"(T, B, {last})"
            fail(name, f"must be a numeric array of shape {want}, got {value.shape} of {value.dtype}")
    joint_pos = arrays["joint_pos"].astype(np.float64)
    body_pos = arrays["body_pos_w"].astype(np.float64)
    body_quat = arrays["body_quat_w"].astype(np.float64)
    n, num_bodies = len(joint_pos), body_pos.shape[1]
    if n == 0:
        fail("joint_pos", "has no frames")
    if num_bodies == 0:
        fail("body_pos_w", "has no bodies (the pelvis is body 0)")
    for name, value in (("body_pos_w", body_pos), ("body_quat_w", body_quat)):
        if value.shape[:2] != (n, num_bodies):
            fail(
                name,
                f"has shape {value.shape[:2]} (frames, bodies); joint_pos has {n} frames, body_pos_w {num_bodies} bodies",
            )
    for name, value in (("joint_pos", joint_pos), ("body_pos_w", body_pos), ("body_quat_w", body_quat)):
        bad = ~np.isfinite(value).reshape(n, -1).all(axis=1)
        if bad.any():
            fail(name, f"is not finite at frame {int(np.argmax(bad))}")
    root_pos = np.ascontiguousarray(body_pos[:, 0])
    root_quat = body_quat[:, 0]
    root_quat = renormalised_quat(root_quat)
    meta: dict[str, Any] = {"source_format": "beyondmimic"}
    joints = _named_order(arrays, fail)
    if joints is None:
        if order is not None and order not in ORDERS:
            raise ValueError(f"order must be one of {sorted(ORDERS)}, got {order!r}")
        candidates = [order] if order else list(ORDERS)
        frames = np.unique(np.linspace(0, n - 1, min(n, 20)).astype(int))
        errors = {}
        for name in candidates:
            if num_bodies != len(ORDERS[name][1]):
                continue
            errors[name] = _fk_error(
                root_pos[frames], _unit(root_quat[frames]), joint_pos[frames], body_pos[frames], name
            )
        if not errors and order is None:
            raise MotionValidationError(
                f"{src}: {num_bodies} bodies and no 'joint_names': the joint order cannot be "
                f"told from the bodies (the G1 files have 30); pass order= one of {sorted(ORDERS)}"
            )
        best = min(errors, key=errors.get) if errors else order
        if errors and errors[best] > FK_TOLERANCE_M:
            found = ", ".join(f"{k} {1000 * v:.0f} mm" for k, v in errors.items())
            raise MotionValidationError(
                f"{src}: the body positions match no known joint order (mean FK error {found}; "
                f"tolerance {1000 * FK_TOLERANCE_M:.0f} mm): not a G1 motion, or another model"
            )
        joints = ORDERS[best][0]
        meta["beyondmimic_order"] = best
        if errors:
            meta["fk_error_mm"] = round(1000 * errors[best], 3)
    dof = remap_joints(joint_pos, joints, source=src)
    return motion_with_contacts(
        src, fps, root_pos, root_quat, dof, arrays.get("contact_mask"), path.stem, meta
    )


def _unit(quat: np.ndarray) -> np.ndarray:
    return quat / np.linalg.norm(quat, axis=-1, keepdims=True)


def _named_order(arrays: dict[str, np.ndarray], fail) -> tuple[str, ...] | None:
    """The joint order a ``joint_names`` key states (checked: 29 names covering ours)."""
    if "joint_names" not in arrays:
        return None
    names = tuple(str(n) for n in np.atleast_1d(arrays["joint_names"]))
    missing = sorted(set(load_robot_config().joint_names) - set(names))
    if len(names) != 29 or missing:
        fail("joint_names", f"must list the 29 G1 joints; got {len(names)} names, missing {missing}")
    return names
