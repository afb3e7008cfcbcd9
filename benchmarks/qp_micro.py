"""``python -m benchmarks.qp_micro``: the small costs behind the QP step's layout, each
against the alternative it replaced, timed in one run (ratios are what to compare; the
absolute figures move with the machine's load).

* the support polygon's hull of 8 sole corners: monotone chain against Qhull;
* a polygon's vertex successors (``robot.support``, some 15 times a step with the ZMP
  plan): slice concatenation against ``np.roll``;
* mirroring the 29 x 29 mass matrix Pinocchio fills in its upper triangle: index copy
  against ``np.triu``;
* one Pinocchio frame accessor through the bindings (why ``DynamicsState`` reads each
  frame's terms once per step).
"""

from __future__ import annotations

import timeit

import numpy as np


def _us(fn, number: int) -> float:
    return 1e6 * min(timeit.repeat(fn, number=number, repeat=5)) / number


def main() -> int:
    import pinocchio as pin
    from scipy.spatial import ConvexHull

    from robot import support
    from robot.model import default_robot

    points = np.random.default_rng(0).normal(size=(8, 2))
    chain = _us(lambda: support.convex_hull(points), 5000)
    qhull = _us(lambda: points[ConvexHull(points).vertices], 5000)
    print(
        f"hull of 8 points     monotone chain {chain:6.1f} us   Qhull   {qhull:6.1f} us   ratio {qhull / chain:4.1f}"
    )

    hull = support.convex_hull(points)
    rolled = _us(lambda: np.roll(hull, -1, axis=0), 20000)
    sliced = _us(lambda: support._next(hull), 20000)
    print(
        f"vertex successors    concatenate    {sliced:6.1f} us   np.roll {rolled:6.1f} us   ratio {rolled / sliced:4.1f}"
    )

    robot = default_robot()
    model, data = robot.model, robot.model.createData()
    nv = model.nv
    q = pin.neutral(model)
    pin.computeAllTerms(model, data, q, np.zeros(nv))
    upper_filled = np.array(data.M)
    lower = np.tril_indices(nv, -1)
    lo, up = np.ravel_multi_index(lower, (nv, nv)), np.ravel_multi_index((lower[1], lower[0]), (nv, nv))
    out = np.zeros((nv, nv))

    def index_copy():
        np.copyto(out, upper_filled)
        flat = out.reshape(-1)
        flat[lo] = flat[up]

    copy = _us(index_copy, 20000)
    triu = _us(lambda: np.triu(upper_filled) + np.triu(upper_filled, 1).T, 20000)
    print(
        f"mirror {nv}x{nv} M       index copy     {copy:6.1f} us   np.triu {triu:6.1f} us   ratio {triu / copy:4.1f}"
    )

    pin.updateFramePlacements(model, data)
    foot = robot.frame_id(robot.config.feet_bodies[0])
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    jac = _us(lambda: pin.getFrameJacobian(model, data, foot, lwa), 20000)
    vel = _us(lambda: pin.getFrameVelocity(model, data, foot, lwa), 20000)
    print(f"Pinocchio accessor   getFrameJacobian {jac:4.1f} us   getFrameVelocity {vel:4.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
