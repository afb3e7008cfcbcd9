"""The QP's ZMP-preview CoM plan (``wbc.com_mpc``): the pendulum it predicts with, capturable
ends, and the supports it plans in."""

import numpy as np
import pytest

from motion.io import load_motion
from robot import support
from sim.rollout import rollout
from sim.world import World
from wbc.controller import QPController


def test_zmp_preview_matrices_are_the_exact_pendulum():
    """The plan's prediction ``c_k = Pc x0 + Gc p`` (and the velocity rows) is the linear
    inverted pendulum stepped interval by interval with its exact solution under a
    constant ZMP: x' = cosh / sinh of w dt about the ZMP."""
    from wbc.com_mpc import ZmpPreview

    rng = np.random.default_rng(3)
    planner = ZmpPreview(20, 0.05)
    for height in (0.55, 0.7):
        omega = np.sqrt(9.81 / height)
        planner._matrices(omega)
        x0, zmp = rng.normal(size=2) * 0.1, rng.normal(size=20) * 0.05
        ch, sh = np.cosh(omega * 0.05), np.sinh(omega * 0.05)
        c, v = x0
        for k in range(20):
            c, v = zmp[k] + (c - zmp[k]) * ch + v * sh / omega, (c - zmp[k]) * omega * sh + v * ch
            assert planner._Pc[k] @ x0 + planner._Gc[k] @ zmp == pytest.approx(c, abs=1e-12)
            assert planner._Pv[k] @ x0 + planner._Gv[k] @ zmp == pytest.approx(v, abs=1e-12)
        assert np.allclose(np.triu(planner._Gc, 1), 0.0)  # a ZMP acts only on later states


def _square_support(half: float = 0.1):
    return support.halfplanes(
        support.convex_hull(half * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float))
    )


def test_zmp_preview_stops_a_capturable_com_inside_the_foot():
    """Linear inverted pendulum (h = 0.7 m) over a 0.2 m square foot, re-planned every
    20 ms and integrated at 2 ms: a CoM moving at 0.3 m/s (capture point 80 mm out, inside
    the foot) comes to rest at the reference with the ZMP inside the foot throughout; at
    0.5 m/s (capture point 134 mm out, past the edge) no ZMP in the foot can stop it."""
    from wbc.com_mpc import ZmpPreview

    omega = np.sqrt(9.81 / 0.7)
    planner, foot = ZmpPreview(20, 0.05), _square_support()

    def simulate(speed: float) -> tuple[np.ndarray, float]:
        c, v, worst = np.zeros(2), np.array([speed, 0.0]), -np.inf
        for _ in range(100):
            zmp = planner.plan(c, v, omega, np.zeros((20, 2)), [foot] * 20)
            worst = max(worst, float((foot[0] @ zmp[0] - foot[1]).max()))
            for _ in range(10):
                acc = omega**2 * (c - zmp[0])
                c, v = c + 0.002 * v, v + 0.002 * acc
        return c + v / omega, worst

    capture, outside = simulate(0.3)
    assert np.linalg.norm(capture) < 1e-3 and outside < 1e-4
    # at 0.5 m/s the support constraints are infeasible; being soft, the plan still exists
    # and puts the ZMP past the edge, towards the capture point
    _, outside = simulate(0.5)
    assert 0.01 < outside < 0.05


def test_zmp_preview_ends_capturable_when_the_reference_is_out_of_reach():
    """A reference CoM 0.3 m outside the foot: the plan moves the ZMP to the edge towards
    it, and its capture point at the end of the horizon is inside the foot (the terminal
    constraint), not at the reference."""
    from wbc.com_mpc import ZmpPreview

    omega = np.sqrt(9.81 / 0.7)
    planner, foot = ZmpPreview(20, 0.05), _square_support()
    zmp = planner.plan(np.zeros(2), np.zeros(2), omega, np.tile([0.3, 0.0], (20, 1)), [foot] * 20)
    com = planner.com_path(np.zeros(2), np.zeros(2), zmp)
    assert zmp[0, 0] == pytest.approx(-0.1, abs=1e-4)  # pushes towards +x from the far edge
    assert 0.02 < com[-1, 0] < 0.1 and (foot[0] @ zmp.T <= foot[1][:, None] + 1e-4).all()


def test_zmp_plan_drives_the_com_through_the_single_leg_kick():
    """The default QP's CoM comes from the ZMP-preview plan: through the built-in front
    kick (two feet, one, two) every plan solves, no CoM target is projected instead, and
    the kick is tracked to a few millimetres."""
    from motion.metrics import tracking_metrics

    qp = QPController()
    assert qp.config.plan.com_mpc
    traj = rollout(qp, load_motion("front_kick"), seed=0, init_dof_noise=0.02)
    assert not traj.fell and traj.elr == 1.0
    assert tracking_metrics(traj.achieved, traj.reference).as_dict()["E_mpbpe_mm"] < 10.0
    assert qp.stats["mpc_failures"] == 0 and qp.stats["com_projected_steps"] == 0


def test_zmp_plan_supports_hold_only_corners_on_the_floor(standing, monkeypatch):
    """A rolled stance foot (left ankle pitched 0.3 rad, heel or toe off the floor): the
    plan's current support is built from the corners the QP can load, those within
    ``touchdown_height`` of the floor. (With all four corners, the plan asked for a ZMP
    beyond the real support, and Hooks_punch lost 11 of 20 seeds.)"""
    world = World()
    dof = standing.dof_pos[0].copy()
    qp = QPController()
    dof[qp.robot.joint_names.index("left_ankle_pitch_joint")] += 0.3
    state = world.reset(standing.root_pos[0], standing.root_quat[0], dof, np.zeros(3), np.zeros(3))
    qp.reset(standing, state)
    plans = []
    plan = qp.balance.planner.mpc.plan
    monkeypatch.setattr(qp.balance.planner.mpc, "plan", lambda *args: plans.append(args[4]) or plan(*args))
    qp.act(state, 0.0)
    normals, offsets = plans[0][0]  # the support of the first interval
    dyn = qp.last_dyn
    heights = qp.feet.corner_heights(dyn, 0)
    corners = qp.feet.corner_positions(dyn, 0)[:, :2]
    lifted, on_floor = (
        heights >= qp.config.contacts.touchdown_height,
        heights < qp.config.contacts.touchdown_height,
    )
    assert lifted.any() and on_floor.any()
    # signed distance of each corner to the support's edges (> 0: outside)
    outside = ((normals @ corners.T - offsets[:, None]) / np.linalg.norm(normals, axis=1)[:, None]).max(
        axis=0
    )
    assert outside[lifted].max() > 0.03  # with all four corners: at most the 1 cm shrink
