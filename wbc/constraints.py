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


# row i: the 3x3 cross-product matrix [e_i]_x, flattened, so that [r]_x = (r @ _SKEW_BASIS)
_SKEW_BASIS = np.array(
    [
        [0, 0, 0, 0, 0, -1, 0, 1, 0],
        [0, 0, 1, 0, 0, 0, -1, 0, 0],
        [0, -1, 0, 1, 0, 0, 0, 0, 0],
    ],
    dtype=float,
)


def contact_jacobian(dyn: DynamicsState, frame_id: int, corners_local: np.ndarray) -> np.ndarray:
    """Stacked linear Jacobians (3 K, nv) of the sole corners, world axes:
    ``J_c = J_v - [r]_x J_w`` with ``r`` the corner's world offset from the frame origin."""
    jac6 = dyn.frame_jacobian(frame_id)
    offsets = corners_local @ dyn.frame_rotation(frame_id).T  # (K, 3)
    skews = (offsets @ _SKEW_BASIS).reshape(-1, 3, 3)
    return (jac6[None, :3] - skews @ jac6[3:]).reshape(-1, jac6.shape[1])


def friction_pyramid(mu: float) -> np.ndarray:
    """Rows (4, 3) of ``C f <= 0`` for one corner force."""
    return np.array([[1.0, 0.0, -mu], [-1.0, 0.0, -mu], [0.0, 1.0, -mu], [0.0, -1.0, -mu]])


def joint_acceleration_bounds(
    q: np.ndarray,
    dq: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    vmax: np.ndarray,
    dt: float,
    horizon: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Accelerations that keep the joints inside their position and velocity limits.

    Velocity: ``|dq + qdd dt| <= vmax`` over the control step ``dt``. Position: ``qdd`` held
    for ``horizon`` (default ``dt``) keeps ``q + dq T + qdd T^2 / 2`` inside the limits.

    Both choices are about a joint on its mechanical stop. MuJoCo's limits are soft: a
    loaded joint sits a few mrad past its range, held by the stop's reaction, which the QP
    does not model. A position bound on that side would demand an acceleration back
    inside (5 mrad over one 20 ms step: 25 rad/s^2), which with rigid feet and friction
    cones makes a wide stance with the ankle rolls on their stops infeasible. So past a
    limit only the velocity bound applies on that side, and approaching one, the joint
    brakes over ``horizon`` rather than within a step. Where the bounds still cross, they
    meet at their midpoint.
    """
    horizon = dt if horizon is None else horizon
    v_ub, v_lb = (vmax - dq) / dt, (-vmax - dq) / dt
    p_ub = 2.0 * (upper - q - dq * horizon) / horizon**2
    p_lb = 2.0 * (lower - q - dq * horizon) / horizon**2
    ub = np.where(q > upper, v_ub, np.minimum(p_ub, v_ub))
    lb = np.where(q < lower, v_lb, np.maximum(p_lb, v_lb))
    bad = lb > ub
    mid = 0.5 * (lb + ub)
    return np.where(bad, mid, lb), np.where(bad, mid, ub)
