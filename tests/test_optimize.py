"""Trajectory optimisation (``motion.optimize``): the result obeys MuJoCo's dynamics with the
optimised contact forces, and it repairs what is wrong with a reference and nothing else.

Short clips (0.4 s at 50 Hz, one window) keep each solve to seconds.
"""

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from motion.feasibility import check_feasibility
from motion.io import load_motion
from motion.optimize import OptimizeConfig, optimize
from robot import support
from robot.model import default_robot
from sim.inverse import inverse_dynamics

CONFIG = OptimizeConfig(window=0.4, overlap=0.1)
# casadi's SX expansion (the default) pays ~15 s of setup per window length; on these 20-frame
# windows that is more than it saves, so only the first test takes it
UNEXPANDED = replace(CONFIG, expand=False)


@pytest.fixture(scope="module")
def squat():
    return load_motion("slow_squat").resample(50).slice(0, 20)


@pytest.fixture(scope="module")
def robot():
    return default_robot()


def _soles(robot, config):
    points = support.sole_points(robot, margin=config.sole_margin)
    return [points[b] for b in robot.config.feet_bodies]


def test_a_feasible_clip_comes_back_itself_and_obeys_mujocos_dynamics(squat, robot):
    """slow_squat is robot-authored and balanced: the optimum is within 1 mm of it, and
    MuJoCo's inverse dynamics of the result (mj_inverse, its own contacts off) with the
    optimised corner forces leaves the root's six rows at zero (1e-6 N, N m) and the joint
    torques inside the limits. The same forces scaled by 0.9 leave a tenth of the weight
    unbalanced: the check can fail."""
    out, forces, report = optimize(squat, CONFIG)
    assert report.feasible and all(w.success for w in report.windows)
    assert report.distance_mm_mean < 1.0
    assert out.meta["dynamically_feasible"] is True  # the QP then takes its steps as they are
    root, tau = inverse_dynamics(out, forces, _soles(robot, CONFIG))
    assert np.abs(root).max() < 1e-6
    assert (np.abs(tau) <= CONFIG.torque_margin * robot.config.effort_limit + 1e-6).all()
    assert np.abs(tau).max() > 1.0  # the legs carry the robot: real torques
    weight = robot.mass * 9.81
    short, _ = inverse_dynamics(out, 0.9 * forces, _soles(robot, CONFIG))
    assert np.abs(short[:, 2]).max() == pytest.approx(0.1 * weight, rel=0.05)
    assert (forces[..., 2] >= -1e-6).all()
    tangential = np.linalg.norm(forces[..., :2], axis=-1)
    assert (tangential <= CONFIG.mu * forces[..., 2] + 1e-6).all()  # inside the cone, not the pyramid
    # the wrench the motion carries for a controller: a slow squat is quasi-static, so the
    # feet's wrenches carried to the CoM are the weight and no moment
    inner = slice(1, -1)  # the frames whose forces act in the dynamics
    feet = robot.config.feet_bodies
    origins, _ = robot.body_poses(out.root_pos, out.root_quat, out.dof_pos, feet)
    data = robot.model.createData()
    com = np.array([
        pin.centerOfMass(robot.model, data, robot.configuration(*frame))
        for frame in zip(out.root_pos, out.root_quat, out.dof_pos, strict=True)
    ])  # fmt: skip
    wrench = out.contact_wrench
    net_force = wrench[:, :, :3].sum(axis=1)
    net_moment = (wrench[:, :, 3:] + np.cross(origins - com[:, None], wrench[:, :, :3])).sum(axis=1)
    np.testing.assert_allclose(
        net_force[inner], np.tile([0.0, 0.0, weight], (out.num_frames - 2, 1)), atol=0.01 * weight
    )
    assert np.abs(net_moment[inner]).max() < 1.0


def test_the_forces_written_balance_every_frame_across_the_windows(robot):
    """30 frames in two windows (0-19 and 15-29): the second window's first frame is not in
    its own dynamics, so its forces there are free; the forces written at that frame are the
    first window's, which balance it. MuJoCo's inverse dynamics with the written forces
    leaves every interior frame's root rows at zero, the window boundary included."""
    clip = load_motion("slow_squat").resample(50).slice(0, 30)
    out, forces, report = optimize(clip, UNEXPANDED)
    assert [(w.start, w.stop) for w in report.windows] == [(0, 20), (15, 30)]
    root, _ = inverse_dynamics(out, forces, _soles(robot, UNEXPANDED))
    assert np.abs(root).max() < 1e-6
    total = out.contact_wrench[:, :, 2].sum(axis=1)  # the clip's own ends take their neighbours'
    assert total[0] == total[1] and total[-1] == total[-2]


def test_a_floating_sliding_stance_comes_back_on_the_floor_and_still(squat, robot):
    """The squat lifted 3 cm and drifting 5 cm forward: the reference's feet hover and
    slide while its mask says they stand. The optimum puts every sole corner on the floor
    (within 1 mm) and keeps each standing foot where it landed (within 1 mm), and keeps the
    body near the reference (the drift is followed by the upper body, within 5 cm)."""
    drift = np.linspace(0.0, 0.05, squat.num_frames)
    lifted = replace(squat, root_pos=squat.root_pos + np.stack([drift, 0 * drift, 0 * drift + 0.03], axis=1))
    feet = robot.config.feet_bodies
    ref_pos = robot.body_positions(lifted.root_pos, lifted.root_quat, lifted.dof_pos, feet)
    assert np.ptp(ref_pos[:, 0, 0]) > 0.04  # the reference's standing foot slides
    out, _, report = optimize(lifted, UNEXPANDED)
    assert report.feasible
    pos, rot = robot.body_poses(out.root_pos, out.root_quat, out.dof_pos, feet)
    for i, corners in enumerate(_soles(robot, CONFIG)):
        heights = support.world_corners(corners, pos[:, i], rot[:, i])[..., 2]
        assert np.abs(heights).max() < 1e-3
        assert np.ptp(pos[:, i, :2], axis=0).max() < 1e-3
    assert report.distance_mm_mean < 50.0


def test_a_sway_whose_zmp_leaves_the_feet_comes_back_with_it_inside(squat, robot):
    """A 2.5 Hz, 3 cm side-to-side sway of the standing squat: its ZMP swings ~0.3 m outside
    the feet. The optimum's ZMP (from its own kinematics, ``check_feasibility``) stays
    inside the support (within 5 mm: the sole margin is 1 cm)."""
    t = np.arange(squat.num_frames) * squat.dt
    sway = 0.03 * np.sin(2 * np.pi * 2.5 * t)
    swaying = replace(squat, root_pos=squat.root_pos + np.stack([0 * t, sway, 0 * t], axis=1))
    before = check_feasibility(swaying, robot).zmp_outside_m
    assert np.nanmax(before[2:-2]) > 0.1
    out, _, report = optimize(swaying, UNEXPANDED)
    assert report.feasible
    after = check_feasibility(out, robot).zmp_outside_m
    assert np.nanmax(after[2:-2]) < 0.005


def test_a_swing_is_asked_to_clear_the_floor_by_a_half_sine_whatever_window_cuts_it():
    """``swing_clearance``: zero where a foot stands, a half sine over each swing peaking at
    its middle (a 9-frame swing: the peak at its 5th frame), both ends one frame short of
    the floor's zero; a window that cuts the swing asks the same heights of its frames as
    the whole clip does."""
    from motion.contact import swing_clearance
    from motion.optimize import window_clearance

    stance = np.ones((30, 2), bool)
    stance[10:19, 1] = False  # the right foot swings for 9 frames
    stance[25:27, 0] = False  # the left for 2
    lift = swing_clearance(stance, 0.05)
    assert (lift[stance] == 0).all() and (lift[~stance] > 0).all()
    assert lift[14, 1] == pytest.approx(0.05) and lift[10, 1] == pytest.approx(lift[18, 1])
    assert lift[10, 1] == pytest.approx(0.05 * np.sin(np.pi / 10))
    window = stance[5:15].copy()
    np.testing.assert_allclose(window_clearance(stance, window, 5, 0.05), lift[5:15])
    window[:, 1] = True  # the window holds that swing down: nothing asked of it there
    assert (window_clearance(stance, window, 5, 0.05)[:, 1] == 0).all()


def test_a_joint_the_reference_holds_at_its_stop_is_kept_off_it_by_the_joint_margin(squat, robot):
    """The squat with the left elbow 5 mrad inside its upper limit: with no margin the
    optimum follows the reference there (the joint cost); with ``joint_margin`` 0.1 rad it
    keeps the elbow 0.1 rad inside, and everything else where it was."""
    elbow = robot.config.joint_names.index("left_elbow_joint")
    upper = robot.config.dof_upper[elbow]
    dof = squat.dof_pos.copy()
    dof[:, elbow] = upper - 0.005
    at_stop = replace(squat, dof_pos=dof)
    free, _, _ = optimize(at_stop, UNEXPANDED)
    kept, _, report = optimize(at_stop, replace(UNEXPANDED, joint_margin=0.1))
    assert report.feasible
    assert free.dof_pos[:, elbow].max() > upper - 0.02
    assert kept.dof_pos[:, elbow].max() <= upper - 0.1 + 1e-6
    others = np.delete(np.arange(robot.config.num_dof), elbow)
    assert np.abs(kept.dof_pos[:, others] - free.dof_pos[:, others]).max() < 0.05


def test_a_plan_with_a_braking_horizon_approaches_a_stop_no_faster_than_the_qp_brakes(squat, robot):
    """The squat's left elbow swung to 5 mrad inside its upper limit within two frames and
    held there. Without a braking horizon the optimum follows it and turns round on the stop
    (``q + v T + a T^2 / 2`` past the limit for T = 0.1 s at some frame: the QP's own bound
    would have withheld that acceleration); with ``braking_horizon`` 0.1 it never is."""
    elbow = robot.config.joint_names.index("left_elbow_joint")
    upper = robot.config.dof_upper[elbow]
    dof = squat.dof_pos.copy()
    dof[:, elbow] = upper - 0.15
    dof[9:, elbow] = upper - 0.005
    dof[8, elbow] = upper - 0.08
    swung = replace(squat, dof_pos=dof)

    def reach(motion):
        q, T = motion.dof_pos[:, elbow], 0.1
        v = (q[2:] - q[:-2]) / (2 * motion.dt)
        a = (q[2:] - 2 * q[1:-1] + q[:-2]) / motion.dt**2
        return (q[1:-1] + v * T + a * T**2 / 2).max()

    free, _, _ = optimize(swung, UNEXPANDED)
    braked, _, report = optimize(swung, replace(UNEXPANDED, braking_horizon=0.1))
    assert report.feasible
    assert reach(free) > upper + 0.01
    assert reach(braked) <= upper + 1e-6


def test_a_force_rate_cost_spreads_the_push_off_over_frames(robot):
    """front_kick's right foot lifts at frame 76 (frames 66-86). Without a force-rate cost
    the optimum pushes off in one frame: the total ground force jumps to over twice the
    weight and back. With ``force_rate_weight`` 1e-5 the feet load and unload over frames
    (no frame-to-frame change above a quarter of the weight) for under 1 mm more distance."""
    segment = load_motion("front_kick").resample(50).slice(66, 86)
    assert segment.contact_mask[9, 1] == 1.0 and segment.contact_mask[10, 1] == 0.0
    weight = robot.mass * 9.81

    def total_vertical(forces):  # the frames whose forces act in the dynamics
        return forces[1:-1, ..., 2].sum(axis=(1, 2))

    _, free_forces, free = optimize(segment, UNEXPANDED)
    _, rate_forces, rated = optimize(segment, replace(UNEXPANDED, force_rate_weight=1e-5))
    assert free.feasible and rated.feasible
    assert total_vertical(free_forces).max() > 2.0 * weight
    assert np.abs(np.diff(total_vertical(free_forces))).max() > 1.0 * weight
    assert np.abs(np.diff(total_vertical(rate_forces))).max() < weight / 4
    assert rated.distance_mm_mean < free.distance_mm_mean + 1.0


def test_a_plan_with_a_tilt_bound_keeps_the_pelvis_inside_the_fall_rule(squat, robot):
    """The squat with its pelvis rolled 0.35 rad (gravity's sideways part in the root frame
    0.34): without a bound the optimum follows the tilt; with ``max_tilt`` 0.2 no frame's
    exceeds 0.2, and the foot that stands (the roll lifts the other) stays on the floor, still."""
    from scipy.spatial.transform import Rotation

    roll = Rotation.from_euler("x", 0.35)
    quat = (roll * Rotation.from_quat(squat.root_quat[:, [1, 2, 3, 0]])).as_quat()[:, [3, 0, 1, 2]]
    tilted = replace(squat, root_quat=quat)

    def sideways_gravity(motion):
        rot = Rotation.from_quat(motion.root_quat[:, [1, 2, 3, 0]])
        return np.abs(rot.inv().apply([0.0, 0.0, -1.0])[:, :2]).max()

    free, _, _ = optimize(tilted, UNEXPANDED)
    bounded, _, report = optimize(tilted, replace(UNEXPANDED, max_tilt=0.2))
    assert report.feasible
    assert sideways_gravity(free) > 0.3
    assert sideways_gravity(bounded) <= 0.2 + 1e-6
    feet = list(robot.config.feet_bodies)
    before, _ = robot.body_poses(free.root_pos, free.root_quat, free.dof_pos, tuple(feet))
    after, _ = robot.body_poses(bounded.root_pos, bounded.root_quat, bounded.dof_pos, tuple(feet))
    standing = int(np.argmin(before[:, :, 2].mean(axis=0)))
    assert before[:, standing, 2].max() < 0.05  # on the floor
    assert after[:, standing, 2].max() < 0.05 and np.ptp(after[:, standing], axis=0).max() < 1e-3


def test_compiled_dynamics_derivatives_are_casadis_own_and_give_the_same_plan(
    squat, robot, request, monkeypatch
):
    """``--compiled`` assembles the window's constraint Jacobian and Lagrangian Hessian from
    per-frame blocks of C compiled by gcc (``motion.optimize_compiled``). At a random point,
    with every optional constraint and cost on, both equal casadi's own derivatives of the
    same NLP; and IPOPT, given them, walks the same iterates to the same plan."""
    import shutil

    import casadi as ca

    from motion.optimize_compiled import CACHE_ENV

    if shutil.which("gcc") is None:
        pytest.skip("--compiled needs gcc (.ci/run installs it)")
    from motion.optimize_nlp import WindowNLP

    monkeypatch.setenv(CACHE_ENV, str(request.config.cache.mkdir("kungfubot")))
    every = replace(UNEXPANDED, threads=1, braking_horizon=0.1, max_tilt=0.7, force_rate_weight=1e-5)
    own, compiled = (
        WindowNLP(robot, every).solver(8)[0],
        WindowNLP(robot, replace(every, compiled=True)).solver(8)[0],
    )
    rng = np.random.default_rng(0)
    x = 0.1 * rng.standard_normal(own.size1_in(0))
    x.reshape(-1)[: 30 * 8].reshape(8, 30)[:, 3:7] += (0.0, 0.0, 0.0, 1.0)
    p = 0.1 * rng.standard_normal(own.size1_in(1))
    lam_g = rng.standard_normal(own.size_in("lbg")[0])
    for name, args in (("nlp_jac_g", (x, p)), ("nlp_hess_l", (x, p, 0.7, lam_g))):
        expected = own.get_function(name).call(list(args))[-1]
        got = compiled.get_function(name).call(list(args))[-1]
        scale = float(ca.norm_inf(expected))
        assert scale > 1.0 and float(ca.norm_inf(ca.triu(got) - ca.triu(expected))) < 1e-12 * scale, name
        assert got.nnz() == expected.nnz()
    plan, _, report = optimize(squat, replace(CONFIG, compiled=True))
    reference_plan, _, _ = optimize(squat, UNEXPANDED)
    assert report.feasible
    assert np.abs(plan.root_pos - reference_plan.root_pos).max() < 1e-8
    assert np.abs(plan.dof_pos - reference_plan.dof_pos).max() < 1e-8


def _stand_in_solver(ref_q, fails, calls):
    """A stand-in for ``_solve_window`` that records each window's span, held frames and warm
    start, and fails where ``fails(start, stop, held)``; a solution is its warm start moved by
    1e-3 (1.0 where it failed: nothing feasible)."""

    def solve(problem, ref_q_w, ref_bodies, stance, fixed, guess, clearance):
        start = next(s for s in range(len(ref_q)) if np.array_equal(ref_q[s : s + len(ref_q_w)], ref_q_w))
        stop = start + len(ref_q_w)
        held = None if fixed is None else fixed.copy()
        calls.append((start, stop, held, guess.copy()))
        failed = fails(start, stop, held)
        forces = np.zeros((len(guess), 3 * 4 * len(problem.feet)))
        info = {"status": "Infeasible_Problem_Detected" if failed else "Solve_Succeeded", "success": not failed,
                "iterations": 1, "root_residual": 0.0, "torque_ratio": 0.0}  # fmt: skip
        return guess + (1.0 if failed else 1e-3), forces, info

    return solve


def test_a_window_after_one_that_failed_starts_afresh_from_the_reference(monkeypatch):
    """Three windows (0-19, 15-34, 30-44), every solve that covers frame 25 failing (the
    middle window, and the middle window solved as one with the first). The window after
    them is neither held to the failed solution's frames nor warm-started from them, but
    solved from the reference alone (a verdict about its own frames), and says so; the one
    after a converged window continues from it. The solver is a stand-in that records what
    each window was given: the chaining is what is tested, not IPOPT."""
    import motion.optimize as opt

    clip = load_motion("slow_squat").resample(50).slice(0, 45)
    ref_q = opt.configurations(default_robot(), clip)
    calls = []
    monkeypatch.setattr(opt, "_solve_window", _stand_in_solver(ref_q, lambda a, b, held: a <= 25 < b, calls))
    _, _, report = opt.optimize(clip, UNEXPANDED)
    assert [(w.start, w.stop, w.success) for w in report.windows] == [
        (0, 20, True),
        (15, 35, False),
        (30, 45, True),
    ]
    assert [(a, b) for a, b, _, _ in calls] == [(0, 20), (15, 35), (0, 35), (30, 45)]
    (_, _, held0, _), (_, _, held1, guess1), (_, _, held_pair, _), (_, _, held2, guess2) = calls
    assert held0 is None and held_pair is None  # the pair begins where the first window did
    # after the converged first window: held to its frames 15-16, warm-started from its solution
    np.testing.assert_allclose(held1, ref_q[15:17] + 1e-3)
    np.testing.assert_allclose(guess1[:5], ref_q[15:20] + 1e-3)
    # after the failed second window: free, from the reference
    assert held2 is None
    np.testing.assert_allclose(guess2, ref_q[30:45])
    assert [w.free_start for w in report.windows] == [False, False, True]
    assert not report.feasible and report.failed_frames == [[15, 35]]


def test_a_window_that_fails_from_the_state_it_inherits_is_solved_as_one_with_the_one_before(monkeypatch):
    """The middle window fails only while held to the first window's last frames (an
    inherited state it cannot recover from); solved as one with the first window, from the
    clip's start, it converges. The report then holds that pair as one converged window,
    marked, and the clip is feasible; the third window continues from the pair's solution."""
    import motion.optimize as opt

    clip = load_motion("slow_squat").resample(50).slice(0, 45)
    ref_q = opt.configurations(default_robot(), clip)
    calls = []
    fails = lambda a, b, held: a == 15 and held is not None  # noqa: E731
    monkeypatch.setattr(opt, "_solve_window", _stand_in_solver(ref_q, fails, calls))
    _, _, report = opt.optimize(clip, UNEXPANDED)
    assert [(a, b) for a, b, _, _ in calls] == [(0, 20), (15, 35), (0, 35), (30, 45)]
    assert [(w.start, w.stop, w.success, w.merged) for w in report.windows] == [
        (0, 35, True, True),
        (30, 45, True, False),
    ]
    assert report.feasible
    _, _, held_pair, guess_pair = calls[2]
    assert held_pair is None
    np.testing.assert_allclose(guess_pair[:20], ref_q[0:20] + 1e-3)  # the first window's solution
    np.testing.assert_allclose(guess_pair[20:], ref_q[20:35])  # then the reference
    _, _, held3, _ = calls[3]
    np.testing.assert_allclose(held3, ref_q[30:32] + 1e-3)  # the pair's solution, not the failed window's
