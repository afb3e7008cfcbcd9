"""The whole-body QP from physics: statics, dynamics agreement with MuJoCo, constraints,
push recovery, and tracking the built-in motions."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from benchmarks.track import track
from motion.io import load_motion
from robot import support
from sim.command import Command
from sim.rollout import rollout
from sim.world import Push, World, WorldConfig
from wbc.config import qp_config
from wbc.controller import QPController


def hold(motion, frames: int):
    """A motion that holds its first frame for ``frames`` frames."""
    first = motion.slice(0, 1)
    return replace(
        first,
        root_pos=np.repeat(first.root_pos, frames, 0),
        root_quat=np.repeat(first.root_quat, frames, 0),
        dof_pos=np.repeat(first.dof_pos, frames, 0),
        contact_mask=np.repeat(first.contact_mask, frames, 0),
    )


@pytest.fixture(scope="module")
def standing():
    return hold(load_motion("slow_squat"), 60)


def test_standing_contact_forces_carry_the_weight(standing):
    world, qp = World(), QPController()
    traj = rollout(qp, standing, world=world)
    assert not traj.fell
    weight = qp.robot.mass * 9.81
    assert qp.last_forces[:, :, 2].sum() == pytest.approx(weight, rel=0.01)
    np.testing.assert_allclose(qp.last_forces[:, :, :2].sum(axis=(0, 1)), 0.0, atol=0.01 * weight)
    # and the simulator's floor agrees with the QP
    assert traj.foot_force[-1].sum() == pytest.approx(weight, rel=0.01)


def _mujoco_joint_acc(world: World, tau: np.ndarray) -> np.ndarray:
    world.apply(Command.torque(tau))
    mujoco.mj_forward(world.model, world.data)
    return world.data.qacc[world.dof_idx].copy()


def test_qp_accelerations_match_mujoco_in_stance(standing):
    """Same state, QP torque applied alone: MuJoCo's joint accelerations equal the QP's.
    Tolerance 1e-3 rad/s^2: the QP is solved to 1e-5, and at rest MuJoCo's soft contact
    delivers the QP's rigid-contact forces (measured error ~2e-6)."""
    world, qp = World(), QPController()
    rollout(qp, standing, world=world)
    state = world.state()
    qp.act(state, (standing.num_frames - 1) * qp.dt)
    acc = _mujoco_joint_acc(world, qp.last_tau)
    np.testing.assert_allclose(acc, qp.last_qdd[qp.robot.idx_v], atol=1e-3)


def test_qp_accelerations_match_mujoco_in_flight(standing):
    """No contact, moving state: the QP's inverse dynamics (Pinocchio, armature included)
    and MuJoCo's forward dynamics are two computations of one law (measured ~4e-7)."""
    world = World()
    airborne = replace(
        standing, root_pos=standing.root_pos + [0, 0, 1.0], contact_mask=0 * standing.contact_mask
    )
    ref = airborne.resample(world.control_hz)
    state = world.reset(
        ref.root_pos[0],
        ref.root_quat[0],
        ref.dof_pos[0] + 0.1,
        [0.1, 0.2, 0.3],
        [0.3, -0.2, 0.5],
        np.full(23, 0.5),
    )
    qp = QPController()
    qp.reset(ref, state)
    qp.act(state, 0.0)
    assert world.data.ncon == 0
    np.testing.assert_allclose(_mujoco_joint_acc(world, qp.last_tau), qp.last_qdd[qp.robot.idx_v], atol=1e-3)


def test_friction_and_torque_constraints_hold_every_step():
    qp = QPController()
    steps = []
    original = qp.act

    def act(state, t):
        command = original(state, t)
        steps.append((qp.last_forces.copy(), qp.last_tau_unclipped.copy(), command.tau.copy()))
        return command

    qp.act = act
    traj = rollout(qp, load_motion("front_kick"))
    assert not traj.fell and qp.stats["fallback_pd"] == 0
    mu, tol = qp.config.contacts.mu, 1e-3
    for forces, tau, sent in steps:
        fz = forces[..., 2]
        assert (fz >= -tol).all()
        assert (np.abs(forces[..., 0]) <= mu * fz + tol).all()
        assert (np.abs(forces[..., 1]) <= mu * fz + tol).all()
        assert (np.abs(tau) <= qp.effort + tol).all()
        assert np.isfinite(sent).all() and (np.abs(sent) <= qp.effort + 1e-9).all()


def test_recovers_a_40_newton_push(standing):
    long_stand = hold(standing, 150)  # 3 s
    push = Push(start=1.0, duration=0.2, force=(40.0, 0.0, 0.0))
    world = World(world_config=WorldConfig(pushes=[push]))
    traj = rollout(QPController(), long_stand, world=world)
    assert not traj.fell
    start = traj.achieved.root_pos[0]
    assert np.linalg.norm(traj.achieved.root_pos[-1, :2] - start[:2]) < 0.05
    moved = np.abs(traj.achieved.root_pos[:, 0] - start[0]).max()
    assert moved > 0.005  # the push was felt


@pytest.mark.parametrize("name", ["horse_stance_punch", "slow_squat", "front_kick"])
def test_qp_tracks_builtins_and_beats_pd(name):
    motion = load_motion(name)
    qp = track(motion, "qp", seeds=1, init_dof_noise=0.02)
    pd = track(motion, "pd", seeds=1, init_dof_noise=0.02)
    assert qp["mean"]["elr"] == 1.0
    assert qp["mean"]["E_mpbpe_mm"] < 10.0
    assert qp["mean"]["E_mpbpe_mm"] < pd["mean"]["E_mpbpe_mm"]


def test_other_backend_is_selectable(standing):
    traj = rollout(QPController(qp_config(backend="daqp")), standing.slice(0, 20))
    assert not traj.fell
    with pytest.raises(ValueError, match="not installed"):
        QPController(qp_config(backend="no_such_solver"))


def test_proxqp_solutions_do_not_depend_on_where_the_solver_lives():
    """The same QP sequence (100 steps of a front_kick rollout) solved by fresh ProxQP
    solver objects, each allocated after a differently sized array, gives the same bits
    every time. proxsuite's vectorised builds fail this in some processes and not in
    others (two distinct sequences out of twelve solvers in most of ours), and a rollout near its balance limit turns such bits into a
    different fall frame: ``robot.proxsuite_build`` loads the generic build instead."""
    import os

    from benchmarks.qp_floor import build_check
    from robot.proxsuite_build import DEFAULT_BUILD, ENV

    chosen = os.environ.get(ENV, DEFAULT_BUILD)
    if chosen != "generic":
        pytest.skip(f"${ENV}={chosen}: a build that is not meant to be reproducible")
    result = build_check("front_kick", 100, solvers=12)
    assert result["build"] == "generic"
    assert result["distinct_solutions"] == 1


def test_daqp_native_route_matches_qpsolvers_and_proxqp(standing):
    """daqp is called through its own API (faster than through qpsolvers): on a real
    controller QP, with equalities, two-sided rows and infinite bounds, it returns
    qpsolvers' daqp solution, ProxQP's accelerations and cost, meets every
    constraint, and reports an infeasible problem as a failure."""
    from wbc.qp import QPSolver

    world = World()
    state = world.reset(standing.root_pos[0], standing.root_quat[0], standing.dof_pos[0] + 0.03)
    qp = QPController()
    qp.reset(standing, state)
    qp.act(state, 0.0)
    problem = qp.qp.problem
    sizes = (qp.qp.n, qp.qp.n_eq, qp.qp.n_in)
    native = QPSolver(*sizes, "daqp").solve(problem)
    through_qpsolvers = QPSolver(*sizes, "daqp")._solve_qpsolvers(problem)
    proxqp = QPSolver(*sizes, "proxqp").solve(problem)
    assert native.ok and through_qpsolvers.ok and proxqp.ok
    np.testing.assert_allclose(native.x, through_qpsolvers.x, atol=1e-8)
    # the corner forces' split is nearly free (regularised by 1e-5 only): compare the
    # accelerations and the cost with ProxQP, the whole solution with qpsolvers' daqp
    np.testing.assert_allclose(native.x[: qp.qp.nv], proxqp.x[: qp.qp.nv], atol=1e-3)

    def cost(x):
        return 0.5 * x @ problem.H @ x + problem.g @ x

    assert cost(native.x) == pytest.approx(cost(proxqp.x), rel=1e-6, abs=1e-6)
    # standing, no torque row binds: tighten the torque rows to 80 % of the solution's
    # torques (rows ``C x`` = M qdd - Jc^T f, bounds shifted by nle) so that some must
    tight = replace(problem, l=problem.l.copy(), u=problem.u.copy())
    torque_rows = slice(qp.qp.n_friction, qp.qp.n_in)
    row_values = problem.C[torque_rows] @ native.x
    tight.u[torque_rows] = np.where(row_values > 1.0, 0.8 * row_values, tight.u[torque_rows])
    tight.l[torque_rows] = np.where(row_values < -1.0, 0.8 * row_values, tight.l[torque_rows])
    tight_native = QPSolver(*sizes, "daqp").solve(tight)
    tight_qpsolvers = QPSolver(*sizes, "daqp")._solve_qpsolvers(tight)
    assert tight_native.ok and tight_qpsolvers.ok
    np.testing.assert_allclose(tight_native.x, tight_qpsolvers.x, atol=1e-6)
    for p, x in ((problem, native.x), (tight, tight_native.x)):
        np.testing.assert_allclose(p.A @ x, p.b, atol=1e-6)
        rows = p.C @ x
        assert (rows <= p.u + 1e-6).all() and (rows >= p.l - 1e-6).all()
        assert (x <= p.ub + 1e-6).all() and (x >= p.lb - 1e-6).all()
    bound = np.where(row_values > 1.0, tight.u[torque_rows], tight.l[torque_rows])
    active = np.isclose(tight.C[torque_rows] @ tight_native.x, bound, atol=1e-6)
    assert active.sum() >= 3
    impossible = replace(problem, lb=problem.lb.copy())
    impossible.lb[qp.qp.nv + 2 :: 3] = (
        qp.config.contacts.max_normal_force + 1.0
    )  # above every force's upper bound
    failed = QPSolver(*sizes, "daqp").solve(impossible)
    assert not failed.ok and failed.x is None


def test_failed_qp_falls_back_to_a_safe_command(standing):
    """An impossible QP (no normal force allowed in stance): every step falls back, counts
    it, and still sends finite torques inside the limits."""
    qp = QPController(qp_config(max_normal_force=-1.0))
    world = World()
    ref = standing.resample(world.control_hz)
    state = world.reset(ref.root_pos[0], ref.root_quat[0], ref.dof_pos[0])
    qp.reset(ref, state)
    for k in range(3):
        command = qp.act(state, k * qp.dt)
        assert np.isfinite(command.q).all() and np.isfinite(command.tau).all()
        state = world.step(command)
    assert qp.stats["fallback_pd"] == 3 and qp.stats["qp_failures"] == 3


def test_proxqp_failure_is_solved_by_the_backup_solver(standing, monkeypatch):
    """ProxQP reports false primal infeasibility on some problems that daqp solves (seen on
    Hooks_punch). With every ProxQP solve failing, the controller's command is daqp's
    solution (the same command a daqp controller sends), counted as a backup solve, with
    no relaxation and no PD hold."""
    from wbc.qp import QPResult

    world = World()
    state = world.reset(standing.root_pos[0], standing.root_quat[0], standing.dof_pos[0] + 0.03)
    qp, reference = QPController(), QPController(qp_config(backend="daqp"))
    qp.reset(standing, state)
    reference.reset(standing, state)
    monkeypatch.setattr(qp.solver, "solve", lambda problem: QPResult(None, False, "forced failure"))
    command, expected = qp.act(state, 0.0), reference.act(state, 0.0)
    assert qp.stats["backup_solves"] == 1 and qp.stats["qp_failures"] == 0
    assert qp.stats["fallback_pd"] == 0 and qp.stats["fallback_relaxed"] == 0
    np.testing.assert_allclose(command.tau, expected.tau, atol=1e-6)
    assert np.abs(command.tau).max() > 1.0  # a real torque command, not a zero


def test_joint_limit_bounds_are_dropped_before_friction_and_torque(standing, monkeypatch):
    """Joint-limit acceleration bounds no motion can meet (every joint at +1000 rad/s^2)
    make the QP infeasible for ProxQP and daqp alike. The first relaxation drops only
    those bounds: the command still respects the friction pyramids and the torque limits."""
    monkeypatch.setattr(
        "wbc.qp.cons.joint_acceleration_bounds",
        lambda q, *args, **kwargs: (np.full(len(q), 1e3), np.full(len(q), 1e3)),
    )
    world = World()
    state = world.reset(standing.root_pos[0], standing.root_quat[0], standing.dof_pos[0])
    qp = QPController()
    qp.reset(standing, state)
    command = qp.act(state, 0.0)
    assert qp.stats["qp_failures"] == 1 and qp.stats["fallback_no_joint_limits"] == 1
    assert qp.stats["fallback_relaxed"] == 0 and qp.stats["fallback_pd"] == 0
    forces = qp.last_forces.reshape(-1, 3)
    tangential = np.abs(forces[:, :2]).max(axis=1)
    assert (tangential <= qp.config.contacts.mu * forces[:, 2] + 1e-3).all()
    assert forces[:, 2].sum() == pytest.approx(qp.robot.mass * 9.81, rel=0.05)
    assert np.isfinite(command.tau).all()
    assert (np.abs(qp.last_tau_unclipped) <= qp.effort + 1e-3).all()


def test_support_polygon_projection():
    square = support.convex_hull(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float))
    assert len(square) == 4
    np.testing.assert_allclose(support.project(np.array([0.5, 0.5]), square), [0.5, 0.5])
    np.testing.assert_allclose(support.project(np.array([2.0, 0.5]), square), [1.0, 0.5])
    assert support.signed_distance(np.array([0.5, 0.5]), square) == pytest.approx(-0.5)
    assert support.signed_distance(np.array([1.5, 0.5]), square) == pytest.approx(0.5)


def test_convex_hull_agrees_with_qhull():
    """The monotone-chain hull has Qhull's vertex set, counter-clockwise, on random point
    sets including duplicates and collinear runs (rounded coordinates)."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(1)
    for trial in range(300):
        points = rng.normal(size=(int(rng.integers(3, 17)), 2))
        if trial % 3 == 0:
            points = np.round(points, 1)
        ours = support.convex_hull(points)
        assert {tuple(p) for p in ours} == {tuple(p) for p in points[ConvexHull(points).vertices]}
        x, y = ours[:, 0], ours[:, 1]
        assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0  # counter-clockwise
    np.testing.assert_allclose(support.convex_hull(np.array([[0, 0], [1, 1], [2, 2.0]])), [[0, 0], [2, 2]])


def test_project_many_agrees_with_project():
    """The batched projection returns, point by point, what ``project`` returns: the
    point itself inside, the nearest boundary point outside (also for a segment)."""
    rng = np.random.default_rng(3)
    for hull in (support.convex_hull(rng.normal(size=(8, 2))), np.array([[0.0, 0.0], [1.0, 0.5]])):
        points = 2.0 * rng.normal(size=(200, 2))
        expected = np.array([support.project(p, hull) for p in points])
        np.testing.assert_allclose(support.project_many(points, hull), expected, atol=1e-12)


def test_shrink_past_the_centroid_keeps_a_valid_polygon():
    """Vertices nearer the centroid than the margin collapse onto it. Two neighbours doing so
    made a zero-length edge, whose NaN normal made ``signed_distance`` call inside points
    outside; now repeats are dropped."""
    pentagon = np.array([[-0.1, 0.0], [-0.002, -0.003], [0.002, -0.003], [0.1, 0.0], [0.0, 0.02]])
    shrunk = support.shrink(pentagon, 0.01)
    assert len(shrunk) == 4
    assert (np.linalg.norm(np.roll(shrunk, -1, axis=0) - shrunk, axis=1) > 1e-9).all()
    with np.errstate(all="raise"):
        assert support.signed_distance(np.array([0.0, 0.005]), shrunk) < 0.0
    tiny = np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01], [0.0, 0.01]])
    np.testing.assert_allclose(support.shrink(tiny, 0.05), [[0.005, 0.005]])


def test_scalar_support_geometry_is_the_array_formula_bit_for_bit():
    """The support helpers work on a handful of vertices in scalar Python for speed; they
    must give the same bits as the array formulas they replace (centroid = sum / n,
    distances sqrt(dx^2 + dy^2), offsets n . v), or the QP's rollouts would drift from
    the recorded probe figures."""
    rng = np.random.default_rng(7)
    for _ in range(500):
        points = rng.normal(size=(int(rng.integers(3, 13)), 2)) * rng.choice([0.01, 0.1, 1.0])
        hull = support.convex_hull(points)
        for margin in (0.0, 0.01, 0.06, 0.5):
            centre = hull.mean(axis=0)
            d = hull - centre
            dist = np.linalg.norm(d, axis=1, keepdims=True)
            shrunk = centre + d * np.clip((dist - margin) / np.maximum(dist, 1e-12), 0.0, 1.0)
            distinct = np.linalg.norm(shrunk - np.roll(shrunk, 1, axis=0), axis=1) > 1e-12
            expected = shrunk[distinct] if distinct.any() else shrunk[:1]
            np.testing.assert_array_equal(support.shrink(hull, margin), expected)
        if len(hull) >= 3:
            edges = np.roll(hull, -1, axis=0) - hull
            normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
            got_normals, got_offsets = support.halfplanes(hull)
            np.testing.assert_array_equal(got_normals, normals)
            np.testing.assert_array_equal(got_offsets, np.einsum("ij,ij->i", normals, hull))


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


def test_joint_limit_bounds_brake_over_their_horizon():
    """Held for the horizon, the bound acceleration ends exactly on the limit; a joint resting
    past its stop is only held to its velocity limit, not pulled back inside."""
    from wbc.constraints import joint_acceleration_bounds

    lower, upper, vmax = np.array([-0.26]), np.array([0.26]), np.array([30.0])
    q, dq, dt, horizon = np.array([0.2]), np.array([0.5]), 0.02, 0.1
    _, ub = joint_acceleration_bounds(q, dq, lower, upper, vmax, dt, horizon=horizon)
    assert q + dq * horizon + ub * horizon**2 / 2 == pytest.approx(upper)
    past = upper + 0.005
    lb, ub = joint_acceleration_bounds(past, np.zeros(1), lower, upper, vmax, dt, horizon=horizon)
    assert ub == pytest.approx(vmax / dt)  # the upper stop holds it: only the velocity limit
    assert lb == pytest.approx(2.0 * (lower - past) / horizon**2)  # the lower limit still counts


def _one_step_pullback_bounds(q, dq, lower, upper, vmax, dt, horizon=None):
    """The bounds before: position limits over one control step, also past a stop."""
    ub = np.minimum(2.0 * (upper - q - dq * dt) / dt**2, (vmax - dq) / dt)
    lb = np.maximum(2.0 * (lower - q - dq * dt) / dt**2, (-vmax - dq) / dt)
    mid = 0.5 * (lb + ub)
    return np.where(lb > ub, mid, lb), np.where(lb > ub, mid, ub)


def test_wide_stance_on_the_ankle_roll_stops_stays_up(shared_data, monkeypatch):
    """Horse-stance_pose between its two steps (50 Hz frames 100-190): the deep, wide stance
    holds both reference ankle rolls 14 mrad inside their limits, and the robot's loaded
    ankle roll presses past its stop (MuJoCo's limits are soft). With position bounds that
    pull such a joint back inside within one control step the QP (without the ZMP-preview
    CoM plan, which rides that out) turns infeasible and the robot falls within a second;
    with today's bounds it stands throughout, with the plan or without."""
    motion = load_motion(shared_data / "pbhc_motions" / "Horse-stance_pose.pkl").resample(50).slice(100, 190)
    assert rollout(QPController(), motion).elr == 1.0
    without_plan = qp_config(com_mpc=False)
    traj = rollout(QPController(without_plan), motion)
    assert traj.elr == 1.0
    robot = QPController().robot
    rolls = [robot.joint_names.index(f"{side}_ankle_roll_joint") for side in ("left", "right")]
    cfg = robot.config

    def margin(dof):
        return np.minimum(dof[:, rolls] - cfg.dof_lower[rolls], cfg.dof_upper[rolls] - dof[:, rolls])

    assert (margin(motion.dof_pos).min(axis=0) < 0.015).all()
    assert margin(traj.achieved.dof_pos).min() < 0.0
    monkeypatch.setattr("wbc.qp.cons.joint_acceleration_bounds", _one_step_pullback_bounds)
    before = rollout(QPController(without_plan), motion)
    assert before.fell and before.elr < 0.5 and before.stats["qp_failures"] > 0


def test_relative_position_task_derivatives_match_finite_differences():
    """The hand task's ``J_r v`` is the time derivative of ``r = R_a^T (p_f - p_a)`` and
    ``J_r qdd + drift`` its second derivative, along a random motion of the floating base
    and every joint (central differences, h = 1e-5; agreement ~1e-9)."""
    import pinocchio as pin

    from wbc.dynamics import DynamicsState
    from wbc.tasks import RelativePositionTask

    qp = QPController()
    robot, model = qp.robot, qp.robot.model
    hand, pelvis = robot.frame_id(robot.config.hand_bodies[0]), qp.tasks.pelvis
    task = RelativePositionTask(hand, pelvis, "hand")
    rng = np.random.default_rng(0)
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    q[:3] = [0.1, -0.2, 0.7]
    q[3:7] = pin.Quaternion(pin.SE3.Random().rotation).normalized().coeffs()
    v, a = rng.normal(size=model.nv), rng.normal(size=model.nv)

    def terms(q_, v_):
        return task.terms(DynamicsState(robot, frames=(hand, pelvis)).compute(q_, v_))

    h = 1e-5
    r, r_dot, jac, drift = terms(q, v)
    ahead = terms(pin.integrate(model, q, v * h + a * h * h / 2), v + a * h)
    behind = terms(pin.integrate(model, q, -v * h + a * h * h / 2), v - a * h)
    np.testing.assert_allclose(jac @ v, r_dot, atol=1e-12)
    np.testing.assert_allclose((ahead[0] - behind[0]) / (2 * h), r_dot, atol=1e-7)
    np.testing.assert_allclose((ahead[1] - behind[1]) / (2 * h), jac @ a + drift, atol=1e-6)
    assert np.linalg.norm(drift) > 0.1  # the drift term is exercised, not zero


def test_hand_task_holds_the_hands_without_arm_posture():
    """With the arm joints' posture weight ~0, the hands follow horse_stance_punch's only
    through the hand tasks (relative to the pelvis): mean error under 6 mm with them,
    over 10 mm without."""
    motion = load_motion("horse_stance_punch").slice(0, 150)
    errors = {}
    for weight in (1e-9, 5.0):
        qp = QPController(qp_config(hand_weight=weight))
        arms = [i for i, n in enumerate(qp.robot.config.joint_names) if "shoulder" in n or "elbow" in n]
        qp.tasks.posture.joint_weights[arms] = 1e-4
        task, error = qp.tasks.hand_tasks[0], []
        original = qp.act

        def act(state, t, qp=qp, task=task, error=error, original=original):
            command = original(state, t)
            error.append(np.linalg.norm(task.target.pos - task.terms(qp.last_dyn)[0]))
            return command

        qp.act = act
        traj = rollout(qp, motion)
        assert not traj.fell
        errors[weight] = float(np.mean(error))
    assert errors[5.0] < 0.006 < 0.01 < errors[1e-9]


def test_liftoff_waits_for_the_capture_point(standing):
    """The lift-off check asks whether the capture point c + c'/w is over the staying foot:
    a CoM over the foot but moving off it at 0.5 m/s is not balanced there, and a CoM
    just outside but arriving is. The CoM-only check (the old rule) says the opposite."""
    world = World()
    state = world.reset(
        standing.root_pos[0], standing.root_quat[0], standing.dof_pos[0], np.zeros(3), np.zeros(3)
    )
    from wbc.dynamics import state_to_pinocchio

    for capture in (True, False):
        qp = QPController(qp_config(liftoff_capture_point=capture))
        dyn = qp.dyn.compute(*state_to_pinocchio(qp.robot, state))
        margin = qp.config.balance.support_margin
        polygon = qp.feet.support(dyn, [0], margin)
        centre = polygon.mean(axis=0)
        dyn.com = np.array([*centre, dyn.com[2]])
        dyn.com_vel = np.array([0.0, 0.5, 0.0])  # +y: off the left foot's outer edge
        assert qp.feet.over_support(dyn, [0], margin, capture) is not capture
        outside = support.project(centre + [0.0, -1.0], polygon) + [0.0, -0.01]
        dyn.com = np.array([*outside, dyn.com[2]])
        dyn.com_vel = np.array([0.0, 0.1, 0.0])  # coming in from the inner side (xi 2.7 cm on)
        assert qp.feet.over_support(dyn, [0], margin, capture) is capture


def test_stance_leg_hold_frees_the_com_and_finishes_horse_stance(shared_data, standing):
    """``stance_leg_hold``: a standing leg's posture target is its measured angles (the
    task only damps it), the swing legs and the upper body keep the reference. With the CoM
    weight x5 through steps (the projection-path QP, which the option was made for), the
    robot takes Horse-stance_pose's first step and finishes the clip on 3 of 3 seeds."""
    qp = QPController(qp_config(stance_leg_hold=True, com_mpc=False))
    names = qp.robot.config.joint_names
    for side, chain in zip(("left", "right"), qp.feet.leg_joints, strict=True):
        assert [names[j] for j in chain] == [
            f"{side}_{part}_joint"
            for part in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")
        ]
    world = World()
    state = world.reset(
        standing.root_pos[0], standing.root_quat[0], standing.dof_pos[0] + 0.05, np.zeros(3), np.zeros(3)
    )
    qp.reset(standing, state)
    qp.act(state, 0.0)
    legs = np.concatenate(qp.feet.leg_joints)
    target = qp.tasks.posture.target
    np.testing.assert_allclose(target.pos[legs], state.dof_pos[legs])
    assert not target.vel[legs].any() and not target.acc[legs].any()
    arms = [i for i, n in enumerate(names) if "shoulder" in n or "elbow" in n]
    np.testing.assert_allclose(target.pos[arms], standing.dof_pos[0, arms])

    motion = load_motion(shared_data / "pbhc_motions" / "Horse-stance_pose.pkl")
    config = qp_config(stance_leg_hold=True, stepping_com_scale=5.0, com_mpc=False)
    finished = [
        rollout(QPController(config), motion, seed=seed, init_dof_noise=0.02).elr for seed in range(3)
    ]
    assert finished == [1.0, 1.0, 1.0]


def test_com_centring_moves_the_target_between_the_robots_soles(standing):
    """``com_centring``: with the robot's soles where the reference's are, the CoM target is
    the reference CoM; with a reference foot slid 0.2 m away (past ``centring_error_high``)
    it is the middle of the robot's soles, at rest, with the CoM weight x10; halfway
    between the two error thresholds it is halfway."""
    world = World()
    state = world.reset(
        standing.root_pos[0], standing.root_quat[0], standing.dof_pos[0], np.zeros(3), np.zeros(3)
    )
    config = qp_config(com_centring=True, com_mpc=False)  # the blend as the projection path uses it
    qp = QPController(config)
    qp.reset(standing, state)
    qp.act(state, 0.0)
    dyn = qp.last_dyn
    soles = [
        (dyn.frame_position(f) + dyn.frame_rotation(f) @ qp.feet.corners[i].mean(axis=0))[:2]
        for i, f in enumerate(qp.feet.frames)
    ]
    qp.ref.com[0, :2] += (0.03, 0.02)  # a reference CoM away from the middle of the soles ...
    qp.ref.com_vel[0, :2] = (0.1, -0.1)  # ... and moving
    middle, reference = np.mean(soles, axis=0), qp.ref.com[0].copy()
    np.testing.assert_allclose(qp.balance.ref_soles[0], soles, atol=1e-6)  # the robot stands on them
    standing_left = qp.balance.ref_soles[0, 0].copy()
    for slide, blend in ((0.0, 0.0), (0.2, 1.0), (0.105, 0.5)):
        qp.balance.ref_soles[0, 0] = standing_left + (0.0, slide)  # the reference's left sole slid
        levels = qp.schedule.levels(state, 0, dyn)
        qp.tasks.update(0, levels, dyn, qp.balance, qp.schedule.stance, qp.schedule.stepping)
        target = qp.tasks.com.target
        np.testing.assert_allclose(target.pos[:2], (1 - blend) * reference[:2] + blend * middle, atol=2e-3)
        np.testing.assert_allclose(target.vel[:2], (1 - blend) * np.array([0.1, -0.1]))
        assert target.pos[2] == reference[2]
        assert qp.tasks.com.weight == pytest.approx(config.tasks.com_weight * (1 + 9 * blend))


def test_com_centring_finishes_hooks_punch(shared_data):
    """Hooks_punch's reference slides its feet from 0.25 to 0.63 m apart; the robot's stay
    where they stand, and the reference CoM, tracked in the world, sits over one of them:
    the robot rocks onto one foot and falls about halfway through. With the CoM target
    centred between the robot's soles (``com_centring``) it finishes the clip: over 3
    seeds every centred run finishes, and the runs without centring reach 0.6 of the clip
    on average at most (20 seeds: 20 of 20 against 0 of 20, docs/qp.md)."""
    motion = load_motion(shared_data / "pbhc_motions" / "Hooks_punch.pkl")

    def elr(centring: bool, seed: int) -> float:
        return rollout(
            QPController(qp_config(com_centring=centring)), motion, seed=seed, init_dof_noise=0.02
        ).elr

    assert [elr(True, seed) for seed in range(3)] == [1.0, 1.0, 1.0]
    assert np.mean([elr(False, seed) for seed in range(3)]) < 0.6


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


def test_anchoring_keeps_the_reference_balance_about_the_robot_feet(standing):
    """The standing reference moved 8 cm forward of where the robot stands: tracked as it
    is, the CoM leans 5 cm towards it in 1.2 s (the reference CoM is in front of the
    robot's feet); anchored (``anchor_time``), the reference is taken about the robot's
    feet (anchor -8 cm) and the CoM stays put."""
    shifted = replace(standing, root_pos=standing.root_pos + [0.08, 0.0, 0.0])
    moved, anchors = [], []
    for anchor_time in (0.0, 0.1):
        world = World()
        state = world.reset(standing.root_pos[0], standing.root_quat[0], standing.dof_pos[0])
        qp = QPController(qp_config(anchor_time=anchor_time))
        qp.reset(shifted, state)
        state = world.step(qp.act(state, 0.0))
        start = qp.last_dyn.com[:2].copy()
        for k in range(1, 60):
            state = world.step(qp.act(state, k * world.control_dt))
        assert not world.has_fallen(state)
        moved.append(qp.last_dyn.com[:2] - start)
        anchors.append(qp.balance.anchor.copy())
    assert moved[0][0] > 0.03
    assert np.linalg.norm(moved[1]) < 0.005
    np.testing.assert_allclose(anchors[1], [-0.08, 0.0], atol=0.002)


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


def test_refined_horse_stance_is_replayed_closer_by_pd(shared_data):
    """``kungfubot motion refine``: the QP finishes Horse-stance_pose, and what the robot
    did (within the joint limits, its measured contacts as the mask) is a reference PD
    replay tracks closer than the original, globally and in contact."""
    from wbc.refine import refine

    motion = load_motion(shared_data / "pbhc_motions" / "Horse-stance_pose.pkl")
    refined, report = refine(motion)
    assert not report["fell"] and refined.num_frames == report["reference_frames"]
    cfg = QPController().robot.config
    assert (refined.dof_pos >= cfg.dof_lower).all() and (refined.dof_pos <= cfg.dof_upper).all()
    assert set(np.unique(refined.contact_mask)) <= {0.0, 1.0}
    original = track(motion.resample(50), "pd", seeds=1, init_dof_noise=0.02)["mean"]
    replayed = track(refined, "pd", seeds=1, init_dof_noise=0.02)["mean"]
    assert replayed["E_g_mpbpe_mm"] < original["E_g_mpbpe_mm"]
    assert replayed["E_mpbpe_mm"] < original["E_mpbpe_mm"]
    assert replayed["E_contact"] < 0.5 * original["E_contact"]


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


def test_an_infeasible_reference_step_is_not_taken(shared_data):
    """Horse-stance_pose's second step (frames 190-212) has the reference's own ZMP up to
    0.65 m outside the standing foot; its first step (70-100) peaks at 0.19 m and is over
    5 cm out on 20 % of its frames only. Only the second is skipped: the robot's right foot
    carries load through it (it swings when the step is taken), and the robot finishes
    the clip on 3 of 3 seeds. None is skipped on the built-in kick."""
    motion = load_motion(shared_data / "pbhc_motions" / "Horse-stance_pose.pkl")
    skipped = QPController()
    trajs = [rollout(skipped, motion, seed=seed, init_dof_noise=0.02) for seed in range(3)]
    assert skipped.schedule.skipped_swings == [(1, 190, 212)]
    assert skipped.schedule.stance[190:212, 1].all() and not skipped.schedule.stance[75:95, 1].any()
    trusted = QPController()  # the same clip marked as `motion optimize` marks its output
    feasible = replace(motion.resample(50.0), meta={**motion.meta, "dynamically_feasible": True})
    trusted.reset(feasible, World().reset(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0]))
    assert trusted.schedule.skipped_swings == [] and not trusted.schedule.stance[195:205, 1].any()
    assert [traj.elr for traj in trajs] == [1.0, 1.0, 1.0]
    weight = skipped.robot.mass * 9.81
    assert (trajs[0].foot_force[192:210, 1] > 0.1 * weight).all()  # held down, loaded
    every_step = qp_config(skip_swing_zmp=0.0, skip_swing_share=0.0)
    taken = rollout(QPController(every_step), motion.slice(0, 215), seed=0, init_dof_noise=0.02)
    assert (taken.foot_force[195:205, 1] < 1.0).any()  # the swing is taken: the foot leaves the floor
    kick, front_kick = QPController(), load_motion("front_kick")
    kick.reset(
        front_kick, World().reset(front_kick.root_pos[0], front_kick.root_quat[0], front_kick.dof_pos[0])
    )
    assert (
        kick.schedule.stance[:, 1] < 0.5
    ).any() and kick.schedule.skipped_swings == []  # its kick is feasible


def test_swings_skipped_by_peak_and_by_share_of_frames_outside():
    """``infeasible_swings`` on a schedule with four right-foot swings over a standing left
    foot and one swing of both feet: a 0.3 m spike (peak rule), 8 cm outside on 40 % of
    the frames (share rule), 8 cm on 20 % and 4 cm throughout (neither), and the
    two-feet flight (never: no foot stands)."""
    from motion.feasibility import infeasible_swings

    schedule = np.ones((120, 2))
    outside = np.full(120, np.nan)  # no stance on some frames: nan
    swings = {"spike": (10, 20), "often": (30, 40), "rare": (50, 60), "low": (70, 80)}
    for start, end in swings.values():
        schedule[start:end, 1] = 0.0
        outside[start:end] = -0.02
    outside[15] = 0.3
    outside[30:34] = 0.08
    outside[50:52] = 0.08
    outside[70:80] = 0.04
    schedule[95:100] = 0.0
    outside[95:100] = 0.5  # the peak rule would fire, were it not for the missing stance
    found = infeasible_swings(schedule, outside, peak=0.2, share=0.25, share_zmp=0.05)
    assert found == [(1, 10, 20), (1, 30, 40)]
    assert infeasible_swings(schedule, outside, peak=0.2, share=0.0) == [(1, 10, 20)]
    assert infeasible_swings(schedule, outside, peak=0.0, share=0.25) == [(1, 30, 40)]
    assert infeasible_swings(schedule, outside, peak=0.2, share=0.25, share_zmp=0.03)[-1] == (1, 70, 80)


def test_charleston_kicks_that_cannot_be_performed_are_not_taken(shared_data):
    """Most of Charleston_dance's kicks have the reference's ZMP over 5 cm outside the
    standing foot on a quarter of their frames or more. Kept down, the robot gets from
    0.39-0.46 of the clip to 0.67-0.68 (20 seeds), at the price of not kicking: on 2
    seeds, the mean ELR rises by more than 0.15."""
    motion = load_motion(shared_data / "pbhc_motions" / "Charleston_dance.pkl")
    qp = QPController()
    kept_down = [rollout(qp, motion, seed=seed, init_dof_noise=0.02).elr for seed in range(2)]
    assert len(qp.schedule.skipped_swings) > 10
    taken = [
        rollout(QPController(qp_config(skip_swing_share=0.0)), motion, seed=seed, init_dof_noise=0.02).elr
        for seed in range(2)
    ]
    assert np.mean(kept_down) > np.mean(taken) + 0.15


def test_clean_schedule_holds_a_mask_flicker_and_a_false_flight_down():
    """slow_squat stands on both feet throughout; its mask is given a 3-frame gap on the
    left foot (a flicker) and a 5-frame gap on both (a "flight" its CoM does not fall
    through). The plain schedule (before swing skipping) takes both;
    ``schedule__clean_schedule`` keeps the feet down there and nowhere else changes."""
    motion = load_motion("slow_squat").resample(50.0)
    mask = motion.contact_mask.copy()
    mask[40:43, 0] = 0.0
    mask[80:85] = 0.0
    motion = replace(motion, contact_mask=mask)
    state = World().reset(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0])
    plain, cleaned = QPController(), QPController(qp_config(schedule__clean_schedule=True))
    plain.reset(motion, state)
    cleaned.reset(motion, state)
    before, after = plain.schedule.reference_stance, cleaned.schedule.reference_stance
    assert not before[40:43, 0].any() and not before[80:85].any()
    assert after[40:43, 0].all() and after[80:85].all()
    elsewhere = np.r_[0:40, 43:80, 85 : motion.num_frames]
    np.testing.assert_array_equal(after[elsewhere], before[elsewhere])
