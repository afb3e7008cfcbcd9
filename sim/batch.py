"""N worlds stepped in one loop and read out as arrays: the RL env's physics.

Per world and control step the Python work is the command write, one ``mj_step`` call per
(delayed) segment and three block copies (``qpos``, ``qvel``, ``sensordata``). Everything
else (body poses, foot forces, contact counts, torques) comes out of the sensor block that
``sim.world`` compiles into every model, sliced for all worlds at once.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim.command import Command, State
from sim.spec import floor_contacts_from_sensors
from sim.world import World


@dataclass
class BatchState:
    """The state of N worlds as arrays with a leading world axis; fields as ``State``, plus
    the read-out the RL rewards use. Body poses follow ``config.metric_bodies``."""

    time: np.ndarray  # (N,)
    root_pos: np.ndarray  # (N, 3)
    root_quat: np.ndarray  # (N, 4) wxyz
    root_lin_vel: np.ndarray  # (N, 3) world frame
    root_ang_vel_local: np.ndarray  # (N, 3) pelvis frame
    dof_pos: np.ndarray  # (N, J)
    dof_vel: np.ndarray  # (N, J)
    projected_gravity: np.ndarray  # (N, 3)
    foot_contact: np.ndarray  # (N, 2) bool
    foot_force: np.ndarray  # (N, 2) normal force [N]
    foot_force_xyz: np.ndarray  # (N, 2, 3) world-frame floor force on each foot [N]
    collisions: np.ndarray  # (N,) floor contacts of bodies other than the feet
    body_pos: np.ndarray  # (N, B, 3)
    body_quat: np.ndarray  # (N, B, 4)
    body_lin_vel: np.ndarray  # (N, B, 3) world frame
    body_ang_vel: np.ndarray  # (N, B, 3) world frame
    torque: np.ndarray  # (N, J) actuator torques of the last physics substep
    torso_quat: np.ndarray  # (N, 4)
    fell: np.ndarray  # (N,) bool, the world's fall rule

    def state(self, i: int) -> State:
        """World ``i`` as the ``State`` that controllers take."""
        return State(
            time=float(self.time[i]),
            root_pos=self.root_pos[i].copy(),
            root_quat=self.root_quat[i].copy(),
            root_lin_vel=self.root_lin_vel[i].copy(),
            root_ang_vel_local=self.root_ang_vel_local[i].copy(),
            dof_pos=self.dof_pos[i].copy(),
            dof_vel=self.dof_vel[i].copy(),
            projected_gravity=self.projected_gravity[i].copy(),
            foot_contact=self.foot_contact[i].copy(),
            foot_force=self.foot_force[i].copy(),
            torso_quat=self.torso_quat[i].copy(),
        )


class WorldBatch:
    """Step N ``World``s with one call and read them out as one ``BatchState``.

    The worlds must share one model structure (the same robot config); their physical
    parameters may differ (domain randomisation).
    """

    def __init__(self, worlds: Sequence[World]):
        if not worlds:
            raise ValueError("WorldBatch needs at least one world")
        self.worlds = list(worlds)
        first = self.worlds[0]
        for w in self.worlds[1:]:
            if (w.model.nq, w.model.nv, w.model.nsensordata) != (
                first.model.nq,
                first.model.nv,
                first.model.nsensordata,
            ):
                raise ValueError("all worlds of a WorldBatch must share one model structure")
        self.config = first.config
        self.sensors = first.sensors
        self.qpos_idx, self.dof_idx = first.qpos_idx, first.dof_idx
        cfg = self.config
        missing = {cfg.root_body, cfg.torso_body} - set(cfg.metric_bodies)
        if missing:  # their poses are read from the metric-body sensors
            raise ValueError(f"WorldBatch needs {sorted(missing)} among the config's metric_bodies")
        self.root_index = cfg.metric_bodies.index(cfg.root_body)
        self.torso_index = cfg.metric_bodies.index(cfg.torso_body)
        n, m = len(self.worlds), first.model
        self._time = np.zeros(n)
        self._qpos = np.zeros((n, m.nq))
        self._qvel = np.zeros((n, m.nv))
        self._sensors = np.zeros((n, m.nsensordata))
        self.physics_seconds = 0.0  # wall time inside the worlds' step calls (benchmarks read it)
        for i in range(n):
            self.read(i)

    def __len__(self) -> int:
        return len(self.worlds)

    def read(self, i: int) -> None:
        """Copy world ``i``'s data into the batch arrays (after a reset of that world)."""
        d = self.worlds[i].data
        self._time[i] = d.time
        self._qpos[i] = d.qpos
        self._qvel[i] = d.qvel
        self._sensors[i] = d.sensordata

    def step_position(self, q_target: np.ndarray) -> BatchState:
        """One control period of every world under PD on ``q_target`` (N, J) with the
        config gains (each world's gain scales apply): ``World.step_position``."""
        return self._step_each(lambda i, world: world.step_position(q_target[i]))

    def step(self, commands: Sequence[Command]) -> BatchState:
        """One control period of every world under its own full ``Command``."""
        if len(commands) != len(self.worlds):
            raise ValueError(f"{len(commands)} commands for {len(self.worlds)} worlds")
        return self._step_each(lambda i, world: world.advance(commands[i]))

    def _step_each(self, advance: Callable[[int, World], None]) -> BatchState:
        for i, world in enumerate(self.worlds):
            start = time.perf_counter()
            advance(i, world)
            self.physics_seconds += time.perf_counter() - start
            self.read(i)
        return self.state()

    def state(self) -> BatchState:
        n, layout, cfg = len(self.worlds), self.sensors, self.config
        sensors = self._sensors
        root_quat = self._qpos[:, 3:7]
        body_quat = sensors[:, layout.body_quat].reshape(n, -1, 4)
        # R^T (0, 0, -1) = -(third row of R), from the pelvis pose of the last substep's
        # kinematics as World.state reads it (its xmat)
        w, x, y, z = (body_quat[:, self.root_index, j] for j in range(4))
        gravity = np.stack(
            [2.0 * (w * y - x * z), -2.0 * (y * z + w * x), 2.0 * (x * x + y * y) - 1.0], axis=1
        )
        force = sensors[:, layout.foot_touch]
        foot_xyz, collisions = floor_contacts_from_sensors(sensors, layout)
        root_pos = self._qpos[:, :3].copy()
        fell = (np.abs(gravity[:, :2]) > cfg.fall_gravity_xy).any(axis=1) | (
            root_pos[:, 2] < cfg.fall_min_pelvis_height
        )
        return BatchState(
            time=self._time.copy(),
            root_pos=root_pos,
            root_quat=root_quat.copy(),
            root_lin_vel=self._qvel[:, :3].copy(),
            root_ang_vel_local=self._qvel[:, 3:6].copy(),
            dof_pos=self._qpos[:, self.qpos_idx],
            dof_vel=self._qvel[:, self.dof_idx],
            projected_gravity=gravity,
            foot_contact=force > 0.0,
            foot_force=force,
            foot_force_xyz=foot_xyz,
            collisions=collisions,
            body_pos=sensors[:, layout.body_pos].reshape(n, -1, 3),
            body_quat=body_quat,
            body_lin_vel=sensors[:, layout.body_lin_vel].reshape(n, -1, 3),
            body_ang_vel=sensors[:, layout.body_ang_vel].reshape(n, -1, 3),
            torque=sensors[:, layout.torque].copy(),
            torso_quat=body_quat[:, self.torso_index].copy(),
            fell=fell,
        )
