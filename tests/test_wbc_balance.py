"""The QP's balance rules: joint-limit braking, the ZMP-preview plan and its supports, lift-off,
centring, anchoring, swing skipping and the contact schedule."""

from dataclasses import replace

import numpy as np
import pytest

from benchmarks.track import track
from motion.io import load_motion
from robot import support
from sim.rollout import rollout
from sim.world import World
from wbc.config import qp_config
from wbc.controller import QPController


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
