"""Retargeted-motion CSV files (LAFAN1_Retargeting_Dataset G1, BeyondMimic).

Layout: no header, one row per frame, comma-separated::

    root_x, root_y, root_z, qx, qy, qz, qw, joint_1, ..., joint_K

with the root quaternion **xyzw** and K = 29 (the G1's full URDF order: left leg 6, right
leg 6, waist 3, left arm shoulder pitch/roll/yaw, elbow, wrist roll/pitch/yaw, right arm
likewise) or K = 23 (the wrist-locked G1's order, ``assets/g1.toml``). Rows are mapped to
the active robot's joints (``motion.format.remap_joints``): on the 23-DoF G1 the wrists
of a 29-column row are dropped, on the 29-DoF G1 a 23-column row's wrists sit at 0.

The files carry neither a frame rate (pass ``fps``; these datasets are 30 fps) nor foot
contacts: ``read_csv`` sets ``contact_mask`` to zeros unless the caller supplies one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from motion.format import MotionValidationError, RobotMotion, remap_joints, renormalised_quat
from motion.io.pbhc import pbhc_joint_names
from robot import rotations
from robot.config import load_robot_config

__all__ = ["G1_29DOF_JOINT_NAMES", "ROOT_COLUMNS", "joint_columns", "read_csv", "write_csv"]

ROOT_COLUMNS = ("root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw")

G1_29DOF_JOINT_NAMES = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint",
    "left_knee_joint", "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint",
    "right_knee_joint", "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint", "left_wrist_pitch_joint", "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint", "right_wrist_pitch_joint", "right_wrist_yaw_joint",
)  # fmt: skip


def joint_columns(num_dof: int) -> tuple[str, ...]:
    """The joints of a 29- or 23-column file (the G1's full order, or without its wrists)."""
    if num_dof == 29:
        return G1_29DOF_JOINT_NAMES
    if num_dof == 23:
        return pbhc_joint_names()
    raise ValueError(f"a G1 file has 23 or 29 joint columns, not {num_dof}")


def _column_names(num_dof: int) -> tuple[str, ...]:
    return ROOT_COLUMNS + joint_columns(num_dof)


def read_csv(
    path: str | Path,
    fps: float = 30.0,
    *,
    contact_mask: np.ndarray | None = None,
    name: str | None = None,
) -> RobotMotion:
    """Read a retargeted-motion CSV (see the module docstring) into a validated RobotMotion.

    ``fps``: the file's frame rate (not stored in the file). ``contact_mask``: optional
    (T, 2) foot contacts; zeros when omitted (``meta['contact_mask'] = 'none'``). Blank
    lines are skipped. The root quaternion is renormalised when its norm is within
    ``QUAT_NORM_TOL`` of 1. Errors name the file, the row (1-based line), the frame and
    the column.
    """
    path = Path(path)
    cfg = load_robot_config()
    valid_widths = {len(ROOT_COLUMNS) + 23: 23, len(ROOT_COLUMNS) + 29: 29}
    rows: list[list[float]] = []
    width = None
    num_dof = None
    columns: tuple[str, ...] = ()
    try:
        text_lines = Path(path).read_bytes().decode("utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise MotionValidationError(
            f"{path}: not a text CSV file (byte {exc.start} is not UTF-8: a binary file?)"
        ) from None
    for line_no, line in enumerate(text_lines, start=1):
        text = line.strip()
        if not text:
            continue
        frame = len(rows)
        cells = text.split(",")
        if width is None:
            if len(cells) not in valid_widths:
                raise MotionValidationError(
                    f"{path}: row {line_no} (frame {frame}) has {len(cells)} columns; expected "
                    f"{len(ROOT_COLUMNS) + 23} (root xyz, quat xyzw, 23 joints) or "
                    f"{len(ROOT_COLUMNS) + 29} (root xyz, quat xyzw, 29 G1 joints)"
                )
            width = len(cells)
            num_dof = valid_widths[width]
            columns = _column_names(num_dof)
        elif len(cells) != width:
            raise MotionValidationError(
                f"{path}: row {line_no} (frame {frame}) has {len(cells)} columns, earlier rows have {width}"
            )
        values = []
        for col, cell in enumerate(cells):
            try:
                values.append(float(cell))
            except ValueError:
                hint = " (this layout has no header row)" if frame == 0 else ""
                raise MotionValidationError(
                    f"{path}: row {line_no} (frame {frame}), column {col + 1} ({columns[col]}): "
                    f"non-numeric value {cell.strip()!r}{hint}"
                ) from None
        rows.append(values)
    if not rows:
        raise MotionValidationError(f"{path}: no frames (the file is empty)")
    data = np.array(rows, dtype=np.float64)
    root_pos = data[:, 0:3]
    quat = rotations.xyzw_to_wxyz(data[:, 3:7])
    quat = renormalised_quat(quat)
    dof = data[:, 7:]
    meta: dict = {"source_format": "csv", "csv_dof": num_dof}
    dof = remap_joints(dof, joint_columns(num_dof), source=str(path))
    if contact_mask is None:
        contact = np.zeros((len(data), 2))
        meta["contact_mask"] = "none"
    else:
        contact = np.asarray(contact_mask, dtype=np.float64)
    motion = RobotMotion(
        fps=float(fps),
        root_pos=np.ascontiguousarray(root_pos),
        root_quat=quat,
        dof_pos=np.ascontiguousarray(dof),
        contact_mask=contact,
        joint_names=cfg.joint_names,
        name=name or path.stem,
        meta=meta,
    )
    return motion.validate(str(path))


def write_csv(motion: RobotMotion, path: str | Path, dof: int = 23) -> Path:
    """Write ``motion`` in the CSV layout; ``dof=29`` writes the G1 URDF order, wrists 0.

    Values are written with ``repr`` (shortest string that round-trips a float64), so
    ``read_csv(write_csv(m))`` reproduces the arrays exactly (up to quaternion
    renormalisation, a few ulp). fps and the contact mask are not stored.
    """
    if dof not in (23, 29):
        raise ValueError(f"dof must be 23 or 29, got {dof}")
    path = Path(path)
    motion.validate(str(path))
    joints = remap_joints(motion.dof_pos, motion.joint_names, joint_columns(dof))
    data = np.concatenate(
        [
            np.asarray(motion.root_pos, dtype=np.float64),
            rotations.wxyz_to_xyzw(np.asarray(motion.root_quat, dtype=np.float64)),
            joints,
        ],
        axis=1,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "".join(",".join(map(repr, row)) + "\n" for row in data.tolist())
    path.write_text(text, encoding="utf-8")
    return path
