"""The whole-body QP from physics: statics, dynamics agreement with MuJoCo, constraints,
push recovery, tracking the built-in motions, its solvers and its fallback chain."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from benchmarks.track import track
from motion.io import load_motion
from sim.command import Command
from sim.rollout import rollout
from sim.world import Push, World, WorldConfig
from tests.helpers import hold
from wbc.config import qp_config
from wbc.controller import QPController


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


def _planned_wrench(robot, motion, left_share: float) -> tuple[np.ndarray, np.ndarray]:
    """A static contact wrench (T, 2, 6) for ``motion``'s first pose and its centres of
    pressure (2, 2): the weight split ``left_share`` : ``1 - left_share`` between the feet,
    both centres of pressure moved by the same offset so that the net one lies under the
    CoM (the body stays at rest)."""
    import pinocchio as pin

    from robot import support

    feet = robot.config.feet_bodies
    pos, rot = robot.body_poses(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0], feet)
    soles = support.sole_points(robot)
    centres = np.array(
        [support.world_corners(soles[b], pos[i], rot[i]).mean(axis=0) for i, b in enumerate(feet)]
    )
    q = robot.configuration(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0])
    com = pin.centerOfMass(robot.model, robot.model.createData(), q)
    shares = np.array([left_share, 1.0 - left_share])
    offset = com[:2] - shares @ centres[:, :2]
    weight = robot.mass * 9.81
    wrench = np.zeros((2, 6))
    cops = centres + [offset[0], offset[1], 0.0]
    for i in range(2):
        force = np.array([0.0, 0.0, shares[i] * weight])
        wrench[i] = np.concatenate([force, np.cross(cops[i] - pos[i], force)])
    return np.repeat(wrench[None], motion.num_frames, axis=0), cops[:, :2]


def _foot_loads(qp) -> tuple[np.ndarray, np.ndarray]:
    """The QP's last normal force per foot and each foot's centre of pressure (x, y)."""
    fz = qp.last_forces[:, :, 2]
    corners = [qp.feet.corner_positions(qp.last_dyn, i)[:, :2] for i in range(len(qp.feet))]
    cops = np.array([fz[i] @ corners[i] / fz[i].sum() for i in range(len(qp.feet))])
    return fz.sum(axis=1), cops


def test_a_planned_contact_wrench_sets_how_the_feet_share_the_weight(standing):
    """Double support leaves the split of the weight between the feet to the QP; a motion
    that carries its planned wrench (``motion optimize``) decides it: 60 % on the left foot
    with both centres of pressure where the plan puts them. Without the wrench cost the
    same stand splits the weight otherwise (checked, so the test can fail)."""
    robot = QPController().robot
    wrench, planned_cops = _planned_wrench(robot, standing, 0.6)
    planned = replace(standing, contact_wrench=wrench)
    weight = robot.mass * 9.81
    qp = QPController(qp_config(wrench_weight=1000.0))
    assert not rollout(qp, planned).fell
    loads, cops = _foot_loads(qp)
    assert loads[0] / weight == pytest.approx(0.6, abs=0.02)
    assert loads.sum() == pytest.approx(weight, rel=0.01)
    np.testing.assert_allclose(cops, planned_cops, atol=0.005)
    free = QPController()
    rollout(free, planned)
    assert abs(_foot_loads(free)[0][0] / weight - 0.6) > 0.04
