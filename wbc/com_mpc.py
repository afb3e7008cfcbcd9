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

from robot import support
from wbc.config import PlanConfig
from wbc.dynamics import DynamicsState
from wbc.feet import Feet, pendulum_omega
from wbc.qp import DAQP_INF, DAQP_SOFT
from wbc.reference import Reference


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
        self._layout: tuple = ()
        self._lower, self._sense = np.zeros(0), np.zeros(0, dtype=np.intc)

    def _matrices(self, omega: float) -> None:
        """Per axis: c_k = Pc x0 + Gc p, c'_k = Pv x0 + Gv p (k = 1..N), x0 = (c, c')."""
        if self._omega is not None and abs(omega - self._omega) < 0.01 * self._omega:
            return  # (1 % of omega is 2 % of the CoM height: well inside the model's error)
        N, dt = self.N, self.dt
        ch, sh = np.cosh(omega * dt), np.sinh(omega * dt)
        A = np.array([[ch, sh / omega], [omega * sh, ch]])
        B = np.array([1.0 - ch, -omega * sh])
        powers = [np.eye(2)]  # A^0 .. A^N
        for _ in range(N):
            powers.append(A @ powers[-1])
        # the state after interval k (k + 1 intervals): x0's part A^(k+1) x0, and p_j's
        # A^(k-j) B p_j for j <= k (lower-triangular Toeplitz)
        Pc = np.array([power[0] for power in powers[1:]])
        Pv = np.array([power[1] for power in powers[1:]])
        responses = np.array([power @ B for power in powers[:N]])  # A^m B
        lag = np.subtract.outer(np.arange(N), np.arange(N))
        Gc = np.where(lag >= 0, responses[np.maximum(lag, 0), 0], 0.0)
        Gv = np.where(lag >= 0, responses[np.maximum(lag, 0), 1], 0.0)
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
            normals = np.concatenate([supports[k][0] for k in steps])
            offsets = np.concatenate([supports[k][1] for k in steps])
            last_normals, last_offsets = supports[steps[-1]]
            n_rows = len(offsets)
            A = np.zeros((n_rows + len(last_offsets), 2 * N))
            # p_k inside support k: row r holds its edge's normal in the columns of p_k's x
            # and y (the index arrays depend only on the rows per interval, which repeat)
            layout = tuple(len(planes[1]) if planes is not None else 0 for planes in supports)
            if layout != self._layout:
                column = np.repeat(np.arange(N), layout)
                self._layout, self._entries = layout, (np.arange(n_rows), column, N + column)
            rows, x_column, y_column = self._entries
            A[rows, x_column] = normals[:, 0]
            A[rows, y_column] = normals[:, 1]
            # the capture point at the end inside the last support
            A[n_rows:, :N] = np.outer(last_normals[:, 0], self._xi_T)
            A[n_rows:, N:] = np.outer(last_normals[:, 1], self._xi_T)
            free = np.array([self._P_T @ np.array([com[a], com_vel[a]]) for a in range(2)])
            bu = np.concatenate([offsets, last_offsets - last_normals @ free])
        else:
            A, bu = np.zeros((0, 2 * N)), np.zeros(0)
        if len(bu) != len(self._lower):  # every row soft, unbounded below
            self._lower = np.full(len(bu), -DAQP_INF)
            self._sense = np.full(len(bu), DAQP_SOFT, dtype=np.intc)
        x, _, flag, _ = daqp.solve(self._H, g, A, bu, self._lower, self._sense.copy())
        if flag <= 0 or not np.all(np.isfinite(x)):
            return None
        return x.reshape(2, N).T

    def com_path(self, com: np.ndarray, com_vel: np.ndarray, zmp: np.ndarray) -> np.ndarray:
        """The CoM (N, 2) at the end of each interval under a ZMP plan, from the state the
        last ``plan`` call used the pendulum frequency of."""
        return np.stack(
            [self._Pc @ np.array([com[a], com_vel[a]]) + self._Gc @ zmp[:, a] for a in range(2)], axis=1
        )


class ComPlanner:
    """The QP's use of the plan (``PlanConfig.com_mpc``): the supports over the horizon are
    the robot's feet where they stand until the schedule lifts them, and the reference's
    (anchored) where they land; the reference CoM planned towards is kept
    ``mpc_ref_margin`` inside each. The CoM task then asks for the plan's first
    acceleration."""

    def __init__(self, config: PlanConfig, touchdown_height: float, feet: Feet):
        self.config, self.touchdown_height, self.feet = config, touchdown_height, feet
        self.mpc = ZmpPreview(
            max(int(round(config.mpc_horizon / config.mpc_dt)), 1),
            config.mpc_dt,
            zmp_weight=config.mpc_zmp_weight,
            zmp_rate_weight=config.mpc_zmp_rate_weight,
            capture_weight=config.mpc_capture_weight,
        )

    def prepare(self, ref: Reference) -> None:
        """The reference's sole corners (T, feet, corners, 2), once per motion."""
        self.ref = ref
        self.ref_corners = np.stack(
            [
                support.world_corners(self.feet.corners[i], pos, rot)[..., :2]
                for i, (pos, rot) in enumerate(ref.frames[f][:2] for f in self.feet.frames)
            ],
            axis=1,
        )

    def reset(self, dt: float, stats: dict) -> None:
        stride = self.config.mpc_dt / dt  # frame offsets of the plan's interval boundaries
        self.offsets = np.array([int(round(j * stride)) for j in range(self.mpc.N + 1)])
        self._hulls: dict[bytes, tuple] = {}
        self.stats = stats

    def plan(
        self, k: int, levels: np.ndarray, target, dyn: DynamicsState, stance: np.ndarray, anchor: np.ndarray
    ) -> bool:
        """Set the CoM task's horizontal target from the plan; False where it failed."""
        cfg, mpc, feet = self.config, self.mpc, self.feet
        last = len(stance) - 1
        offset = target.pos[:2] - self.ref.com[k, :2]  # the centring's shift, kept over the horizon
        starts = np.minimum(k + self.offsets[:-1], last)  # each interval's first frame
        com_ref = self.ref.com[np.minimum(k + self.offsets[1:], last), :2] + offset
        now, heights = [], []  # the corners the QP can load: on the floor (a rolled foot keeps its edge)
        for i in range(len(feet)):
            height = feet.corner_heights(dyn, i)
            on_floor = height < self.touchdown_height
            now.append(feet.corner_positions(dyn, i)[on_floor if on_floor.any() else slice(None), :2])
            heights.append(height.min())
        down = tuple(i for i in range(len(feet)) if levels[i] > 0.0)
        # a standing foot stays (where the robot's foot is) until the schedule first lifts it
        ahead = stance[k : starts[-1] + 1] < 0.5
        lifts = np.where(ahead.any(axis=0), k + np.argmax(ahead, axis=0), last + 1)
        scheduled = (stance[starts] >= 0.5).tolist()
        stays = ((starts[:, None] < lifts) & (levels > 0.0)).tolist()
        start_list = starts.tolist()
        first = tuple([("now", i) for i in down])
        steps_of = {first: [0]}  # the intervals of each distinct support, in order of appearance
        foot_range = range(len(feet))
        for j in range(1, mpc.N):
            stay, scheduled_j, start = stays[j], scheduled[j], start_list[j]
            sources = tuple(
                [("now", i) if stay[i] else ("ref", i, start) for i in foot_range if scheduled_j[i]]
            )
            # a flight phase of the reference: the robot stays on its feet
            steps_of.setdefault(sources or first, []).append(j)
        supports: list = [None] * mpc.N
        # the 0.1 mm key of a corner set below (the robot's own feet asked once per step)
        now_keys = [np.round(corners, 4).tobytes() for corners in now]
        for sources, steps in steps_of.items():  # one hull per distinct support of the plan
            if not sources:
                continue
            corners = [
                now[src[1]] if src[0] == "now" else self.ref_corners[src[2], src[1]] + anchor
                for src in sources
            ]
            # standing feet barely move between steps: reuse hulls of corners equal to 0.1 mm
            key = b"".join(
                now_keys[src[1]] if src[0] == "now" else np.round(points, 4).tobytes()
                for src, points in zip(sources, corners, strict=True)
            )
            if key not in self._hulls:
                if len(self._hulls) > 512:
                    self._hulls.clear()
                hull = support.support_polygon(corners, cfg.mpc_margin)
                inner = support.shrink(hull, cfg.mpc_ref_margin) if cfg.mpc_ref_margin > 0 else hull
                self._hulls[key] = (support.halfplanes(hull), inner, support.halfplanes(inner))
            planes, inner, inner_planes = self._hulls[key]
            for j in steps:
                supports[j] = planes
            if inner_planes is None:
                outside = steps
            else:
                inside = (inner_planes[0] @ com_ref[steps].T <= inner_planes[1][:, None]).all(axis=0)
                outside = [j for j, ok in zip(steps, inside.tolist(), strict=True) if not ok]
            if outside:
                com_ref[outside] = support.project_many(com_ref[outside], inner)
        omega = pendulum_omega(float(dyn.com[2]) - (min(heights[i] for i in down) if down else 0.0))
        plan = mpc.plan(dyn.com[:2], dyn.com_vel[:2], omega, com_ref, supports)
        if plan is None:
            self.stats["mpc_failures"] += 1
            return False
        zmp = plan[0]
        target.pos[:2] = dyn.com[:2]
        target.vel[:2] = dyn.com_vel[:2]
        target.acc[:2] = omega**2 * (dyn.com[:2] - zmp)
        return True
