"""A ZMP-preview plan of the horizontal centre of mass (linear inverted pendulum).

Over a horizon of ``N`` intervals of ``dt`` with the ZMP ``p`` constant on each, the CoM
obeys ``c'' = w^2 (c - p)`` (``w = sqrt(g / h)``), whose exact discretisation makes every
planned CoM position and velocity linear in the ZMP sequence. One small QP per control
step, from the measured CoM state:

    min  w_c sum |c_k - c_ref,k|^2 + w_p sum |p_k - c_ref,k|^2 + w_dp sum |p_k - p_k-1|^2
         + w_T |xi_N - p_N-1|^2          (xi = c + c'/w, the capture point, at the end)
    s.t. p_k inside the support polygon of the feet standing at step k,
         xi_N inside the last support (the plan ends capturable)

The first interval's ZMP gives the CoM acceleration to ask for now,
``c'' = w^2 (c - p_0)``. The support constraints are soft (daqp's soft rows): a state
that is already past saving still gets the plan that violates them least.
"""

from __future__ import annotations

import numpy as np

from wbc.qp import DAQP_INF, DAQP_SOFT


class ZmpPreview:
    """The plan over ``steps`` intervals of ``dt`` seconds; the cost weights are relative
    to the CoM-tracking term. The pendulum matrices are rebuilt when ``w`` moves by over
    1 %."""

    def __init__(
        self,
        steps: int,
        dt: float,
        com_weight: float = 1.0,
        zmp_weight: float = 1e-3,
        zmp_rate_weight: float = 1e-2,
        capture_weight: float = 10.0,
    ):
        self.N, self.dt = steps, dt
        self.weights = (com_weight, zmp_weight, zmp_rate_weight, capture_weight)
        self._omega = None

    def _matrices(self, omega: float) -> None:
        """Per axis: c_k = Pc x0 + Gc p, c'_k = Pv x0 + Gv p (k = 1..N), x0 = (c, c')."""
        if self._omega is not None and abs(omega - self._omega) < 0.01 * self._omega:
            return  # (1 % of omega is 2 % of the CoM height: well inside the model's error)
        N, dt = self.N, self.dt
        ch, sh = np.cosh(omega * dt), np.sinh(omega * dt)
        A = np.array([[ch, sh / omega], [omega * sh, ch]])
        B = np.array([1.0 - ch, -omega * sh])
        Pc, Pv = np.zeros((N, 2)), np.zeros((N, 2))
        Gc, Gv = np.zeros((N, N)), np.zeros((N, N))
        powers = [np.eye(2)]  # A^0 .. A^N
        for _ in range(N):
            powers.append(A @ powers[-1])
        for k in range(N):  # state after interval k (k + 1 intervals)
            Pc[k], Pv[k] = powers[k + 1][0], powers[k + 1][1]
            for j in range(k + 1):
                col = powers[k - j] @ B
                Gc[k, j], Gv[k, j] = col[0], col[1]
        w_c, w_p, w_dp, w_T = self.weights
        D = np.eye(N) - np.eye(N, k=-1)
        D[0, 0] = 0.0  # no rate cost on the first ZMP (the measured state has none to compare)
        # capture point at the end minus the last ZMP: xi_N - p_N-1 = (Pc + Pv / w) x0 + (Gc + Gv / w) p - e_N p
        g_T = Gc[-1] + Gv[-1] / omega
        g_T[-1] -= 1.0
        H1 = w_c * Gc.T @ Gc + w_p * np.eye(N) + w_dp * D.T @ D + w_T * np.outer(g_T, g_T)
        self._omega = omega
        self._Pc, self._Pv, self._Gc, self._Gv = Pc, Pv, Gc, Gv
        self._g_T, self._P_T = g_T, Pc[-1] + Pv[-1] / omega
        self._xi_T = Gc[-1] + Gv[-1] / omega  # capture point at the end: P_T x0 + xi_T p
        self._H = np.kron(np.eye(2), H1)

    def plan(
        self,
        com: np.ndarray,
        com_vel: np.ndarray,
        omega: float,
        com_ref: np.ndarray,
        supports: list[tuple[np.ndarray, np.ndarray] | None],
    ) -> np.ndarray | None:
        """ZMP plan (N, 2), None where daqp fails. ``com_ref`` (N, 2): the CoM to follow at
        the end of each interval; ``supports[k]``: half-planes (normals, offsets) of the
        support during interval k, or None (no foot down: the ZMP is free)."""
        import daqp

        self._matrices(omega)
        N = self.N
        w_c, w_p, _, w_T = self.weights
        g = np.zeros(2 * N)
        for axis in range(2):
            x0 = np.array([com[axis], com_vel[axis]])
            free = self._Pc @ x0 - com_ref[:, axis]  # c_k - c_ref,k at p = 0
            g_axis = w_c * self._Gc.T @ free - w_p * com_ref[:, axis] + w_T * self._g_T * (self._P_T @ x0)
            g[axis * N : (axis + 1) * N] = g_axis
        steps = [k for k, halfplanes in enumerate(supports) if halfplanes is not None]
        if steps:
            normals = np.vstack([supports[k][0] for k in steps])
            offsets = np.concatenate([supports[k][1] for k in steps])
            column = np.repeat(steps, [len(supports[k][1]) for k in steps])
            last_normals, last_offsets = supports[steps[-1]]
            n_rows = len(offsets)
            A = np.zeros((n_rows + len(last_offsets), 2 * N))
            A[np.arange(n_rows), column] = normals[:, 0]  # p_k inside support k
            A[np.arange(n_rows), N + column] = normals[:, 1]
            # the capture point at the end inside the last support
            A[n_rows:, :N] = np.outer(last_normals[:, 0], self._xi_T)
            A[n_rows:, N:] = np.outer(last_normals[:, 1], self._xi_T)
            free = np.array([self._P_T @ np.array([com[a], com_vel[a]]) for a in range(2)])
            bu = np.concatenate([offsets, last_offsets - last_normals @ free])
        else:
            A, bu = np.zeros((0, 2 * N)), np.zeros(0)
        bl = np.full(len(bu), -DAQP_INF)
        sense = np.full(len(bu), DAQP_SOFT, dtype=np.intc)
        x, _, flag, _ = daqp.solve(self._H, g, A, bu, bl, sense)
        if flag <= 0 or not np.all(np.isfinite(x)):
            return None
        return np.stack([x[:N], x[N:]], axis=1)

    def com_path(self, com: np.ndarray, com_vel: np.ndarray, zmp: np.ndarray) -> np.ndarray:
        """The CoM (N, 2) at the end of each interval under a ZMP plan, from the state the
        last ``plan`` call used the pendulum frequency of."""
        return np.stack(
            [self._Pc @ np.array([com[a], com_vel[a]]) + self._Gc @ zmp[:, a] for a in range(2)], axis=1
        )
