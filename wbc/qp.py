"""Assemble the tasks and constraints into one QP and solve it.

``min_x 1/2 x^T H x + g^T x  s.t.  A x = b,  l <= C x <= u,  lb <= x <= ub``. The default
backend is ProxQP dense, created once and warm-started from the previous solution every
control step; any qpsolvers backend (daqp, osqp, quadprog, ...) can be named instead.
daqp is called through its own API (about 1.5x faster than through qpsolvers, with the
same solutions: ``python -m benchmarks.qp_floor``); the others through qpsolvers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
