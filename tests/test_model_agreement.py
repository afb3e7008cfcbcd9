"""Pinocchio and MuJoCo are two independent builds of one robot: they must agree, for
the 23-DoF G1 (wrists locked) and for the 29-DoF G1."""

import numpy as np
import pytest

from robot import rotations
from robot.config import ROBOTS, assets_dir, load_robot_config
from robot.model import RobotModel
from sim.world import World


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def models(request):
    config = load_robot_config(assets_dir() / ROBOTS[request.param])
    return RobotModel(config), World(config)


def test_total_mass_agrees_and_matches_urdf(models):
    robot, world = models
    assert robot.mass == pytest.approx(world.mass, abs=1e-9)
    assert robot.mass == pytest.approx(33.34, abs=0.01)


def test_joint_order_and_dofs(models):
    robot, world = models
    wrists = [n for n in robot.joint_names if "wrist" in n]
    dof = {0: 23, 6: 29}[len(wrists)]
    assert robot.model.nq == 7 + dof and robot.model.nv == 6 + dof
    assert world.model.nq == 7 + dof and world.model.nv == 6 + dof and world.model.nu == dof
    names = [world.model.joint(int(world.model.dof_jntid[i])).name for i in world.dof_idx]
    assert tuple(names) == robot.joint_names
    last = "right_elbow_joint" if dof == 23 else "right_wrist_yaw_joint"
    assert robot.joint_names[0] == "left_hip_pitch_joint" and robot.joint_names[-1] == last
    locked = set(load_robot_config(assets_dir() / ROBOTS["g1"]).locked_joints)
    assert set(wrists) == (set() if dof == 23 else locked)
    # the 29-DoF G1's extra joints keep their URDF limits; the shared joints their gains
    if dof == 29:
        base = load_robot_config(assets_dir() / ROBOTS["g1"])
        shared = [robot.joint_names.index(n) for n in base.joint_names]
        np.testing.assert_array_equal(robot.config.kp[shared], base.kp)
        np.testing.assert_array_equal(robot.config.dof_upper[shared], base.dof_upper)
        assert robot.config.effort_limit[robot.joint_names.index("left_wrist_pitch_joint")] == 5.0


def test_armature_is_shared(models):
    robot, world = models
    np.testing.assert_allclose(world.model.dof_armature[world.dof_idx], robot.config.armature)
    np.testing.assert_allclose(robot.model.armature[robot.idx_v], robot.config.armature)
    np.testing.assert_allclose(world.model.dof_armature[:6], 0.0)


def test_all_metric_bodies_agree_at_random_configurations(models):
    robot, world = models
    rng = np.random.default_rng(7)
    cfg = robot.config
    assert len(cfg.metric_bodies) == 24
    for _ in range(20):
        dof = rng.uniform(cfg.dof_lower, cfg.dof_upper)
        root_pos = rng.normal(scale=2.0, size=3)
        root_quat = rotations.normalize(rng.normal(size=4))
        world.reset(root_pos, root_quat, dof)
        mj_pos = world.body_positions()
        pin_pos = robot.body_positions(root_pos, root_quat, dof)
        assert np.abs(mj_pos - pin_pos).max() <= 1e-9
        # the hands hang off the wrists: they move with them on the 29-DoF G1
        hands = cfg.hand_bodies
        mj_hands = np.array([world.data.body(b).xpos for b in hands])
        assert np.abs(mj_hands - robot.body_positions(root_pos, root_quat, dof, hands)).max() <= 1e-9


def test_mass_matrix_agrees_including_armature(models):
    """Same inertia in both: joint-space mass matrices match (armature on the diagonal)."""
    import mujoco
    import pinocchio as pin

    robot, world = models
    rng = np.random.default_rng(3)
    cfg = robot.config
    dof = rng.uniform(cfg.dof_lower, cfg.dof_upper) * 0.5
    root_quat = rotations.normalize(rng.normal(size=4))
    world.reset(np.zeros(3), root_quat, dof)
    full = np.zeros((world.model.nv, world.model.nv))
    mujoco.mj_fullM(world.model, world.data, full)
    q = robot.configuration(np.zeros(3), root_quat, dof)
    mass_pin = pin.crba(robot.model, robot.data, q)
    mass_pin = np.triu(mass_pin) + np.triu(mass_pin, 1).T
    # MuJoCo's free joint: linear velocity in world, angular in body; Pinocchio's both in body.
    rot = rotations.to_matrix(root_quat)
    jac = np.eye(world.model.nv)
    jac[:3, :3] = rot.T  # v_pin_lin = R^T v_mj_lin
    mass_mj_in_pin = np.linalg.inv(jac).T @ full @ np.linalg.inv(jac)
    order = np.r_[np.arange(6), world.dof_idx]
    mass_mj_in_pin = mass_mj_in_pin[np.ix_(order, order)]
    pin_order = np.r_[np.arange(6), robot.idx_v]
    np.testing.assert_allclose(mass_mj_in_pin, mass_pin[np.ix_(pin_order, pin_order)], atol=1e-9)


def test_casadi_dynamics_equal_pinocchio_on_random_states():
    """The casadi RNEA (``robot.casadi_model``, for the trajectory optimisation) is
    Pinocchio's: joint torques and base wrench of random states with random velocities and
    accelerations agree to 1e-9, and so do a foot's and a hand's world placements."""
    import pinocchio as pin

    from robot.casadi_model import CasadiModel
    from robot.model import default_robot

    robot = default_robot()
    model, data = robot.model, robot.model.createData()
    dynamics = CasadiModel(robot)
    rng = np.random.default_rng(0)
    bodies = [robot.config.feet_bodies[0], robot.config.hand_bodies[1]]
    poses = {b: dynamics.frame_pose(b) for b in bodies}
    for _ in range(5):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        v, a = rng.normal(size=model.nv), rng.normal(size=model.nv)
        expected = pin.rnea(model, data, q, v, a)
        assert np.abs(expected).max() > 10.0  # a state that exercises every term
        np.testing.assert_allclose(np.array(dynamics.rnea(q, v, a)).ravel(), expected, atol=1e-9)
        pin.framesForwardKinematics(model, data, q)
        for body, pose in poses.items():
            pos, rot = pose(q)
            placement = data.oMf[robot.frame_id(body)]
            np.testing.assert_allclose(np.array(pos).ravel(), placement.translation, atol=1e-12)
            np.testing.assert_allclose(np.array(rot), placement.rotation, atol=1e-12)
