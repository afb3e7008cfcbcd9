"""The whole-body QP controller (``--controller qp``): task-space inverse dynamics.

Per control step: Pinocchio terms at the measured state, the contact schedule
(``wbc.schedule``), the tasks' targets (``wbc.targets``, the CoM's from ``wbc.balance``),
and one QP over joint accelerations and sole-corner forces (``wbc.qp``), solved by a
warm-started ProxQP. The command is the QP's joint torque as feed-forward plus a joint
impedance around the state the QP predicts for the middle of the control period, so the
motor law keeps correcting at the physics rate.

Failure handling: when ProxQP fails it is solved again from a cold start, then by daqp
(ProxQP reports false primal infeasibility on some problems that daqp solves). When the
QP itself has no solution, it is solved again without the joint-limit acceleration bounds
(MuJoCo's joint stops still hold the joints), then also with torque limits and friction
relaxed; when that fails too, the command is a PD hold of the reference. Every stage is
counted in ``stats``; the torque sent is always finite and inside the effort limits.
"""

from __future__ import annotations

import time

import numpy as np

from motion.format import RobotMotion
from robot.model import RobotModel
from sim.command import Command, State
from wbc import constraints as cons
from wbc.balance import Balance
from wbc.config import QPConfig
from wbc.dynamics import DynamicsState, state_to_pinocchio
from wbc.feet import Feet
from wbc.qp import QPSolver, WholeBodyQP
from wbc.reference import reference_from_motion
from wbc.schedule import ContactSchedule
from wbc.targets import TrackingTasks

STATS = (
    "steps",
    "liftoff_delay_steps",
    "com_projected_steps",
    "cold_restarts",
    "backup_solves",
    "qp_failures",
    "fallback_no_joint_limits",
    "fallback_relaxed",
    "fallback_pd",
    "mpc_failures",
)


class QPController:
    name = "qp"

    def __init__(self, config: QPConfig | None = None, robot: RobotModel | None = None):
        self.config = c = config or QPConfig()
        self.robot = robot or RobotModel()
        self.feet = Feet(self.robot, c.contacts.sole_margin)
        self.qp = WholeBodyQP(self.robot, self.feet, c)
        self.tasks = TrackingTasks(self.robot, self.feet, c.tasks, self.qp.jv, self.qp.jq)
        self.dyn = DynamicsState(self.robot, frames=tuple(self.tasks.frames))
        self.schedule = ContactSchedule(c.schedule, c.contacts, self.feet, c.balance.support_margin)
        self.balance = Balance(c, self.feet)
        qp = self.qp
        self.solver = QPSolver(qp.n, qp.n_eq, qp.n_in, c.solver.backend)
        self.backup_solver = None
        if c.solver.backend == "proxqp" and c.solver.backup_backend:
            self.backup_solver = QPSolver(qp.n, qp.n_eq, qp.n_in, c.solver.backup_backend)
        cfg = self.robot.config
        self.kp_imp, self.kd_imp = cfg.kp * c.tasks.impedance_scale, cfg.kd * c.tasks.impedance_scale
        self.effort = cfg.effort_limit
        self.stats: dict = {}
        self.last_forces = np.zeros((len(self.feet), cons.CORNERS_PER_FOOT, 3))
        self.last_qdd = np.zeros(qp.nv)
        self.last_tau = np.zeros(qp.num_dof)
        self.last_tau_unclipped = np.zeros(qp.num_dof)
        self.last_levels = np.zeros(len(self.feet))
        self.last_dyn: DynamicsState | None = None
        self._wrench: np.ndarray | None = None  # this step's planned contact wrench, if the motion has one

    def reset(self, motion: RobotMotion, state: State, start_frame: int = 0) -> None:
        """Start tracking ``motion`` at ``start_frame`` (``act``'s ``t`` stays the clip time).
        The reference terms are computed once per motion and reused by later resets."""
        if getattr(self, "motion", None) is not motion:
            self.motion, self.dt = motion, motion.dt
            self.ref = reference_from_motion(self.robot, motion, self.tasks.frames)
            self.tasks.prepare(self.ref)
            self.schedule.plan(motion, self.ref, self.robot)
            self.balance.prepare(self.ref, self.schedule.reference_stance)
        self.stats = dict.fromkeys(STATS, 0)
        self.stats["skipped_swings"] = len(self.schedule.skipped_swings)
        self.schedule.reset(start_frame, self.dt, self.stats)
        self.balance.reset(self.dt, self.stats)
        self.last_levels, self.last_dyn = np.zeros(len(self.feet)), None
        self.solver.reset_warm_start()
        self.timings: dict[str, list[float]] = {"pinocchio": [], "assemble": [], "solve": []}

    def act(self, state: State, t: float) -> Command:
        k = int(round(t / self.dt))
        t0 = time.perf_counter()
        dyn = self.dyn.compute(*state_to_pinocchio(self.robot, state))
        t1 = time.perf_counter()
        levels = self.schedule.levels(state, k, dyn)
        self.last_levels, self.last_dyn = levels, dyn
        self.tasks.update(k, levels, dyn, self.balance, self.schedule.stance, self.schedule.stepping)
        wrench = None if self.ref.wrench is None else self.ref.wrench[min(k, len(self.ref.wrench) - 1)]
        self._wrench = wrench
        problem = self.qp.assemble(dyn, self.tasks.all, levels, self.dt, wrench=wrench)
        t2 = time.perf_counter()
        result = self.solver.solve(problem)
        t3 = time.perf_counter()
        self.stats["steps"] += 1
        if self.config.solver.timing:
            for key, seconds in zip(self.timings, (t1 - t0, t2 - t1, t3 - t2), strict=True):
                self.timings[key].append(seconds)
        result = self._recover(result, dyn, levels)
        if result is None:
            return self._pd_hold(k)
        qdd, forces = result.x[: self.qp.nv], result.x[self.qp.nv :]
        tau = self.qp.torque(dyn, qdd, forces)
        if not np.all(np.isfinite(tau)):
            self.stats["fallback_pd"] += 1
            return self._pd_hold(k)
        self.last_qdd, self.last_tau_unclipped = qdd, tau
        self.last_tau = np.clip(tau, -self.effort, self.effort)
        self.last_forces = forces.reshape(len(self.feet), cons.CORNERS_PER_FOOT, 3)
        # joint impedance around the QP's prediction for the middle of the control period
        dt, qdd_j = self.dt, qdd[self.qp.jv]
        q_mid = state.dof_pos + state.dof_vel * dt / 2 + qdd_j * dt**2 / 8
        dq_mid = state.dof_vel + qdd_j * dt / 2
        return Command(q=q_mid, dq=dq_mid, kp=self.kp_imp, kd=self.kd_imp, tau=self.last_tau.copy())

    def _recover(self, result, dyn: DynamicsState, levels: np.ndarray):
        """The fallback chain (module docstring); None where every stage failed."""
        if not result.ok:
            # ProxQP's warm start can report a false infeasibility after the contact set
            # changes: solve the same problem again from a cold start first.
            self.solver.reset_warm_start()
            result = self.solver.solve(self.qp.problem)
            self.stats["cold_restarts"] += 1
        if not result.ok and self.backup_solver is not None:
            result = self.backup_solver.solve(self.qp.problem)
            self.stats["backup_solves"] += int(result.ok)
        if not result.ok:
            self.stats["qp_failures"] += 1
            for relaxation in ("no_joint_limits", "relaxed"):
                self.solver.reset_warm_start()
                result = self.solver.solve(
                    self.qp.assemble(
                        dyn, self.tasks.all, levels, self.dt, relaxation=relaxation, wrench=self._wrench
                    )
                )
                if result.ok:
                    self.stats[f"fallback_{relaxation}"] += 1
                    break
            self.solver.reset_warm_start()
        if not result.ok:
            self.stats["fallback_pd"] += 1
            return None
        return result

    def _pd_hold(self, k: int) -> Command:
        cfg = self.robot.config
        k = min(k + 1, len(self.ref.q) - 1)
        return Command.position(self.ref.q[k][self.robot.idx_q].copy(), cfg.kp, cfg.kd)

    def timing_summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for key, values in self.timings.items():
            if values:
                arr = 1e6 * np.array(values)
                out[key] = {"median_us": float(np.median(arr)), "p90_us": float(np.percentile(arr, 90))}
        return out
