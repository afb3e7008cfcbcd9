"""Assemble the tasks and constraints into one QP (``WholeBodyQP``) and solve it (``QPSolver``).

``min_x 1/2 x^T H x + g^T x  s.t.  A x = b,  l <= C x <= u,  lb <= x <= ub`` over
``x = [qdd (nv), f (feet x 4 corners x 3)]`` (``wbc.constraints`` has the rows). The default
backend is ProxQP dense, created once and warm-started from the previous solution every
control step; any qpsolvers backend (daqp, osqp, quadprog, ...) can be named instead.
daqp is called through its own API (about 1.5x faster than through qpsolvers, with the
same solutions: ``python -m benchmarks.qp_floor``); the others through qpsolvers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot import support
from robot.config import GRAVITY
from robot.model import RobotModel, as_slice
from wbc import constraints as cons
from wbc.config import QPConfig
from wbc.dynamics import DynamicsState
from wbc.feet import Feet
from wbc.tasks import Task

INF = 1e20
DAQP_INF = 1e30  # daqp's infinity
DAQP_EQUALITY = 5  # daqp's sense flag of an equality row
DAQP_SOFT = 8  # daqp's sense flag of a soft row


@dataclass
class QPProblem:
    H: np.ndarray
    g: np.ndarray
    A: np.ndarray
    b: np.ndarray
    C: np.ndarray
    l: np.ndarray  # noqa: E741
    u: np.ndarray
    lb: np.ndarray
    ub: np.ndarray

    @classmethod
    def zeros(cls, n: int, n_eq: int, n_in: int) -> QPProblem:
        return cls(
            H=np.zeros((n, n)),
            g=np.zeros(n),
            A=np.zeros((n_eq, n)),
            b=np.zeros(n_eq),
            C=np.zeros((n_in, n)),
            l=np.full(n_in, -INF),
            u=np.full(n_in, INF),
            lb=np.full(n, -INF),
            ub=np.full(n, INF),
        )


@dataclass
class QPResult:
    x: np.ndarray | None
    ok: bool
    status: str
    iterations: int = 0


def import_qpsolvers():
    """qpsolvers, imported after proxsuite's build is chosen (it imports proxsuite itself:
    ``robot.proxsuite_build``)."""
    from robot.proxsuite_build import load_proxqp

    load_proxqp()
    import qpsolvers

    return qpsolvers


class QPSolver:
    """A solver object reused across control steps (dimensions fixed at construction)."""

    def __init__(self, n: int, n_eq: int, n_in: int, backend: str = "proxqp", eps: float = 1e-5):
        self.n, self.n_eq, self.n_in = n, n_eq, n_in
        self.backend = backend
        self.eps = eps
        self._proxqp = None
        self._initialised = False
        self._last: np.ndarray | None = None
        if backend == "proxqp":
            from robot.proxsuite_build import load_proxqp

            proxqp = load_proxqp()
            self._proxqp_mod = proxqp
            qp = proxqp.dense.QP(n, n_eq, n_in, True)
            qp.settings.eps_abs = eps
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = 300  # successful solves take 2-40; bounds the cost of a failing one
            qp.settings.verbose = False
            # Warm start from the previous primal solution. (WARM_START_WITH_PREVIOUS_RESULT,
            # which also reuses the duals, reported false primal infeasibility after
            # contact switches in 1-4 % of steps; the primal-only warm start none.)
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START
            self._proxqp = qp
        elif backend == "daqp":
            import daqp

            self._daqp = daqp
            # bounds first (daqp's simple bounds), then the equality rows, then C's rows
            self._daqp_rows = np.zeros((n_eq + n_in, n))
            self._daqp_upper = np.zeros(n + n_eq + n_in)
            self._daqp_lower = np.zeros(n + n_eq + n_in)
            self._daqp_sense = np.zeros(n + n_eq + n_in, dtype=np.intc)
            self._daqp_sense[n : n + n_eq] = DAQP_EQUALITY
        else:
            qpsolvers = import_qpsolvers()
            if backend not in qpsolvers.available_solvers:
                raise ValueError(
                    f"QP backend {backend!r} not installed; available: {qpsolvers.available_solvers}"
                )

    def solve(self, p: QPProblem) -> QPResult:
        if self._proxqp is not None:
            return self._solve_proxqp(p)
        if self.backend == "daqp":
            return self._solve_daqp(p)
        return self._solve_qpsolvers(p)

    def _solve_proxqp(self, p: QPProblem) -> QPResult:
        qp = self._proxqp
        if not self._initialised:
            qp.init(p.H, p.g, p.A, p.b, p.C, p.l, p.u, p.lb, p.ub)
            self._initialised = True
        else:
            # Re-equilibrating (Ruiz) every step costs ~370 us of a ~500 us solve here; the
            # scaling of the first problem serves the following ones, and a failure triggers
            # a cold restart that recomputes it.
            qp.update(p.H, p.g, p.A, p.b, p.C, p.l, p.u, p.lb, p.ub, update_preconditioner=False)
        if self._last is not None:
            qp.solve(self._last, None, None)
        else:
            qp.solve()
        status = qp.results.info.status
        ok = status == self._proxqp_mod.QPSolverOutput.PROXQP_SOLVED and np.all(np.isfinite(qp.results.x))
        x = qp.results.x.copy() if ok else None
        self._last = x
        return QPResult(x, bool(ok), str(status), int(qp.results.info.iter))

    def reset_warm_start(self) -> None:
        self._initialised = False
        self._last = None

    def _solve_daqp(self, p: QPProblem) -> QPResult:
        n, n_eq = self.n, self.n_eq
        rows, upper, lower = self._daqp_rows, self._daqp_upper, self._daqp_lower
        rows[:n_eq], rows[n_eq:] = p.A, p.C
        upper[:n], upper[n : n + n_eq], upper[n + n_eq :] = p.ub, p.b, p.u
        lower[:n], lower[n : n + n_eq], lower[n + n_eq :] = p.lb, p.b, p.l
        upper[upper >= INF / 2] = DAQP_INF
        lower[lower <= -INF / 2] = -DAQP_INF
        kwargs = {} if self._last is None else {"primal_start": self._last}
        # a fresh sense array each solve: the warm start is the primal point only
        x, _, exitflag, info = self._daqp.solve(
            p.H, p.g, rows, upper, lower, self._daqp_sense.copy(), **kwargs
        )
        ok = exitflag > 0 and np.all(np.isfinite(x))
        self._last = x if ok else None
        return QPResult(x if ok else None, bool(ok), f"daqp exitflag {exitflag}", int(info["iterations"]))

    def _solve_qpsolvers(self, p: QPProblem) -> QPResult:
        qpsolvers = import_qpsolvers()

        finite_u, finite_l = p.u < INF / 2, p.l > -INF / 2
        G = np.vstack([p.C[finite_u], -p.C[finite_l]])
        h = np.concatenate([p.u[finite_u], -p.l[finite_l]])
        lb = np.where(p.lb > -INF / 2, p.lb, -np.inf)
        ub = np.where(p.ub < INF / 2, p.ub, np.inf)
        kwargs = {"eps_abs": self.eps} if self.backend == "osqp" else {}
        x = qpsolvers.solve_qp(
            p.H, p.g, G, h, p.A, p.b, lb, ub, solver=self.backend, initvals=self._last, **kwargs
        )
        ok = x is not None and np.all(np.isfinite(x))
        self._last = x if ok else None
        return QPResult(x if ok else None, bool(ok), "solved" if ok else "failed")


class WholeBodyQP:
    """The QP of one control step, written into arrays allocated once: the tasks' least
    squares in H and g, the floating-base dynamics and the standing feet's contact rows in
    A x = b, the friction pyramids (constant) and torque limits in C, joint-acceleration
    and corner-force bounds in lb, ub."""

    def __init__(self, robot: RobotModel, feet: Feet, config: QPConfig):
        self.robot, self.feet, self.config = robot, feet, config
        self.nv = robot.model.nv
        self.num_dof = robot.config.num_dof
        self.jv, self.jq = as_slice(robot.idx_v), as_slice(robot.idx_q)
        self.nf = len(feet) * cons.CORNERS_PER_FOOT * 3
        self.n = self.nv + self.nf
        self.n_eq = 6 + 6 * len(feet)
        self.n_friction = len(feet) * cons.CORNERS_PER_FOOT * 4
        self.n_in = self.n_friction + self.num_dof
        self.problem = QPProblem.zeros(self.n, self.n_eq, self.n_in)
        pyramid = cons.friction_pyramid(config.contacts.mu)
        for corner in range(self.nf // 3):  # constant friction block: 4 rows per corner force
            self.problem.C[4 * corner : 4 * corner + 4, self.nv + 3 * corner : self.nv + 3 * corner + 3] = (
                pyramid
            )
        diag_f = np.arange(self.nv, self.n)
        self.problem.H[diag_f, diag_f] = config.solver.force_regularisation
        tangential = diag_f[(diag_f - self.nv) % 3 != 2]
        self.problem.H[tangential, tangential] += config.solver.tangential_force_weight
        self._H_ff_constant = self.problem.H[self.nv :, self.nv :].copy()
        self._wrench_written = False
        # the planned-wrench cost per foot: force in units of the robot's weight, moment in
        # units of its weight on a 0.1 m arm
        weight = robot.mass * GRAVITY
        self._wrench_scale = config.tasks.wrench_weight / np.repeat([weight, 0.1 * weight], 3) ** 2
        self._H_qq = self.problem.H[: self.nv, : self.nv]  # views the assembly writes into
        self._H_qq_diagonal = self.problem.H.reshape(-1)[:: self.n + 1][: self.nv]
        self._g_q = self.problem.g[: self.nv]
        self.contact_jacobian = np.zeros((self.nf, self.nv))  # of every corner; zero for a swing foot
        self.effort = robot.config.effort_limit

    def assemble(
        self,
        dyn: DynamicsState,
        tasks: list[Task],
        levels: np.ndarray,
        dt: float,
        relaxation: str = "",
        wrench: np.ndarray | None = None,
    ) -> QPProblem:
        """The QP at ``dyn`` with force bounds ``levels`` per foot; ``relaxation``
        "no_joint_limits" drops the joint-limit acceleration bounds, "relaxed" also the
        torque limits and friction pyramids. ``wrench`` (feet, 6): a planned force and
        moment about each foot frame's origin (world axes) that a standing foot's corner
        forces are drawn towards (``TaskConfig.wrench_weight``)."""
        p, nv, feet = self.problem, self.nv, self.feet
        solver, contacts = self.config.solver, self.config.contacts
        relaxed = relaxation == "relaxed"
        rows, targets = [], []
        for task in tasks:
            if task.active:
                jac, a_star = task.objective(dyn)
                w = np.sqrt(task.weight)
                rows.append(w * jac)
                targets.append(w * a_star)
        jac_all, a_all = np.vstack(rows), np.concatenate(targets)
        np.matmul(jac_all.T, jac_all, out=self._H_qq)
        self._H_qq_diagonal += solver.qdd_regularisation
        np.matmul(jac_all.T, -a_all, out=self._g_q)

        mass, nle = dyn.mass_matrix, dyn.nle
        p.A[:, :] = 0.0
        p.b[:] = 0.0
        p.A[:6, :nv] = mass[:6]
        p.b[:6] = -nle[:6]
        jc_all = self.contact_jacobian
        jc_all[:] = 0.0
        corner_active = np.zeros((len(feet), cons.CORNERS_PER_FOOT), dtype=bool)
        per_foot = cons.CORNERS_PER_FOOT * 3
        for i, frame_id in enumerate(feet.frames):
            if levels[i] <= 0.0:
                continue
            # a tilted stance foot (heel or toe roll) carries load only on corners near the floor
            on_floor = feet.corner_heights(dyn, i) < contacts.touchdown_height
            corner_active[i] = on_floor if on_floor.any() else True
            jc_all[i * per_foot : (i + 1) * per_foot] = cons.contact_jacobian(dyn, frame_id, feet.corners[i])
            rows_i = slice(6 + 6 * i, 12 + 6 * i)
            p.A[rows_i, :nv] = dyn.frame_jacobian(frame_id)
            p.b[rows_i] = -dyn.frame_drift(frame_id) - contacts.contact_kd * dyn.frame_velocity(frame_id)
        p.A[:6, nv:] = -jc_all[:, :6].T
        if wrench is not None and self._wrench_scale.any():
            self._wrench_cost(dyn, levels, wrench)
        elif self._wrench_written:  # the last step's wrench cost out again
            p.H[nv:, nv:], p.g[nv:], self._wrench_written = self._H_ff_constant, 0.0, False

        # bounds: joint accelerations from position/velocity limits; corner forces
        idx_v = self.jv
        cfg = self.robot.config
        lb, ub = cons.joint_acceleration_bounds(
            dyn.q[self.jq],
            dyn.v[idx_v],
            cfg.dof_lower,
            cfg.dof_upper,
            cfg.velocity_limit,
            dt,
            horizon=solver.limit_horizon,
        )
        if relaxation:
            lb, ub = -INF, INF
        p.lb[idx_v], p.ub[idx_v] = lb, ub
        active = corner_active.ravel()
        fz_max = np.repeat(levels, cons.CORNERS_PER_FOOT) * contacts.max_normal_force
        force_lb = p.lb[nv:].reshape(-1, 3)
        force_ub = p.ub[nv:].reshape(-1, 3)
        force_lb[:, :2] = np.where(active[:, None], -INF, 0.0)
        force_ub[:, :2] = np.where(active[:, None], INF, 0.0)
        force_lb[:, 2] = 0.0
        force_ub[:, 2] = np.where(active, fz_max, 0.0)
        # friction pyramid rows are constant (set once); a zero force satisfies them trivially
        p.u[: self.n_friction] = INF if relaxed else 0.0
        # torque rows: tau = M[j] qdd + h[j] - Jc[:, j]^T f
        t_rows = slice(self.n_friction, self.n_friction + self.num_dof)
        p.C[t_rows, :nv] = mass[idx_v]
        p.C[t_rows, nv:] = -jc_all[:, idx_v].T
        p.l[t_rows] = -INF if relaxed else -self.effort - nle[idx_v]
        p.u[t_rows] = INF if relaxed else self.effort - nle[idx_v]
        return p

    def _wrench_cost(self, dyn: DynamicsState, levels: np.ndarray, wrench: np.ndarray) -> None:
        """``sum_i |W_i f_i - w_i|^2_D`` over the standing feet, ``W_i`` the corner forces'
        wrench about the foot frame's origin, written into the force block of H and g."""
        p, nv, per_foot = self.problem, self.nv, cons.CORNERS_PER_FOOT * 3
        p.H[nv:, nv:] = self._H_ff_constant
        p.g[nv:] = 0.0
        self._wrench_written = True
        for i, frame_id in enumerate(self.feet.frames):
            if levels[i] <= 0.0:
                continue
            W = support.wrench_map(self.feet.corner_positions(dyn, i), dyn.frame_position(frame_id))
            WD = W.T * self._wrench_scale
            cols = slice(nv + per_foot * i, nv + per_foot * (i + 1))
            p.H[cols, cols] += WD @ W
            p.g[cols] = -WD @ wrench[i]

    def torque(self, dyn: DynamicsState, qdd: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """The joint torques (unclipped) that realise ``qdd`` with corner ``forces`` at the
        last assembled contact set."""
        idx_v = self.jv
        return dyn.mass_matrix[idx_v] @ qdd + dyn.nle[idx_v] - self.contact_jacobian[:, idx_v].T @ forces
