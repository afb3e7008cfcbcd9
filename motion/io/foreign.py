"""What the readers of other tools' robot-motion files share: a validated RobotMotion whose
contact mask is the file's own or, where the layout stores none (GMR, BeyondMimic),
derived by the paper's Eq. 2 on the ankles."""

from __future__ import annotations

from typing import Any

import numpy as np

from motion.format import MotionValidationError, RobotMotion
from robot.config import load_robot_config


def derived_contact_mask(motion: RobotMotion) -> np.ndarray:
    """The paper's Eq. 2 on the ankle-roll links of ``motion`` (the feet PBHC's masks use)."""
    from motion.contact import pbhc_contact_mask
    from robot.model import default_robot

    robot = default_robot()
    feet = robot.config.feet_bodies
    pos = robot.body_positions(motion.root_pos, motion.root_quat, motion.dof_pos, feet)
    return pbhc_contact_mask(pos)


def motion_with_contacts(
    src: str,
    fps: float,
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    dof_pos: np.ndarray,
    contact: Any,
    name: str,
    meta: dict,
) -> RobotMotion:
    """The validated motion; ``contact`` is the file's (T, 2) mask (checked) or None
    (derived once the frames validate: Eq. 2 needs valid quaternions)."""
    n = len(root_pos)
    if contact is not None:
        if not isinstance(contact, np.ndarray) or contact.shape != (n, 2) or contact.dtype.kind not in "fiub":
            shape = getattr(contact, "shape", type(contact).__name__)
            raise MotionValidationError(
                f"{src}: field 'contact_mask' must be a numeric (T, 2) array, T = {n}, got {shape}"
            )
        contact = contact.astype(np.float64)
    motion = RobotMotion(
        fps=float(fps),
        root_pos=np.ascontiguousarray(root_pos),
        root_quat=root_quat,
        dof_pos=np.ascontiguousarray(dof_pos),
        contact_mask=np.zeros((n, 2)) if contact is None else contact,
        joint_names=load_robot_config().joint_names,
        name=name,
        meta=meta,
    )
    motion.validate(src)
    if contact is None:
        motion.contact_mask = derived_contact_mask(motion)
        meta["contact_mask"] = "derived (Eq. 2)"
    return motion
