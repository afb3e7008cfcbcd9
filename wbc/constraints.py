"""Constraints of the whole-body QP over ``x = [qdd (nv), f (feet x 4 corners x 3)]``.

Each function fills rows of ``A x = b`` or ``l <= C x <= u`` (TSID's
acceleration-force formulation); forces are world-frame forces at the sole corners, so a
friction pyramid per corner keeps the centre of pressure inside the foot.

* floating-base dynamics: ``M[:6] qdd - Jc[:, :6]^T f = -h[:6]``
* rigid contact: ``J_foot qdd = -Jdot v - Kd v_foot`` for feet in contact
* friction pyramid: ``|f_x|, |f_y| <= mu f_z`` per corner; ``0 <= f_z <= c f_max``
  (``c`` ramps the bound at touch-down and lift-off; ``f = 0`` for a swing foot)
* torque limits: ``-tau_max <= M[j] qdd + h[j] - Jc[:, j]^T f <= tau_max``
* joint position and velocity limits turned into acceleration bounds.
"""

from __future__ import annotations

import numpy as np

from wbc.dynamics import DynamicsState

CORNERS_PER_FOOT = 4


def contact_jacobian(dyn: DynamicsState, frame_id: int, corners_local: np.ndarray) -> np.ndarray:
    """Stacked linear Jacobians (3 K, nv) of the sole corners, world axes:
    ``J_c = J_v - [r]_x J_w`` with ``r`` the corner's world offset from the frame origin."""
    jac6 = dyn.frame_jacobian(frame_id)
    offsets = corners_local @ dyn.frame_pose(frame_id).rotation.T  # (K, 3)
    skews = np.zeros((len(offsets), 3, 3))
    skews[:, 0, 1], skews[:, 0, 2] = -offsets[:, 2], offsets[:, 1]
    skews[:, 1, 0], skews[:, 1, 2] = offsets[:, 2], -offsets[:, 0]
    skews[:, 2, 0], skews[:, 2, 1] = -offsets[:, 1], offsets[:, 0]
    return (jac6[None, :3] - skews @ jac6[3:]).reshape(-1, jac6.shape[1])


def friction_pyramid(mu: float) -> np.ndarray:
    """Rows (4, 3) of ``C f <= 0`` for one corner force."""
    return np.array([[1.0, 0.0, -mu], [-1.0, 0.0, -mu], [0.0, 1.0, -mu], [0.0, -1.0, -mu]])


def joint_acceleration_bounds(
    q: np.ndarray, dq: np.ndarray, lower: np.ndarray, upper: np.ndarray, vmax: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Accelerations that keep the next step inside position and velocity limits.

    Position: ``q + dq dt + qdd dt^2 / 2`` within limits; velocity: ``|dq + qdd dt| <= vmax``.
    Where the state already sits past a limit the bounds still leave a feasible interval
    (the one that brakes towards the limit).
    """
    ub = np.minimum(2.0 * (upper - q - dq * dt) / dt**2, (vmax - dq) / dt)
    lb = np.maximum(2.0 * (lower - q - dq * dt) / dt**2, (-vmax - dq) / dt)
    bad = lb > ub
    mid = 0.5 * (lb + ub)
    return np.where(bad, mid, lb), np.where(bad, mid, ub)
