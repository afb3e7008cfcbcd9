"""The G1 MuJoCo world, built from the same URDF and config as the Pinocchio model.

``sim`` is the only package that knows MuJoCo; the model is built in ``sim.spec``. The
G1 low-level command is applied as
``tau = clip(kp (q* - q) + kd (dq* - dq) + tau_ff, +-effort)``, recomputed at every
physics substep.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import mujoco
import numpy as np

from robot.config import RobotConfig, load_robot_config
from robot.model import as_slice
from robot.rotations import rotate_inverse
from sim.command import Command, State
from sim.spec import Push, SensorLayout, WorldConfig, build_spec, floor_contacts_from_sensors

__all__ = ["Push", "World", "WorldConfig"]


class World:
    """One simulated G1 with the low-level command interface, in the config's joint order."""

    def __init__(self, config: RobotConfig | None = None, world_config: WorldConfig | None = None):
        self.config = config or load_robot_config()
        world_config = world_config or WorldConfig()
        nominal = replace(
            world_config,
            friction_scale=1.0,
            added_base_mass=0.0,
            link_mass_scale={},
            base_com_offset=(0, 0, 0),
        )
        self.spec = build_spec(self.config, nominal)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._nominal = {
            "body_mass": m.body_mass.copy(),
            "body_inertia": m.body_inertia.copy(),
            "body_ipos": m.body_ipos.copy(),
            "geom_friction": m.geom_friction.copy(),
        }
        self.physics_hz = round(1.0 / self.model.opt.timestep)
        self.control_hz = world_config.control_hz or self.config.control_hz
        if self.physics_hz % self.control_hz:
            raise ValueError(
                f"physics rate {self.physics_hz} Hz is not a multiple of control {self.control_hz} Hz"
            )
        self.substeps = self.physics_hz // self.control_hz
        self.control_dt = 1.0 / self.control_hz

        joints = [self.model.joint(n) for n in self.config.joint_names]
        self.qpos_idx = np.array([j.qposadr[0] for j in joints])
        self.dof_idx = np.array([j.dofadr[0] for j in joints])
        self.actuator_idx = np.array([self.model.actuator(n).id for n in self.config.joint_names])
        self._dof_write, self._act_write = as_slice(self.dof_idx), as_slice(self.actuator_idx)  # hot writes
        self.pelvis_id = self.model.body(self.config.root_body).id
        self.torso_id = self.model.body(self.config.torso_body).id
        self.body_ids = {name: self.model.body(name).id for name in self.config.metric_bodies}
        self.foot_body_ids = np.array([self.model.body(b).id for b in self.config.feet_bodies])
        self.sensors = SensorLayout.of(self.model, self.config)
        self.effort_limit = self.config.effort_limit
        self.last_torque = np.zeros(self.config.num_dof)
        self._loaded = False  # a command is loaded in the actuators (none right after reset)
        self._position_gains_loaded = False  # the config gains are in the actuators (step_position)
        self.set_physical(world_config)

    def set_physical(self, world_config: WorldConfig) -> None:
        """Apply ``world_config``'s physical parameters to the compiled model in place.

        Gives the same model as compiling ``build_spec(config, world_config)`` (tested), at
        a fraction of the cost, so domain randomisation can resample at every episode.
        The rates (``physics_hz``, ``control_hz``) cannot change here.
        """
        m, nominal = self.model, self._nominal
        m.body_mass[:] = nominal["body_mass"]
        m.body_inertia[:] = nominal["body_inertia"]
        m.body_ipos[:] = nominal["body_ipos"]
        for name, factor in world_config.link_mass_scale.items():
            b = m.body(name).id
            m.body_mass[b] *= factor
            m.body_inertia[b] *= factor
        m.body_mass[self.pelvis_id] += world_config.added_base_mass
        m.body_ipos[self.pelvis_id] += np.asarray(world_config.base_com_offset, dtype=float)
        m.geom_friction[:] = nominal["geom_friction"]
        m.geom_friction[:, 0] *= world_config.friction_scale
        mujoco.mj_setConst(m, self.data)
        self.world_config = world_config
        self.kp_scale, self.kd_scale = world_config.kp_scale, world_config.kd_scale
        self._position_gains_loaded = False
        self.rng = np.random.default_rng(world_config.seed)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def mass(self) -> float:
        return float(self.model.body_subtreemass[0])

    def reset(
        self,
        root_pos: np.ndarray,
        root_quat: np.ndarray,
        dof_pos: np.ndarray,
        root_lin_vel: np.ndarray | None = None,
        root_ang_vel: np.ndarray | None = None,
        dof_vel: np.ndarray | None = None,
    ) -> State:
        """Place the robot; velocities are world-frame (angular converted to MuJoCo's local)."""
        mujoco.mj_resetData(self.model, self.data)
        self._loaded = False
        d = self.data
        d.qpos[:3] = root_pos
        d.qpos[3:7] = np.asarray(root_quat) / np.linalg.norm(root_quat)
        d.qpos[self.qpos_idx] = dof_pos
        if root_lin_vel is not None:
            d.qvel[:3] = root_lin_vel
        if root_ang_vel is not None:
            d.qvel[3:6] = rotate_inverse(d.qpos[3:7].copy(), np.asarray(root_ang_vel))
        if dof_vel is not None:
            d.qvel[self.dof_idx] = dof_vel
        mujoco.mj_forward(self.model, d)
        return self.state()

    def joint_torque(self, command: Command) -> np.ndarray:
        """The motor law at the current state (what the actuators apply in the next substep)."""
        d = self.data
        q = d.qpos[self.qpos_idx]
        dq = d.qvel[self.dof_idx]
        tau = (
            command.kp * self.kp_scale * (command.q - q)
            + command.kd * self.kd_scale * (command.dq - dq)
            + command.tau
        )
        return np.clip(tau, -self.effort_limit, self.effort_limit)

    def apply(self, command: Command) -> None:
        """Load the command into the actuators; MuJoCo re-evaluates it at every substep."""
        command.check(self.config.num_dof)
        self._load_gains(
            command.kp * self.kp_scale,
            command.kd * self.kd_scale,
            command.kd * self.kd_scale * command.dq + command.tau,
        )
        self.data.ctrl[self._act_write] = command.q
        self._position_gains_loaded = False

    def _load_gains(self, kp: np.ndarray, kd: np.ndarray, bias: np.ndarray | float) -> None:
        act = self.actuator_idx
        self.model.actuator_gainprm[act, 0] = kp
        self.model.actuator_biasprm[act, 0] = bias
        self.model.actuator_biasprm[act, 1] = -kp
        self.model.actuator_biasprm[act, 2] = -kd

    def _load_position(self, q_target: np.ndarray) -> None:
        if not self._position_gains_loaded:  # the config gains stay loaded until another command
            self._load_gains(self.config.kp * self.kp_scale, self.config.kd * self.kd_scale, 0.0)
            self._position_gains_loaded = True
        self.data.ctrl[self._act_write] = q_target

    def step(self, command: Command) -> State:
        """Advance one control period; the PD torque is recomputed at every physics substep.

        With ``control_delay`` d, the previous command holds for the first d substeps.
        With ``torque_perturbation`` f, a torque U(-f, f) x effort limit, drawn once per
        control period, is added to every joint (outside the actuators' clip).
        """
        self.advance(command)
        return self.state()

    def advance(self, command: Command) -> None:
        """``step`` without building the ``State`` (read ``data``, or use ``sim.batch``)."""
        self._control_period(lambda: self.apply(command))

    def step_position(self, q_target: np.ndarray) -> None:
        """``advance(Command.position(q_target, config kp, config kd))`` without building a
        ``Command``: the gains are loaded once and only the targets change."""
        self._control_period(lambda: self._load_position(q_target))

    def _control_period(self, load: Callable[[], None]) -> None:
        wc = self.world_config
        if wc.torque_perturbation:
            self._perturb_torques()
        delay = min(wc.control_delay, self.substeps) if self._loaded else 0
        self._substeps(delay)  # the previous command is still loaded: it holds meanwhile
        load()
        self._substeps(self.substeps - delay)
        self._loaded = True
        self.last_torque = self.data.actuator_force[self.actuator_idx].copy()

    def _perturb_torques(self) -> None:
        f = self.world_config.torque_perturbation * self.effort_limit
        self.data.qfrc_applied[self._dof_write] = f * (2.0 * self.rng.random(len(f)) - 1.0)  # U(-f, f)

    def _substeps(self, count: int) -> None:
        if count <= 0:
            return
        if self.world_config.pushes:
            for _ in range(count):
                self._apply_pushes()
                mujoco.mj_step(self.model, self.data)
        else:
            mujoco.mj_step(self.model, self.data, count)

    def _apply_pushes(self) -> None:
        force = np.zeros(3)
        t = self.data.time
        for push in self.world_config.pushes:
            if push.start <= t < push.start + push.duration:
                force += push.force
        self.data.xfrc_applied[self.pelvis_id, :3] = force

    def foot_contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Per foot (left, right): in contact with the floor, and normal force [N].

        Read from a MuJoCo touch sensor on a site enclosing each foot box (the sum of the
        normal forces of the contacts inside it); a foot is in contact when it carries load.
        """
        force = self.data.sensordata[self.sensors.foot_touch].copy()
        return force > 0.0, force

    def floor_contact_forces(self) -> tuple[np.ndarray, int]:
        """World-frame floor contact force on each foot (2, 3) [N], and how many contacts
        the floor makes with any other body (knees, hands, pelvis: undesired collisions)."""
        feet, others = floor_contacts_from_sensors(self.data.sensordata[None], self.sensors)
        return feet[0], int(others[0])

    def state(self) -> State:
        d = self.data
        contact, force = self.foot_contacts()
        return State(
            time=float(d.time),
            root_pos=d.qpos[:3].copy(),
            root_quat=d.qpos[3:7].copy(),
            root_lin_vel=d.qvel[:3].copy(),
            root_ang_vel_local=d.qvel[3:6].copy(),
            dof_pos=d.qpos[self.qpos_idx],
            dof_vel=d.qvel[self.dof_idx],
            # gravity direction in the pelvis frame: R^T (0, 0, -1) = -(third row of R)
            projected_gravity=-d.xmat[self.pelvis_id, 6:9].copy(),
            foot_contact=contact,
            foot_force=force,
            torso_quat=d.xquat[self.torso_id].copy(),
        )

    def body_positions(self) -> np.ndarray:
        """World positions (24, 3) of the metric bodies, in config order."""
        return self.data.xpos[list(self.body_ids.values())].copy()

    def has_fallen(self, state: State) -> bool:
        """PBHC's gravity termination on the root, plus a pelvis height floor."""
        g = state.projected_gravity
        return bool(
            abs(g[0]) > self.config.fall_gravity_xy
            or abs(g[1]) > self.config.fall_gravity_xy
            or state.root_pos[2] < self.config.fall_min_pelvis_height
        )
