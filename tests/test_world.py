"""The MuJoCo world from physics: command law, momentum, standing contact forces."""

import mujoco
import numpy as np
import pytest

from robot.config import load_robot_config
from sim.command import Command
from sim.world import Push, World, WorldConfig

CFG = load_robot_config()


def test_command_law_and_effort_clipping():
    world = World()
    rng = np.random.default_rng(0)
    world.reset(np.array([0, 0, 0.8]), np.array([1.0, 0, 0, 0]), CFG.default_dof_pos)
    q, dq = world.data.qpos[world.qpos_idx].copy(), world.data.qvel[world.dof_idx].copy()
    cmd = Command(
        q=q + rng.normal(scale=0.05, size=23),
        dq=rng.normal(scale=0.5, size=23),
        kp=CFG.kp,
        kd=CFG.kd,
        tau=rng.normal(scale=1.0, size=23),
    )
    expected = CFG.kp * (cmd.q - q) + CFG.kd * (cmd.dq - dq) + cmd.tau
    np.testing.assert_allclose(world.joint_torque(cmd), expected, atol=1e-12)
    # MuJoCo's actuators evaluate the same law (it is what they apply in every substep)
    world.apply(cmd)
    mujoco.mj_forward(world.model, world.data)
    np.testing.assert_allclose(world.data.actuator_force[world.actuator_idx], expected, atol=1e-9)
    np.testing.assert_allclose(world.data.qfrc_actuator[world.dof_idx], expected, atol=1e-9)
    big = Command.torque(np.full(23, 1e4))
    np.testing.assert_allclose(world.joint_torque(big), CFG.effort_limit)
    world.apply(big)
    mujoco.mj_forward(world.model, world.data)
    np.testing.assert_allclose(world.data.actuator_force[world.actuator_idx], CFG.effort_limit, atol=1e-9)
    with pytest.raises(ValueError, match="non-finite"):
        world.step(Command.torque(np.full(23, np.nan)))


def test_effort_limits_come_from_urdf_and_gains_from_config():
    i = CFG.joint_names.index
    assert CFG.effort_limit[i("left_ankle_pitch_joint")] == 35.0  # URDF, not PBHC's 50
    assert CFG.effort_limit[i("waist_roll_joint")] == 35.0
    assert CFG.effort_limit[i("left_knee_joint")] == 139.0
    assert (CFG.kp[i("left_knee_joint")], CFG.kd[i("left_knee_joint")]) == (150.0, 4.0)
    assert (CFG.kp[i("waist_yaw_joint")], CFG.kd[i("waist_yaw_joint")]) == (400.0, 5.0)
    assert CFG.default_dof_pos[i("right_shoulder_roll_joint")] == -0.2


def test_push_changes_momentum_by_impulse():
    """Zero gravity, no contact: the pelvis push's impulse F*T is all the momentum the robot
    gains (Newton's second law on the whole body). Joint PD holds the pose: the residual,
    ~1e-4 relative, is the O(dt) error of the Euler step while limbs move inside the body."""
    push = Push(start=0.0, duration=0.2, force=(40.0, -20.0, 10.0))
    world = World(world_config=WorldConfig(pushes=[push]))
    world.model.opt.gravity[:] = 0.0
    world.reset(np.array([0, 0, 3.0]), np.array([1.0, 0, 0, 0]), CFG.default_dof_pos)
    hold = Command.position(CFG.default_dof_pos.copy(), CFG.kp, CFG.kd)
    for _ in range(20):  # 0.4 s
        world.step(hold)
    mujoco.mj_forward(world.model, world.data)  # positions of the new state for subtree_linvel
    mujoco.mj_subtreeVel(world.model, world.data)
    momentum = world.mass * world.data.subtree_linvel[0]
    np.testing.assert_allclose(momentum, np.array(push.force) * push.duration, rtol=1e-3)


def test_standing_contact_forces_sum_to_weight():
    """Stiff PD stance (ankles stiffer than the toppling stiffness m g h; 1 kHz physics so
    the explicit PD loop stays stable at 6x gains): after settling, the floor carries the
    robot's weight through the two foot boxes and nothing else."""
    world = World(world_config=WorldConfig(physics_hz=1000, kp_scale=6.0, kd_scale=3.0))
    world.reset(np.array([0, 0, 0.785]), np.array([1.0, 0, 0, 0]), CFG.default_dof_pos)
    cmd = Command.position(CFG.default_dof_pos.copy(), CFG.kp, CFG.kd)
    forces = []
    for k in range(150):  # 3 s
        state = world.step(cmd)
        if k >= 100:
            forces.append(state.foot_force.sum())
    weight = world.mass * 9.81
    assert np.all(state.foot_contact)
    assert not world.has_fallen(state)
    assert np.mean(forces) == pytest.approx(weight, rel=0.01)
    # the per-contact read-out (reward terms) agrees: vertical, no stumble, no other body down
    feet, collisions = world.floor_contact_forces()
    assert collisions == 0
    assert feet[:, 2].sum() == pytest.approx(state.foot_force.sum(), rel=1e-6)
    assert np.abs(feet[:, :2]).max() < 0.05 * weight


def test_plain_pd_stance_topples():
    """With the config gains the ankles (2 x 40 N m/rad) are softer than m g h ~ 230 N m/rad:
    holding the default pose by PD alone is an unstable inverted pendulum."""
    world = World()
    world.reset(np.array([0, 0, 0.785]), np.array([1.0, 0, 0, 0]), CFG.default_dof_pos)
    cmd = Command.position(CFG.default_dof_pos.copy(), CFG.kp, CFG.kd)
    fell = False
    for _ in range(250):
        state = world.step(cmd)
        if world.has_fallen(state):
            fell = True
            break
    assert fell


def test_foot_touch_sensors_equal_contact_normal_forces():
    world = World()
    world.reset(np.array([0, 0, 0.79]), np.array([1.0, 0, 0, 0]), CFG.default_dof_pos)
    cmd = Command.position(CFG.default_dof_pos.copy(), CFG.kp, CFG.kd)
    for _ in range(5):
        state = world.step(cmd)
    expected = np.zeros(2)
    wrench = np.zeros(6)
    feet = list(world.foot_body_ids)
    for i in range(world.data.ncon):
        body = world.model.geom_bodyid[world.data.contact[i].geom2]
        if body in feet:
            mujoco.mj_contactForce(world.model, world.data, i, wrench)
            expected[feet.index(body)] += wrench[0]
    assert np.all(expected > 100.0)
    np.testing.assert_allclose(state.foot_force, expected, rtol=1e-9)


def test_set_physical_matches_a_compiled_randomised_model():
    """Resampling in place (per episode) must give the model the spec compiler would build;
    a body scaled in mass is scaled in inertia too (same shape, same density change)."""
    from sim.randomization import DomainRandomization
    from sim.spec import build_spec

    config = load_robot_config()
    sampled = DomainRandomization().sample(np.random.default_rng(4), 3.0)
    compiled = build_spec(config, sampled).compile()
    world = World()
    world.set_physical(sampled)
    m = world.model
    for name in ("body_mass", "body_inertia", "body_ipos", "body_subtreemass", "dof_invweight0"):
        np.testing.assert_allclose(getattr(m, name), getattr(compiled, name), atol=1e-9, err_msg=name)
    colliding = (m.geom_contype > 0) | (m.geom_conaffinity > 0)
    np.testing.assert_allclose(m.geom_friction[colliding], compiled.geom_friction[colliding])
    pelvis = m.body(config.root_body).id
    factor = sampled.link_mass_scale[config.root_body]
    np.testing.assert_allclose(m.body_inertia[pelvis], factor * World().model.body_inertia[pelvis])
    world.set_physical(WorldConfig())  # and back to nominal
    np.testing.assert_allclose(world.mass, World().mass, atol=1e-12)


def test_control_delay_holds_the_previous_command():
    """With a delay of a whole control period the new command acts one period late."""
    config = load_robot_config()
    start = (np.array([0.0, 0.0, 0.8]), np.array([1.0, 0, 0, 0]), config.default_dof_pos)
    hold = Command.position(config.default_dof_pos, config.kp, config.kd)
    bend = Command.position(config.default_dof_pos + 0.3, config.kp, config.kd)
    late, prompt = World(world_config=WorldConfig(control_delay=4)), World()
    for w in (late, prompt):
        w.reset(*start)
        w.step(hold)
    late_state, prompt_state = late.step(bend), prompt.step(hold)
    np.testing.assert_allclose(late_state.dof_pos, prompt_state.dof_pos, atol=1e-12)
    assert not np.allclose(late.step(bend).dof_pos, prompt.step(hold).dof_pos, atol=1e-4)


def test_torque_perturbation_is_bounded_and_redrawn():
    config = load_robot_config()
    world = World(world_config=WorldConfig(torque_perturbation=0.05, seed=3))
    world.reset(np.array([0.0, 0.0, 0.8]), np.array([1.0, 0, 0, 0]), config.default_dof_pos)
    hold = Command.position(config.default_dof_pos, config.kp, config.kd)
    draws = []
    for _ in range(3):
        world.step(hold)
        draws.append(world.data.qfrc_applied[world.dof_idx].copy())
    draws = np.array(draws)
    assert np.all(np.abs(draws) <= 0.05 * config.effort_limit + 1e-12)
    assert np.abs(draws).max() > 0.02 * config.effort_limit.min()
    assert not np.allclose(draws[0], draws[1])


def _contact_loop(world: World) -> tuple[np.ndarray, int]:
    """The floor read-out computed contact by contact with mj_contactForce (the reference)."""
    m, d = world.model, world.data
    floor = m.geom("floor").id
    feet, others, wrench = np.zeros((2, 3)), 0, np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        geom = c.geom2 if c.geom1 == floor else c.geom1
        body = m.geom_bodyid[geom]
        if body not in world.foot_body_ids:
            others += 1
            continue
        mujoco.mj_contactForce(m, d, i, wrench)
        # wrench is in the contact frame, the force geom1 exerts on geom2
        force = wrench[:3] @ c.frame.reshape(3, 3)
        feet[list(world.foot_body_ids).index(body)] += force if c.geom1 == floor else -force
    return feet, others


def test_batch_readout_agrees_with_each_world_and_with_mujoco():
    """Two randomised worlds (delay, torque noise, different masses) stepped as a batch give
    bit-identical trajectories to the same worlds stepped one by one with full Commands; the
    sensor read-out equals World.state, data.xpos/xquat, and the per-contact floor forces,
    also once the robot has fallen and lies on the floor with other bodies."""
    from sim.batch import WorldBatch
    from sim.randomization import DomainRandomization

    rng = np.random.default_rng(3)
    configs = [DomainRandomization().sample(rng, 5.0) for _ in range(2)]
    configs[0].control_delay, configs[1].control_delay = 1, 2
    batch = WorldBatch([World(world_config=c) for c in configs])
    single = [World(world_config=c) for c in configs]
    start = (np.array([0, 0, 0.79]), np.array([1.0, 0, 0, 0]), CFG.default_dof_pos)
    for i in range(2):
        batch.worlds[i].reset(*start)
        batch.read(i)
        single[i].reset(*start)
    ids = [single[0].model.body(b).id for b in CFG.metric_bodies]
    twist = np.zeros(6)
    saw_collision = False
    for k in range(150):  # 3 s: PD alone topples the robot onto the floor
        q = CFG.default_dof_pos + 0.2 * np.sin(0.1 * k + np.arange(23))
        bs = batch.step_position(np.stack([q, q]))
        for i in range(2):
            state = single[i].step(Command.position(q, CFG.kp, CFG.kd))
            np.testing.assert_array_equal(batch.worlds[i].data.qpos, single[i].data.qpos)
            s = bs.state(i)
            for name in ("root_pos", "root_quat", "dof_pos", "dof_vel", "foot_force", "torso_quat"):
                np.testing.assert_allclose(getattr(s, name), getattr(state, name), atol=1e-12, err_msg=name)
            np.testing.assert_allclose(s.projected_gravity, state.projected_gravity, atol=1e-9)
            assert bs.fell[i] == single[i].has_fallen(state)
            np.testing.assert_allclose(bs.body_pos[i], single[i].data.xpos[ids], atol=1e-12)
            np.testing.assert_allclose(bs.body_quat[i], single[i].data.xquat[ids], atol=1e-12)
            for j, b in enumerate(ids):  # mj_objectVelocity: (angular, linear), world frame
                mujoco.mj_objectVelocity(
                    single[i].model, single[i].data, mujoco.mjtObj.mjOBJ_XBODY, b, twist, 0
                )
                np.testing.assert_allclose(bs.body_ang_vel[i, j], twist[:3], atol=1e-9)
                np.testing.assert_allclose(bs.body_lin_vel[i, j], twist[3:], atol=1e-9)
            np.testing.assert_allclose(bs.torque[i], single[i].last_torque, atol=1e-9)
            feet, others = _contact_loop(single[i])
            np.testing.assert_allclose(bs.foot_force_xyz[i], feet, atol=1e-6)
            assert bs.collisions[i] == others
            saw_collision |= others > 0
    assert bs.fell.all() and saw_collision
