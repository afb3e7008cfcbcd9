"""The whole-body QP controller (``--controller qp``): task-space inverse dynamics.

Per control step: Pinocchio terms at the measured state, contact schedule (reference mask
checked against the measured feet), tasks (posture, pelvis and torso orientation, centre
of mass, swing feet) and constraints (floating-base dynamics, rigid contacts, friction
pyramids, torque and joint limits) assembled into one QP over joint accelerations and
sole-corner forces, solved by a warm-started ProxQP. The command is the QP's joint torque
as feed-forward plus a joint impedance around the state the QP predicts for the middle
of the control period, so the motor law keeps correcting at the physics rate.

Failure handling: when ProxQP fails it is solved again from a cold start, then by daqp
(ProxQP reports false primal infeasibility on some problems that daqp solves). When the
QP itself has no solution, it is solved again without the joint-limit acceleration bounds
(MuJoCo's joint stops still hold the joints), then also with torque limits and friction
relaxed; when that fails too, the command is a PD hold of the reference. Every stage is
counted in ``stats``; the torque sent is always finite and inside the effort limits.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from motion.contact import stance_mask
from motion.format import RobotMotion
from robot import support
from robot.config import GRAVITY
from robot.model import RobotModel
from robot.support import sole_points
from sim.command import Command, State
from wbc import constraints as cons
from wbc.dynamics import DynamicsState, state_to_pinocchio
from wbc.qp import INF, QPProblem, QPSolver
from wbc.tasks import (
    AngularMomentumTask,
    ComTask,
    FramePoseTask,
    OrientationTask,
    PostureTask,
    RelativePositionTask,
    Task,
    relative_position_terms,
)


@dataclass
class QPConfig:
    backend: str = "proxqp"
    backup_backend: str = "daqp"  # solves what ProxQP fails on, before any relaxation ("": none)
    # friction used by the QP (the floor has 1.0: a margin against slips; 0.7 lost Hooks_punch)
    mu: float = 0.6
    max_normal_force: float = 600.0  # per sole corner [N]
    contact_kd: float = 20.0  # damping of the contact-acceleration constraint
    transition_time: float = 0.1  # force-bound ramp at touch-down / lift-off [s]
    kinematic_schedule: bool = True  # also require the reference foot to be slow and low
    stance_max_speed: float = 0.5  # reference foot slower than this [m/s] ...
    stance_max_height: float = 0.05  # ... and sole lower than this [m] may be scheduled as stance
    max_liftoff_delay: float = 0.5  # wait this long at most for the balance check below [s]
    # the lift-off waits for the capture point c + c'/w (w = sqrt(g / h)) to be over the
    # staying feet, not the CoM: a CoM moving away from them is not yet balanced on them
    # (10 seeds: Side_kick ELR 0.39 -> 0.46, Horse-stance_pose 0.89 -> 0.91)
    liftoff_capture_point: bool = True
    support_preview: float = 0.4  # CoM target kept over the feet still standing this far ahead [s]
    com_in_support: bool = True  # project the CoM target into the upcoming support polygon
    support_margin: float = 0.005  # shrink the support polygon by this [m]
    # CoM centring: in a double support that lasts through the preview, where the robot's
    # soles stand away from the reference's (the reference's feet slid or stepped and the
    # robot's did not follow), the reference CoM says nothing about balance over the robot's
    # feet. Between ``centring_error_low`` and ``_high`` of the larger sole error [m] the CoM
    # target moves from the reference CoM to the middle of the robot's soles, and the CoM
    # weight rises to ``centring_com_scale`` times. (20 seeds: Hooks_punch finishes 20 of
    # 20 with it, none without; README, "How Hooks_punch was finished".)
    com_centring: bool = True
    centring_error_low: float = 0.06
    centring_error_high: float = 0.15
    centring_com_scale: float = 10.0
    # ZMP-preview CoM plan (``wbc.com_mpc``): the horizontal CoM acceleration comes from a
    # linear-inverted-pendulum plan whose ZMP stays in the support of the feet scheduled
    # over the horizon (the robot's feet where they stand, the reference's where they
    # land) and that ends capturable; it replaces the projection into the support. The
    # CoM task then has weight ``mpc_com_weight`` (its asks are feasible: the leg posture
    # no longer outweighs them), and the reference CoM it plans towards is kept
    # ``mpc_ref_margin`` inside each support, not on its edge. (20 seeds, before
    # ``skip_swing_zmp``: Horse-stance_pose finishes 19 of 20 with it, 15 without;
    # Charleston_dance ELR 0.44 against 0.35; Side_kick 0.40 against 0.47: README, "The
    # ZMP-preview CoM plan")
    com_mpc: bool = True
    mpc_com_weight: float = 1000.0
    mpc_horizon: float = 1.0  # [s]
    mpc_dt: float = 0.05  # [s]
    mpc_margin: float = 0.01  # shrink the supports by this [m]
    mpc_ref_margin: float = 0.06  # [m]
    mpc_zmp_weight: float = 1e-3
    mpc_zmp_rate_weight: float = 1e-2
    mpc_capture_weight: float = 10.0
    # A reference swing on one foot whose own ZMP leaves that foot's support by more than
    # this [m] cannot be performed as retargeted: the foot stays down through it instead
    # (<= 0: every swing is taken). Horse-stance_pose's second step (ZMP up to 0.65 m
    # outside, torques 5x the limits) is one; 20 seeds: 20 of 20 finish with it, 19 without
    skip_swing_zmp: float = 0.2
    # ... nor one whose ZMP is more than ``skip_swing_share_zmp`` [m] outside on at least
    # this share of its frames (<= 0: off): infeasible throughout, not in a spike. Most of
    # Charleston_dance's kicks are (25-85 % of their frames); Horse-stance_pose's first
    # step is not (20 %). 20 seeds: Charleston_dance ELR 0.68 with it, 0.44 without; the
    # other PBHC clips unchanged (README, "Infeasible reference steps are not taken")
    skip_swing_share: float = 0.25
    skip_swing_share_zmp: float = 0.05
    # Reference anchoring: the reference's world-frame targets (CoM, swing feet, the plan's
    # landing supports, the centring's soles) shifted horizontally by the standing feet's
    # offset from the reference's, low-passed over ``anchor_time`` [s]: where the robot
    # stands away from the reference's feet, the reference's balance is kept about the
    # robot's own feet (0: off)
    anchor_time: float = 0.0
    touchdown_height: float = 0.01  # a scheduled foot within this of the floor counts as landed [m]
    posture_weight: float = 1.0
    leg_posture_scale: float = 1.0  # posture weight of the 12 leg joints relative to the rest
    # The reference's leg angles belong to its own feet; with the robot's feet elsewhere the
    # posture task pulls on every leg acceleration and outweighs the CoM task (Hooks_punch:
    # the CoM gets ~5 % of the acceleration it asks for). ``stance_leg_hold``: a standing
    # leg's posture only damps it, so contacts, CoM and pelvis orientation place it; with
    # ``stepping_com_scale`` 5 (CoM weight x5 while a foot swings or its lift-off waits)
    # Horse-stance_pose finishes on 10 of 10 seeds, but Hooks_punch and Side_kick lose
    # (README, "What limits the QP"), so both are off by default.
    stance_leg_hold: bool = False
    stepping_com_scale: float = 1.0
    posture_kp: float = 200.0
    com_weight: float = 20.0  # without the ZMP plan (com_mpc off)
    com_kp: float = 100.0
    pelvis_weight: float = 10.0
    torso_weight: float = 5.0
    orientation_kp: float = 150.0
    # >0 adds a task damping the centroidal angular momentum towards zero; that fights the
    # reference's own momentum (off: Horse-stance_pose ELR 0.69 -> 0.89 over 10 seeds)
    angular_momentum_weight: float = 0.0
    angular_momentum_kd: float = 10.0
    hand_weight: float = 0.0  # >0: track the hands' position relative to the pelvis
    hand_kp: float = 100.0
    swing_weight: float = 20.0
    swing_kp: float = 300.0
    qdd_regularisation: float = 1e-5
    force_regularisation: float = 1e-5
    # A cost on the corner forces' tangential parts: the QP's internal forces between the
    # feet are otherwise free to sit at the friction limits, where the real feet slip
    # (20 seeds with mu 0.6: Horse-stance_pose finishes 15 of 20 with it, 10 without)
    tangential_force_weight: float = 1e-3
    limit_horizon: float = 0.1  # position limits as acceleration bounds over this horizon [s]
    impedance_scale: float = 0.5  # joint PD around the predicted state, times the config gains
    sole_margin: float = 0.01  # shrink the foot box for the QP's corners [m]
    timing: bool = False


def single_support_swings(schedule: np.ndarray) -> list[tuple[int, int, int]]:
    """``(foot, start, end)`` of each swing inside the clip (not touching its ends) on one
    foot while the others stand throughout (``schedule`` (T, feet), 1: stance)."""
    feet = schedule.shape[1]
    found = []
    for foot in range(feet):
        others = [j for j in range(feet) if j != foot]
        swing = np.concatenate([[False], schedule[:, foot] < 0.5, [False]])
        edges = np.flatnonzero(np.diff(swing.astype(int)))
        for start, end in zip(edges[::2], edges[1::2], strict=True):
            inside_clip = start > 0 and end < len(schedule)
            if inside_clip and bool((schedule[start:end, others] >= 0.5).all()):
                found.append((foot, int(start), int(end)))
    return found


def infeasible_swings(
    schedule: np.ndarray, zmp_outside: np.ndarray, peak: float, share: float = 0.0, share_zmp: float = 0.05
) -> list[tuple[int, int, int]]:
    """The ``single_support_swings`` whose ZMP distance outside the support
    (``zmp_outside`` (T,), nan: none) exceeds ``peak`` [m] on some frame, or exceeds
    ``share_zmp`` on at least ``share`` of its frames (``peak`` / ``share`` <= 0: that
    test is off)."""
    outside = np.nan_to_num(np.asarray(zmp_outside, dtype=float), nan=0.0)
    found = []
    for foot, start, end in single_support_swings(schedule):
        far = peak > 0.0 and outside[start:end].max() > peak
        often = share > 0.0 and (outside[start:end] > share_zmp).mean() >= share
        if far or often:
            found.append((foot, start, end))
    return found


def qp_config_overrides(items: list[str]) -> dict:
    """``["KEY=VALUE", ...]`` as QPConfig field values, typed by the fields (ValueError
    naming an unknown field)."""
    fields = {f.name: f.type for f in dataclasses.fields(QPConfig)}
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        if key not in fields:
            raise ValueError(f"unknown QPConfig field {key!r}; known: {', '.join(sorted(fields))}")
        kind = fields[key]
        if kind == "bool":
            word = value.strip().lower()
            if word not in ("1", "true", "yes", "on", "0", "false", "no", "off"):
                raise ValueError(
                    f"QPConfig field {key!r} is a bool: expected 1/0, true/false, yes/no or on/off, got {value!r}"
                )
            out[key] = word in ("1", "true", "yes", "on")
        else:
            out[key] = {"str": str, "int": int}.get(kind, float)(value)
    return out


def qp_config_from_json(record: str | None) -> QPConfig:
    """The ``QPConfig`` a residual checkpoint recorded for its base controller: JSON of
    every field, backend included. A record that lacks a field, or has one this version
    does not know, is an error: the base would silently differ from the one the policy
    was trained over (old checkpoints carry full records; none relies on today's defaults)."""
    if not record:
        raise ValueError("the checkpoint records no base QP configuration (base_qp)")
    fields = json.loads(record)
    known = {f.name for f in dataclasses.fields(QPConfig)}
    unknown, missing = sorted(set(fields) - known), sorted(known - set(fields))
    if unknown:
        raise ValueError(f"recorded QP config has fields this version lacks: {unknown}")
    if missing:
        raise ValueError(f"recorded QP config lacks fields: {missing}")
    return QPConfig(**fields)


def qp_config_json(config: QPConfig) -> str:
    return json.dumps(dataclasses.asdict(config), sort_keys=True)


@dataclass
class _Reference:
    """Per reference frame, what the tasks track (Pinocchio convention)."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    com_acc: np.ndarray
    frames: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    # frame id -> (pos (T,3), rot (T,3,3), vel (T,6), acc (T,6)) in LOCAL_WORLD_ALIGNED

    def relative(self, frame: int, anchor: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position of ``frame`` in ``anchor``'s axes and its two derivatives, (T, 3) each."""
        f, a = self.frames[frame], self.frames[anchor]
        out = [
            relative_position_terms(a[1][t], f[0][t], a[0][t], f[2][t], a[2][t], f[3][t], a[3][t])
            for t in range(len(f[0]))
        ]
        r, r_dot, r_ddot = (np.array(part) for part in zip(*out, strict=True))
        return r, r_dot, r_ddot


def reference_from_motion(robot: RobotModel, motion: RobotMotion, frame_ids: list[int]) -> _Reference:
    model, data = robot.model, robot.model.createData()
    n = motion.num_frames
    qs, vs, acc = robot.trajectory_derivatives(motion.root_pos, motion.root_quat, motion.dof_pos, motion.dt)
    com, com_vel, com_acc = (np.zeros((n, 3)) for _ in range(3))
    frames = {
        f: (np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((n, 6)), np.zeros((n, 6))) for f in frame_ids
    }
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for t in range(n):
        pin.forwardKinematics(model, data, qs[t], vs[t], acc[t])
        pin.updateFramePlacements(model, data)
        for f, (pos, rot, vel, fac) in frames.items():
            pos[t] = data.oMf[f].translation
            rot[t] = data.oMf[f].rotation
            vel[t] = pin.getFrameVelocity(model, data, f, lwa).vector
            fac[t] = pin.getFrameClassicalAcceleration(model, data, f, lwa).vector
        pin.centerOfMass(model, data, qs[t], vs[t], acc[t])
        com[t], com_vel[t], com_acc[t] = data.com[0], data.vcom[0], data.acom[0]
    return _Reference(qs, vs, acc, com, com_vel, com_acc, frames)


def as_slice(index: np.ndarray) -> slice | np.ndarray:
    """A contiguous index array as the equivalent slice: numpy then takes views, not copies."""
    index = np.asarray(index)
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


class QPController:
    name = "qp"

    def __init__(self, config: QPConfig | None = None, robot: RobotModel | None = None):
        self.config = config or QPConfig()
        self.robot = robot or RobotModel()
        cfg = self.robot.config
        self.nv = self.robot.model.nv
        self.num_dof = cfg.num_dof
        self._jv, self._jq = as_slice(self.robot.idx_v), as_slice(self.robot.idx_q)
        self.feet = [self.robot.frame_id(b) for b in cfg.feet_bodies]
        self.pelvis = self.robot.frame_id(cfg.root_body)
        self.torso = self.robot.frame_id(cfg.torso_body)
        self.hands = [self.robot.frame_id(b) for b in cfg.hand_bodies] if self.config.hand_weight > 0 else []
        self.dyn = DynamicsState(
            self.robot,
            with_centroidal=self.config.angular_momentum_weight > 0,
            frames=(*self.feet, self.pelvis, self.torso, *self.hands),
        )
        soles = sole_points(self.robot, margin=self.config.sole_margin)
        self.corners = [soles[body] for body in cfg.feet_bodies]
        self._sole_centres = [corners.mean(axis=0) for corners in self.corners]
        self.nf = len(self.feet) * cons.CORNERS_PER_FOOT * 3
        self.n = self.nv + self.nf
        self.n_eq = 6 + 6 * len(self.feet)
        self.n_friction = len(self.feet) * cons.CORNERS_PER_FOOT * 4
        self.n_in = self.n_friction + self.num_dof
        self.solver = QPSolver(self.n, self.n_eq, self.n_in, self.config.backend)
        self.backup_solver = None
        if self.config.backend == "proxqp" and self.config.backup_backend:
            self.backup_solver = QPSolver(self.n, self.n_eq, self.n_in, self.config.backup_backend)
        self.problem = QPProblem.zeros(self.n, self.n_eq, self.n_in)
        pyramid = cons.friction_pyramid(self.config.mu)
        for corner in range(self.nf // 3):  # constant friction block: 4 rows per corner force
            self.problem.C[4 * corner : 4 * corner + 4, self.nv + 3 * corner : self.nv + 3 * corner + 3] = (
                pyramid
            )
        diag_f = np.arange(self.nv, self.n)
        self.problem.H[diag_f, diag_f] = self.config.force_regularisation
        tangential = diag_f[(diag_f - self.nv) % 3 != 2]
        self.problem.H[tangential, tangential] += self.config.tangential_force_weight
        self._H_qq = self.problem.H[: self.nv, : self.nv]  # views the assembly writes into
        self._H_qq_diagonal = self.problem.H.reshape(-1)[:: self.n + 1][: self.nv]
        self._g_q = self.problem.g[: self.nv]
        self._jc_all = np.zeros((self.nf, self.nv))

        c = self.config
        self.posture = PostureTask(self._jv, self._jq, c.posture_weight, c.posture_kp, num_joints=cfg.num_dof)
        self._leg_joints = [self._chain_joints(f) for f in self.feet]
        self.posture.joint_weights[np.concatenate(self._leg_joints)] = c.leg_posture_scale
        self.com_task = ComTask(c.com_weight, c.com_kp)
        self.pelvis_task = OrientationTask(self.pelvis, "pelvis", c.pelvis_weight, c.orientation_kp)
        self.torso_task = OrientationTask(self.torso, "torso", c.torso_weight, c.orientation_kp)
        self.swing_tasks = [
            FramePoseTask(f, f"swing_{i}", c.swing_weight, c.swing_kp) for i, f in enumerate(self.feet)
        ]
        self.tasks: list[Task] = [
            self.posture,
            self.com_task,
            self.pelvis_task,
            self.torso_task,
            *self.swing_tasks,
        ]
        self.hand_tasks = [
            RelativePositionTask(f, self.pelvis, f"hand_{i}", c.hand_weight, c.hand_kp)
            for i, f in enumerate(self.hands)
        ]
        self.tasks.extend(self.hand_tasks)
        if c.angular_momentum_weight > 0:
            self.tasks.append(AngularMomentumTask(c.angular_momentum_weight, c.angular_momentum_kd))
        self.mpc = None
        if c.com_mpc:
            from wbc.com_mpc import ZmpPreview

            self.mpc = ZmpPreview(
                max(int(round(c.mpc_horizon / c.mpc_dt)), 1),
                c.mpc_dt,
                zmp_weight=c.mpc_zmp_weight,
                zmp_rate_weight=c.mpc_zmp_rate_weight,
                capture_weight=c.mpc_capture_weight,
            )
        self.kp_imp = cfg.kp * c.impedance_scale
        self.kd_imp = cfg.kd * c.impedance_scale
        self.effort = cfg.effort_limit
        self.stats: dict = {}
        self.last_forces = np.zeros((len(self.feet), cons.CORNERS_PER_FOOT, 3))
        self.last_qdd = np.zeros(self.nv)
        self.last_tau = np.zeros(self.num_dof)
        self._corner_state: np.ndarray | None = None
        self._corner_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _chain_joints(self, frame_id: int) -> np.ndarray:
        """Config indices of the actuated joints between the floating base and a frame."""
        model = self.robot.model
        chain = {model.names[j] for j in model.supports[model.frames[frame_id].parentJoint]}
        return np.array([i for i, name in enumerate(self.robot.joint_names) if name in chain], dtype=int)

    # ------------------------------------------------------------------ episode
    def reset(self, motion: RobotMotion, state: State, start_frame: int = 0) -> None:
        """Start tracking ``motion`` at ``start_frame`` (``act``'s ``t`` stays the clip time).
        The reference terms are computed once per motion and reused by later resets."""
        if getattr(self, "motion", None) is not motion:
            self.motion = motion
            self.dt = motion.dt
            self.ref = reference_from_motion(
                self.robot, motion, [*self.feet, self.pelvis, self.torso, *self.hands]
            )
            self._hand_refs = [self.ref.relative(f, self.pelvis) for f in self.hands]
            self.schedule = self._reference_schedule(motion)
            self._ref_stance = self.schedule >= 0.5  # before the skips: where the reference stands
            self.skipped_swings = self._infeasible_swings(motion, self.schedule)
            for foot, start, end in self.skipped_swings:
                self.schedule[start:end, foot] = 1.0
            if self.mpc is not None:  # (T, feet, corners, 2): the reference's sole corners
                self._ref_corners = np.stack(
                    [
                        (np.einsum("tij,cj->tci", rot, self.corners[i]) + pos[:, None])[..., :2]
                        for i, (pos, rot) in enumerate(self.ref.frames[f][:2] for f in self.feet)
                    ],
                    axis=1,
                )
            self._ref_soles = np.stack(  # (T, feet, 2): the reference's sole centres
                [self._sole_centre(i, *self.ref.frames[f][:2]) for i, f in enumerate(self.feet)], axis=1
            )
        self.contact_level = np.array(
            [1.0 if self.schedule[start_frame, k] >= 0.5 else 0.0 for k in range(len(self.feet))]
        )
        ramp = max(int(round(self.config.transition_time / self.dt)), 1)
        self._ramp_frames = ramp
        self._preview_frames = max(int(round(self.config.support_preview / self.dt)), 1)
        self._liftoff_wait = np.zeros(len(self.feet), dtype=int)
        self._stepping = False  # a foot swings or its lift-off waits (set by the schedule)
        self._dyn_for_targets = None
        self._polygon_key: tuple | None = None
        self._polygon = np.zeros((0, 2))
        self._halfplanes = None
        self._mpc_hulls: dict[bytes, tuple] = {}
        self._anchor = np.zeros(2)
        self.last_levels = np.zeros(len(self.feet))
        if self.mpc is not None:  # frame offsets of the plan's interval boundaries
            stride = self.config.mpc_dt / self.dt
            self._mpc_offsets = np.array([int(round(j * stride)) for j in range(self.mpc.N + 1)])
        self.solver.reset_warm_start()
        self.stats = {
            "steps": 0,
            "liftoff_delay_steps": 0,
            "com_projected_steps": 0,
            "cold_restarts": 0,
            "backup_solves": 0,
            "qp_failures": 0,
            "fallback_no_joint_limits": 0,
            "fallback_relaxed": 0,
            "fallback_pd": 0,
            "mpc_failures": 0,
            "skipped_swings": len(self.skipped_swings),
        }
        self._timing = {"pinocchio": [], "assemble": [], "solve": []}

    def _reference_schedule(self, motion: RobotMotion) -> np.ndarray:
        """Stance per frame and foot: the motion's mask, where the reference foot really stands.

        Retargeted human clips mark steps and shuffles as contact (PBHC's masks hold 0.5
        for uncertain frames), so a foot is scheduled only where the mask is not 0 and the
        reference foot is slow and low (``motion.contact.stance_mask``).
        """
        if not self.config.kinematic_schedule:
            return (motion.contact_mask >= 0.5).astype(float)
        feet = np.stack([self.ref.frames[f][0] for f in self.feet], axis=1)
        sole = -self.corners[0][0, 2]
        kinematic = stance_mask(
            feet, sole, motion.fps, self.config.stance_max_speed, self.config.stance_max_height
        )
        return ((motion.contact_mask > 0.0) & (kinematic > 0.5)).astype(float)

    def _infeasible_swings(self, motion: RobotMotion, schedule: np.ndarray) -> list[tuple[int, int, int]]:
        """``(foot, start, end)`` of the single-support swings that no robot can perform as
        retargeted (``infeasible_swings`` on the reference's own ZMP, from
        ``motion.feasibility``). The QP keeps such a foot down."""
        cfg = self.config
        if cfg.skip_swing_zmp <= 0.0 and cfg.skip_swing_share <= 0.0:
            return []
        from motion.feasibility import check_feasibility

        outside = check_feasibility(motion, self.robot).zmp_outside_m
        return infeasible_swings(
            schedule, outside, cfg.skip_swing_zmp, cfg.skip_swing_share, cfg.skip_swing_share_zmp
        )

    def seed(self, seed: int) -> None:  # deterministic controller; accepted for the protocol
        pass

    # ------------------------------------------------------------------ schedule
    def _contact_schedule(self, state: State, k: int, dyn: DynamicsState) -> np.ndarray:
        """Per foot force-bound level in [0, 1]: the reference mask, checked against the state.

        * touch-down: a scheduled foot is constrained only once it is on the floor (touch
          sensor, or a sole corner within ``touchdown_height``); its force bound then ramps
          up over ``transition_time``;
        * lift-off: the bound ramps down over the ``transition_time`` before the scheduled
          lift-off; the lift-off waits (up to ``max_liftoff_delay``, at full bound) while the
          capture point (``liftoff_capture_point``; else the centre of mass) is not yet
          over the feet that stay.
        """
        mask = self.schedule
        last = self.motion.num_frames - 1
        k = min(k, last)
        levels = np.zeros(len(self.feet))
        waited = False
        for i in range(len(self.feet)):
            scheduled = mask[k, i] >= 0.5
            delayed = False
            if not scheduled and self.contact_level[i] > 0.0:
                others = [j for j in range(len(self.feet)) if j != i and self.contact_level[j] > 0.0]
                waiting = self._liftoff_wait[i] * self.dt < self.config.max_liftoff_delay
                if others and waiting and not self._com_over(dyn, others):
                    delayed = True
                    self._liftoff_wait[i] += 1
                    waited = True
                    self.stats["liftoff_delay_steps"] += 1
            if not (scheduled or delayed):
                self.contact_level[i] = 0.0
                continue
            if scheduled:
                self._liftoff_wait[i] = 0
            landed = (
                state.foot_contact[i] or self._corner_heights(dyn, i).min() < self.config.touchdown_height
            )
            if not landed and self.contact_level[i] == 0.0:
                continue  # scheduled but still in the air: keep swinging towards the ground
            self.contact_level[i] = min(1.0, self.contact_level[i] + 1.0 / self._ramp_frames)
            if delayed:
                levels[i] = self.contact_level[i]
                continue
            ahead = mask[k : min(k + self._ramp_frames, last) + 1, i] < 0.5
            until_liftoff = int(np.argmax(ahead)) if ahead.any() else self._ramp_frames
            levels[i] = min(self.contact_level[i], max(until_liftoff, 1) / self._ramp_frames)
        self._stepping = waited or bool((levels <= 0.0).any())
        return levels

    def _support_polygon(self, dyn: DynamicsState, feet: list[int]) -> np.ndarray:
        corners = []
        for i in feet:
            corners.append(self._corner_positions(dyn, i)[:, :2])
        return support.shrink(support.convex_hull(np.vstack(corners)), self.config.support_margin)

    def _com_over(self, dyn: DynamicsState, feet: list[int]) -> bool:
        point = dyn.com[:2]
        if self.config.liftoff_capture_point:
            ground = min(self._corner_heights(dyn, i).min() for i in feet)
            point = point + dyn.com_vel[:2] / self._pendulum_omega(dyn, ground)
        return support.signed_distance(point, self._support_polygon(dyn, feet)) <= 0.0

    @staticmethod
    def _pendulum_omega(dyn: DynamicsState, ground: float) -> float:
        """``w = sqrt(g / h)`` of the linear inverted pendulum, ``h`` the CoM height over
        ``ground`` (at least 0.2 m)."""
        return float(np.sqrt(GRAVITY / max(float(dyn.com[2]) - ground, 0.2)))

    def _corner_terms(self, dyn: DynamicsState, foot: int) -> tuple[np.ndarray, np.ndarray]:
        """World positions (4, 3) and heights (4,) of a foot's sole corners at ``dyn``'s
        state, computed once per state: the schedule, the targets, the plan and the
        assembly all ask for them."""
        if self._corner_state is not dyn.q:  # holding q keeps its id from being reused
            self._corner_state, self._corner_cache = dyn.q, {}
        terms = self._corner_cache.get(foot)
        if terms is None:
            frame = self.feet[foot]
            rot, pos = dyn.frame_rotation(frame), dyn.frame_position(frame)
            terms = (self.corners[foot] @ rot.T + pos, self.corners[foot] @ rot[2] + pos[2])
            self._corner_cache[foot] = terms
        return terms

    def _corner_positions(self, dyn: DynamicsState, foot: int) -> np.ndarray:
        return self._corner_terms(dyn, foot)[0]

    def _sole_centre(self, foot: int, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Horizontal position of a foot's sole centre from its frame pose; ``pos`` (..., 3)
        and ``rot`` (..., 3, 3) may carry a leading time axis."""
        return (pos + rot @ self._sole_centres[foot])[..., :2]

    def _robot_sole(self, dyn: DynamicsState, foot: int) -> np.ndarray:
        frame = self.feet[foot]
        return self._sole_centre(foot, dyn.frame_position(frame), dyn.frame_rotation(frame))

    def _corner_heights(self, dyn: DynamicsState, foot: int) -> np.ndarray:
        return self._corner_terms(dyn, foot)[1]

    # ------------------------------------------------------------------ targets
    def _update_anchor(self, k: int, levels: np.ndarray) -> None:
        """Low-pass the anchor towards the mean offset of the robot's standing soles from
        the reference's. Only feet that stand in both count: a foot held down through a
        skipped swing, or while its lift-off waits, stands where the reference's moves."""
        dyn = self._dyn_for_targets
        if self.config.anchor_time <= 0.0 or dyn is None:
            return
        standing = [i for i in range(len(self.feet)) if levels[i] > 0.0 and self._ref_stance[k, i]]
        if not standing:
            return
        offset = np.mean([self._robot_sole(dyn, i) - self._ref_soles[k, i] for i in standing], axis=0)
        self._anchor += min(self.dt / self.config.anchor_time, 1.0) * (offset - self._anchor)

    def _set_targets(self, k: int, levels: np.ndarray) -> None:
        ref = self.ref
        k = min(k, len(ref.q) - 1)
        self._update_anchor(k, levels)
        anchor = self._anchor
        p = self.posture.target
        p.pos = ref.q[k, self._jq]
        p.vel = ref.v[k, self._jv]
        p.acc = ref.a[k, self._jv]
        if self.config.stance_leg_hold and self._dyn_for_targets is not None:
            dyn = self._dyn_for_targets
            held = [self._leg_joints[i] for i in range(len(self.feet)) if levels[i] > 0.0]
            if held:
                joints = np.concatenate(held)
                p.pos = p.pos.copy()
                p.vel = p.vel.copy()
                p.acc = p.acc.copy()
                p.pos[joints] = dyn.q[self._jq][joints]
                p.vel[joints] = 0.0
                p.acc[joints] = 0.0
        c = self.com_task.target
        c.pos, c.vel, c.acc = ref.com[k].copy(), ref.com_vel[k].copy(), ref.com_acc[k].copy()
        c.pos[:2] += anchor
        base_weight = self.config.mpc_com_weight if self.mpc is not None else self.config.com_weight
        self.com_task.weight = base_weight * (self.config.stepping_com_scale if self._stepping else 1.0)
        horizon = self.schedule[k : k + self._preview_frames + 1] >= 0.5
        staying = [i for i in range(len(self.feet)) if levels[i] > 0.0 and horizon[:, i].all()]
        if self.config.com_centring and len(staying) == len(self.feet) and self._dyn_for_targets is not None:
            centred = self._centre_com(k, c)
            self.com_task.weight *= 1.0 + (self.config.centring_com_scale - 1.0) * centred
        planned = self.mpc is not None and self._dyn_for_targets is not None and self._plan_com(k, levels, c)
        # Keep the CoM target over the feet that will still stand a preview horizon ahead.
        if not planned and staying and self.config.com_in_support and self._dyn_for_targets is not None:
            # stance feet do not move: rebuild the polygon when the set changes (or every 10 steps)
            key = tuple(staying)
            if self._polygon_key != key or self.stats["steps"] % 10 == 0:
                self._polygon = self._support_polygon(self._dyn_for_targets, staying)
                self._halfplanes = support.halfplanes(self._polygon)
                self._polygon_key = key
            inside = self._halfplanes is not None and bool(
                np.all(self._halfplanes[0] @ c.pos[:2] <= self._halfplanes[1])
            )
            projected = c.pos[:2] if inside else support.project(c.pos[:2], self._polygon)
            if not inside and np.linalg.norm(projected - c.pos[:2]) > 1e-9:
                c.pos[:2] = projected
                c.vel[:2] = 0.0
                c.acc[:2] = 0.0
                self.stats["com_projected_steps"] += 1
        for task, frame in ((self.pelvis_task, self.pelvis), (self.torso_task, self.torso)):
            pos, rot, vel, acc = ref.frames[frame]
            task.target.rot, task.target.vel, task.target.acc = rot[k], vel[k, 3:], acc[k, 3:]
        for task, (pos, vel, acc) in zip(self.hand_tasks, self._hand_refs, strict=True):
            task.target.pos, task.target.vel, task.target.acc = pos[k], vel[k], acc[k]
        for i, task in enumerate(self.swing_tasks):
            pos, rot, vel, acc = ref.frames[self.feet[i]]
            task.target.pos, task.target.rot, task.target.vel, task.target.acc = (
                pos[k] + (anchor[0], anchor[1], 0.0),
                rot[k],
                vel[k],
                acc[k],
            )
            task.active = levels[i] == 0.0

    def _plan_com(self, k: int, levels: np.ndarray, target) -> bool:
        """The horizontal CoM target from the ZMP-preview plan (``com_mpc``); False where
        the plan failed (the caller then projects the target as without it)."""
        dyn, cfg, mpc = self._dyn_for_targets, self.config, self.mpc
        last = self.motion.num_frames - 1
        offset = target.pos[:2] - self.ref.com[k, :2]  # the centring's shift, kept over the horizon
        starts = np.minimum(k + self._mpc_offsets[:-1], last)  # each interval's first frame
        com_ref = self.ref.com[np.minimum(k + self._mpc_offsets[1:], last), :2] + offset
        now, heights = [], []  # the corners the QP can load: on the floor (a rolled foot keeps its edge)
        for i in range(len(self.feet)):
            height = self._corner_heights(dyn, i)
            on_floor = height < cfg.touchdown_height
            now.append(self._corner_positions(dyn, i)[on_floor if on_floor.any() else slice(None), :2])
            heights.append(height.min())
        down = tuple(i for i in range(len(self.feet)) if levels[i] > 0.0)
        # a standing foot stays (where the robot's foot is) until the schedule first lifts it
        ahead = self.schedule[k : starts[-1] + 1] < 0.5
        lifts = np.where(ahead.any(axis=0), k + np.argmax(ahead, axis=0), last + 1)
        scheduled = (self.schedule[starts] >= 0.5).tolist()
        stays = ((starts[:, None] < lifts) & (levels > 0.0)).tolist()
        start_list = starts.tolist()
        plan_sources = [tuple(("now", i) for i in down)]
        for j in range(1, mpc.N):
            sources = tuple(
                ("now", i) if stays[j][i] else ("ref", i, start_list[j])
                for i in range(len(self.feet))
                if scheduled[j][i]
            )
            # a flight phase of the reference: the robot stays on its feet
            plan_sources.append(sources or plan_sources[0])
        supports: list = [None] * mpc.N
        for sources in set(plan_sources):  # one hull per distinct support of the plan
            if not sources:
                continue
            steps = [j for j, s in enumerate(plan_sources) if s == sources]
            corners = np.vstack(
                [
                    now[src[1]] if src[0] == "now" else self._ref_corners[src[2], src[1]] + self._anchor
                    for src in sources
                ]
            )
            # standing feet barely move between steps: reuse hulls of corners equal to 0.1 mm
            key = np.round(corners, 4).tobytes()
            if key not in self._mpc_hulls:
                if len(self._mpc_hulls) > 512:
                    self._mpc_hulls.clear()
                hull = support.shrink(support.convex_hull(corners), cfg.mpc_margin)
                inner = support.shrink(hull, cfg.mpc_ref_margin) if cfg.mpc_ref_margin > 0 else hull
                self._mpc_hulls[key] = (support.halfplanes(hull), inner, support.halfplanes(inner))
            planes, inner, inner_planes = self._mpc_hulls[key]
            for j in steps:
                supports[j] = planes
            if inner_planes is None:
                outside = steps
            else:
                inside = (inner_planes[0] @ com_ref[steps].T <= inner_planes[1][:, None]).all(axis=0)
                outside = [j for j, ok in zip(steps, inside, strict=True) if not ok]
            if outside:
                com_ref[outside] = support.project_many(com_ref[outside], inner)
        omega = self._pendulum_omega(dyn, min(heights[i] for i in down) if down else 0.0)
        plan = mpc.plan(dyn.com[:2], dyn.com_vel[:2], omega, com_ref, supports)
        if plan is None:
            self.stats["mpc_failures"] += 1
            return False
        zmp = plan[0]
        target.pos[:2] = dyn.com[:2]
        target.vel[:2] = dyn.com_vel[:2]
        target.acc[:2] = omega**2 * (dyn.com[:2] - zmp)
        return True

    def _centre_com(self, k: int, target) -> float:
        """Blend the CoM target's horizontal part towards the middle of the robot's soles by
        how far they stand from the reference's (``com_centring``); returns the blend."""
        dyn, cfg = self._dyn_for_targets, self.config
        robot_soles = [self._robot_sole(dyn, i) for i in range(len(self.feet))]
        error = max(
            float(np.hypot(*(ref_sole - robot_sole)))
            for ref_sole, robot_sole in zip(self._ref_soles[k] + self._anchor, robot_soles, strict=True)
        )
        span = max(cfg.centring_error_high - cfg.centring_error_low, 1e-9)
        centred = min(max((error - cfg.centring_error_low) / span, 0.0), 1.0)
        if centred > 0.0:
            kept = 1.0 - centred
            target.pos[:2] = kept * target.pos[:2] + centred * sum(robot_soles) / len(robot_soles)
            target.vel[:2] *= kept
            target.acc[:2] *= kept
        return centred

    # ------------------------------------------------------------------ QP
    def _assemble(self, dyn: DynamicsState, levels: np.ndarray, relaxation: str = "") -> QPProblem:
        """The QP; ``relaxation`` "no_joint_limits" drops the joint-limit acceleration
        bounds, "relaxed" also the torque limits and friction pyramids."""
        p, c, nv = self.problem, self.config, self.nv
        relaxed = relaxation == "relaxed"
        rows, targets = [], []
        for task in self.tasks:
            if task.active:
                jac, a_star = task.objective(dyn)
                w = np.sqrt(task.weight)
                rows.append(w * jac)
                targets.append(w * a_star)
        jac_all, a_all = np.vstack(rows), np.concatenate(targets)
        np.matmul(jac_all.T, jac_all, out=self._H_qq)
        self._H_qq_diagonal += c.qdd_regularisation
        np.matmul(jac_all.T, -a_all, out=self._g_q)

        mass, nle = dyn.mass_matrix, dyn.nle
        p.A[:, :] = 0.0
        p.b[:] = 0.0
        p.A[:6, :nv] = mass[:6]
        p.b[:6] = -nle[:6]
        jc_all = self._jc_all
        jc_all[:] = 0.0
        corner_active = np.zeros((len(self.feet), cons.CORNERS_PER_FOOT), dtype=bool)
        per_foot = cons.CORNERS_PER_FOOT * 3
        for i, frame_id in enumerate(self.feet):
            if levels[i] <= 0.0:
                continue
            # a tilted stance foot (heel or toe roll) carries load only on corners near the floor
            on_floor = self._corner_heights(dyn, i) < c.touchdown_height
            corner_active[i] = on_floor if on_floor.any() else True
            jc = cons.contact_jacobian(dyn, frame_id, self.corners[i])
            jc_all[i * per_foot : (i + 1) * per_foot] = jc
            rows_i = slice(6 + 6 * i, 12 + 6 * i)
            p.A[rows_i, :nv] = dyn.frame_jacobian(frame_id)
            p.b[rows_i] = -dyn.frame_drift(frame_id) - c.contact_kd * dyn.frame_velocity(frame_id)
        p.A[:6, nv:] = -jc_all[:, :6].T

        # bounds: joint accelerations from position/velocity limits; corner forces
        idx_v = self._jv
        cfg = self.robot.config
        lb, ub = cons.joint_acceleration_bounds(
            dyn.q[self._jq],
            dyn.v[idx_v],
            cfg.dof_lower,
            cfg.dof_upper,
            cfg.velocity_limit,
            self.dt,
            horizon=c.limit_horizon,
        )
        if relaxation:
            lb, ub = -INF, INF
        p.lb[idx_v], p.ub[idx_v] = lb, ub
        active = corner_active.ravel()
        fz_max = np.repeat(levels, cons.CORNERS_PER_FOOT) * c.max_normal_force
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

    def _torque(self, dyn: DynamicsState, qdd: np.ndarray, forces: np.ndarray) -> np.ndarray:
        idx_v = self._jv
        return dyn.mass_matrix[idx_v] @ qdd + dyn.nle[idx_v] - self._jc_all[:, idx_v].T @ forces

    # ------------------------------------------------------------------ step
    def act(self, state: State, t: float) -> Command:
        k = int(round(t / self.dt))
        timing = self.config.timing
        t0 = time.perf_counter()
        q, v = state_to_pinocchio(self.robot, state)
        dyn = self.dyn.compute(q, v)
        t1 = time.perf_counter()
        levels = self._contact_schedule(state, k, dyn)
        self.last_levels = levels
        self._dyn_for_targets = dyn
        self._set_targets(k, levels)
        problem = self._assemble(dyn, levels)
        t2 = time.perf_counter()
        result = self.solver.solve(problem)
        t3 = time.perf_counter()
        self.stats["steps"] += 1
        if timing:
            self._timing["pinocchio"].append(t1 - t0)
            self._timing["assemble"].append(t2 - t1)
            self._timing["solve"].append(t3 - t2)
        if not result.ok:
            # ProxQP's warm start can report a false infeasibility after the contact set
            # changes: solve the same problem again from a cold start first.
            self.solver.reset_warm_start()
            result = self.solver.solve(problem)
            self.stats["cold_restarts"] += 1
        if not result.ok and self.backup_solver is not None:
            result = self.backup_solver.solve(problem)
            self.stats["backup_solves"] += int(result.ok)
        if not result.ok:
            self.stats["qp_failures"] += 1
            for relaxation in ("no_joint_limits", "relaxed"):
                self.solver.reset_warm_start()
                result = self.solver.solve(self._assemble(dyn, levels, relaxation=relaxation))
                if result.ok:
                    self.stats[f"fallback_{relaxation}"] += 1
                    break
            self.solver.reset_warm_start()
        if not result.ok:
            self.stats["fallback_pd"] += 1
            return self._pd_hold(k)
        qdd, forces = result.x[: self.nv], result.x[self.nv :]
        tau = self._torque(dyn, qdd, forces)
        if not np.all(np.isfinite(tau)):
            self.stats["fallback_pd"] += 1
            return self._pd_hold(k)
        self.last_qdd, self.last_tau = qdd, np.clip(tau, -self.effort, self.effort)
        self.last_forces = forces.reshape(len(self.feet), cons.CORNERS_PER_FOOT, 3)
        # joint impedance around the QP's prediction for the middle of the control period
        dt = self.dt
        qdd_j = qdd[self._jv]
        q_mid = state.dof_pos + state.dof_vel * dt / 2 + qdd_j * dt**2 / 8
        dq_mid = state.dof_vel + qdd_j * dt / 2
        return Command(q=q_mid, dq=dq_mid, kp=self.kp_imp, kd=self.kd_imp, tau=self.last_tau.copy())

    def _pd_hold(self, k: int) -> Command:
        cfg = self.robot.config
        k = min(k + 1, len(self.ref.q) - 1)
        return Command.position(self.ref.q[k][self.robot.idx_q].copy(), cfg.kp, cfg.kd)

    def timing_summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for key, values in self._timing.items():
            if values:
                arr = 1e6 * np.array(values)
                out[key] = {"median_us": float(np.median(arr)), "p90_us": float(np.percentile(arr, 90))}
        return out
