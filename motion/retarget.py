"""Retargeting human joint positions to the 23-DoF G1 by per-frame differential IK.

Per frame, a warm-started ProxQP solves (a few Gauss-Newton iterations)

    min_dq  sum_b w_b || p_b(q) + J_b dq - s * x_b ||^2 + lambda ||dq||^2 + mu ||q + dq - q_prev||^2
    s.t.    q_min <= q_joints + dq_joints <= q_max

over the full configuration (free-flyer + 23 joints): ``p_b`` is the position of robot
frame ``b`` (``assets/retarget.toml``), ``x_b`` the human joint mapped to it, ``s`` the
human-to-robot scale (leg-length ratio by default), ``mu`` a smoothness weight towards the
previous frame's solution. The residual per frame is reported.
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from motion.format import RobotMotion
from robot.config import assets_dir
from robot.model import RobotModel, default_robot
from robot.proxsuite_build import load_proxqp


@functools.cache
def retarget_table() -> dict:
    return tomllib.loads((assets_dir() / "retarget.toml").read_text())


@functools.cache
def skeletons() -> dict[str, dict[str, str]]:
    """Skeleton name -> {anatomical role: joint name} (``assets/skeletons.toml``)."""
    return tomllib.loads((assets_dir() / "skeletons.toml").read_text())


@dataclass
class RetargetConfig:
    skeleton: str | None = (
        "cmu"  # a table of assets/skeletons.toml, or None: the targets are named by robot frame
    )
    scale: float | None = None  # None: robot leg length / human leg length
    iterations: int = 4
    damping: float = 1e-4
    smoothness: float = 1e-2
    first_frame_iterations: int = 60
    locked_foot_weight: float = 20.0  # weight multiplier of a standing foot's targets
    hard_foot_lock: bool = False  # standing feet stay exactly where they landed (IK equality rows)
    # iterations of the locked IK step: a reachable lock solves in 1-3, and an unreachable
    # one (feet locked beyond the legs' reach) falls back to the soft step after these
    lock_max_iter: int = 100
    weights: dict[str, float] = field(default_factory=dict)  # overrides of assets/retarget.toml


@dataclass
class RetargetResult:
    motion: RobotMotion
    residual_mm: np.ndarray  # (T,) weighted-mean position error per frame [mm]
    scale: float


def _leg_length(points: dict[str, np.ndarray], hip: str, knee: str, ankle: str) -> float:
    return float(
        np.linalg.norm(points[hip] - points[knee], axis=-1).mean()
        + np.linalg.norm(points[knee] - points[ankle], axis=-1).mean()
    )


class Retargeter:
    def __init__(self, config: RetargetConfig | None = None, robot: RobotModel | None = None):
        self.config = config or RetargetConfig()
        self.robot = robot or default_robot()
        table = retarget_table()
        weights = {**table["weights"], **self.config.weights}
        self.frames = list(weights)
        # a target is a robot frame, or a point fixed in one ([points] of retarget.toml)
        points = table.get("points", {})
        self.frame_ids = [self.robot.frame_id(points[f]["frame"] if f in points else f) for f in self.frames]
        self.offsets = np.array(
            [points[f]["offset"] if f in points else [0.0, 0.0, 0.0] for f in self.frames]
        )
        self.weights = np.array([weights[f] for f in self.frames])
        if self.config.skeleton:
            if self.config.skeleton not in skeletons():
                raise KeyError(f"unknown skeleton {self.config.skeleton!r}; known: {sorted(skeletons())}")
            names = skeletons()[self.config.skeleton]
            self.mapping = {frame: names[table["roles"][frame]] for frame in self.frames}
        else:
            self.mapping = {f: f for f in self.frames}
        self.model = self.robot.model
        self.data = self.model.createData()
        nv = self.model.nv
        self._proxqp = load_proxqp()
        self.qp = self._proxqp.dense.QP(nv, 0, 0, True)
        self.qp.settings.eps_abs = 1e-8
        self.qp.settings.verbose = False
        self._qp_ready = False
        self._eq_qps: dict[int, object] = {}  # ProxQP dense solvers by equality count

    def robot_leg_length(self) -> float:
        q = self.robot.configuration(np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(self.robot.num_dof))
        pin.framesForwardKinematics(self.model, self.data, q)
        p = {f: self.data.oMf[self.robot.frame_id(f)].translation for f in
             ("left_hip_roll_link", "left_knee_link", "left_ankle_roll_link")}  # fmt: skip
        return _leg_length(p, "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link")

    def targets(self, joints: dict[str, np.ndarray]) -> tuple[np.ndarray, float]:
        """Scaled target positions (T, B, 3) for the robot frames, and the scale used."""
        missing = [h for h in self.mapping.values() if h not in joints]
        if missing:
            raise KeyError(f"human motion lacks joints {missing} needed by skeleton '{self.config.skeleton}'")
        human = {robot: joints[name] for robot, name in self.mapping.items()}
        scale = self.config.scale
        if scale is None:
            human_leg = 0.5 * (
                _leg_length(human, "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link")
                + _leg_length(human, "right_hip_roll_link", "right_knee_link", "right_ankle_roll_link")
            )
            scale = self.robot_leg_length() / human_leg
        stacked = np.stack([human[f] for f in self.frames], axis=1) * scale
        return stacked, float(scale)

    def robot_points(self, motion: RobotMotion) -> dict[str, np.ndarray]:
        """The target points of a robot motion, by FK: the known answer of a retargeting test."""
        out = {f: np.zeros((motion.num_frames, 3)) for f in self.frames}
        for t in range(motion.num_frames):
            q = self.robot.configuration(motion.root_pos[t], motion.root_quat[t], motion.dof_pos[t])
            pin.framesForwardKinematics(self.model, self.data, q)
            for f, p in zip(self.frames, self._positions(), strict=True):
                out[f][t] = p
        return out

    def _positions(self) -> np.ndarray:
        return np.array(
            [self.data.oMf[f].act(off) for f, off in zip(self.frame_ids, self.offsets, strict=True)]
        )

    def _point_jacobian(self, frame_id: int, offset: np.ndarray) -> np.ndarray:
        jac = pin.getFrameJacobian(self.model, self.data, frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        r = self.data.oMf[frame_id].rotation @ offset
        skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        return jac[:3] - skew @ jac[3:]

    def _solve_frame(
        self,
        q: np.ndarray,
        target: np.ndarray,
        q_prev: np.ndarray | None,
        iterations: int,
        weights: np.ndarray,
        locks: dict[int, np.ndarray] | None = None,
    ):
        """Gauss-Newton steps of the IK QP; ``locks`` maps target indices to positions that
        the frame must reach exactly (equality rows), e.g. standing feet."""
        model, data = self.model, self.data
        cfg = self.robot.config
        idx_v, idx_q = self.robot.idx_v, self.robot.idx_q
        lb = np.full(model.nv, -1e20)
        ub = np.full(model.nv, 1e20)
        w = np.sqrt(weights)[:, None]
        for _ in range(iterations):
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            jac = np.vstack(
                [
                    self._point_jacobian(fid, off)
                    for fid, off in zip(self.frame_ids, self.offsets, strict=True)
                ]
            )
            pos = self._positions()
            err = ((target - pos) * w).ravel()
            jw = (np.repeat(w[:, 0], 3)[:, None]) * jac
            H = jw.T @ jw + self.config.damping * np.eye(model.nv)
            g = -jw.T @ err
            if q_prev is not None:
                mu = self.config.smoothness
                H += mu * np.eye(model.nv)
                g -= mu * pin.difference(model, q, q_prev)
            lb[idx_v] = cfg.dof_lower - q[idx_q]
            ub[idx_v] = cfg.dof_upper - q[idx_q]
            dq = None
            if locks:
                rows = [3 * k + np.arange(3) for k in locks]
                A = jac[np.concatenate(rows)]
                b = np.concatenate([locks[k] - pos[k] for k in locks])
                qp = self._eq_qps.get(len(b))
                if qp is None:  # one solver per number of locked rows, made once
                    qp = self._eq_qps[len(b)] = self._proxqp.dense.QP(model.nv, len(b), 0, True)
                    qp.settings.eps_abs = 1e-8
                    qp.settings.verbose = False
                    qp.settings.max_iter = self.config.lock_max_iter  # ProxQP's default: 10000
                qp.init(H, g, A, b, None, None, None, lb, ub)
                qp.solve()
                if qp.results.info.status == self._proxqp.QPSolverOutput.PROXQP_SOLVED:
                    dq = qp.results.x
            if dq is None:
                if not self._qp_ready:
                    self.qp.init(H, g, None, None, None, None, None, lb, ub)
                    self._qp_ready = True
                else:
                    self.qp.update(H, g, None, None, None, None, None, lb, ub)
                self.qp.solve()
                dq = self.qp.results.x
            q = pin.integrate(model, q, dq)
            if np.linalg.norm(dq) < 1e-6:
                break
        pin.framesForwardKinematics(model, data, q)
        pos = self._positions()
        residual = float(np.average(np.linalg.norm(target - pos, axis=1), weights=self.weights))
        return q, residual

    FOOT_TARGETS = (("left_ankle_roll_link", "left_toe"), ("right_ankle_roll_link", "right_toe"))

    def lock_stance_feet(self, targets: np.ndarray, stance: np.ndarray) -> np.ndarray:
        """Hold each foot's targets (ankle and toe) where the foot touched down, for as long
        as ``stance`` (T, 2) says it stands: retargeted feet do not slide."""
        out = targets.copy()
        for foot, names in enumerate(self.FOOT_TARGETS):
            cols = [self.frames.index(n) for n in names if n in self.frames]
            start = None
            for t in range(len(out)):
                if stance[t, foot] >= 0.5:
                    start = t if start is None else start
                    out[t, cols] = out[start, cols]
                else:
                    start = None
        return out

    def retarget(
        self,
        joints: dict[str, np.ndarray],
        fps: float,
        name: str = "retargeted",
        stance: np.ndarray | None = None,
    ) -> RetargetResult:
        """Joint positions by name (each (T, 3), Z-up metres) -> RobotMotion of the G1.

        ``stance`` (T, 2), when given, locks the feet in place while they stand."""
        targets, scale = self.targets(joints)
        frame_weights = np.tile(self.weights, (len(targets), 1))
        if stance is not None:
            targets = self.lock_stance_feet(targets, stance)
            for foot, names in enumerate(self.FOOT_TARGETS):
                cols = [self.frames.index(n) for n in names if n in self.frames]
                standing = stance[:, foot] >= 0.5
                frame_weights[np.ix_(standing, cols)] *= self.config.locked_foot_weight
        n = len(targets)
        cfg = self.robot.config
        q = self.robot.configuration(targets[0, 0], np.array([1.0, 0, 0, 0]), cfg.default_dof_pos)
        q[3:7] = pin.Quaternion(_heading(targets[0], self.frames)).coeffs()
        root_pos, root_quat, dof = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, cfg.num_dof))
        residual = np.zeros(n)
        q_prev = None
        foot_points = [
            [self.frames.index(n) for n in names if n in self.frames] for names in self.FOOT_TARGETS
        ]
        held: list[dict[int, np.ndarray] | None] = [None, None]
        for t in range(n):
            iterations = self.config.first_frame_iterations if t == 0 else self.config.iterations
            locks = {}
            if self.config.hard_foot_lock and stance is not None:
                for foot in range(2):
                    if stance[t, foot] < 0.5:
                        held[foot] = None
                    elif held[foot] is not None:
                        locks.update(held[foot])
            q, residual[t] = self._solve_frame(q, targets[t], q_prev, iterations, frame_weights[t], locks)
            if self.config.hard_foot_lock and stance is not None:
                pos = self._positions()
                for foot in range(2):  # a foot that just landed is held where the IK put it
                    if stance[t, foot] >= 0.5 and held[foot] is None:
                        held[foot] = {k: pos[k].copy() for k in foot_points[foot]}
            q_prev = q.copy()
            root_pos[t] = q[:3]
            root_quat[t] = np.r_[q[6], q[3:6]]
            dof[t] = q[self.robot.idx_q]
        motion = RobotMotion(
            fps=fps,
            root_pos=root_pos,
            root_quat=root_quat,
            dof_pos=np.clip(dof, cfg.dof_lower, cfg.dof_upper),
            contact_mask=np.zeros((n, 2)),
            name=name,
            meta={"retarget_scale": scale, "retarget_residual_mm_mean": float(1000 * residual.mean())},
        )
        return RetargetResult(motion=motion, residual_mm=1000 * residual, scale=scale)


def _heading(points: np.ndarray, frames: list[str]) -> np.ndarray:
    """Pelvis rotation (3x3) facing away from the left-right hip axis, upright."""
    left = points[frames.index("left_hip_roll_link")]
    right = points[frames.index("right_hip_roll_link")]
    y = left - right
    y[2] = 0.0
    y /= max(np.linalg.norm(y), 1e-9)
    z = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)
