"""Physics-consistent references: the dynamically feasible G1 motion nearest to a clip.

``kungfubot motion optimize SRC --out OUT.npz [--report R.json] [--window S]``. A
whole-body trajectory optimisation over the clip (50 Hz), solved by IPOPT (through
casadi, exact derivatives by its AD) in overlapping windows, each warm-started from the
reference and continuing from the previous window's last two frames. A window that does not
converge so is solved again as one with the window before it, from where that one began (the
state it inherited may be one it cannot recover from); after a window that still fails, the
next starts afresh from the reference, so that each window's verdict is about its own frames:

* variables per frame: the configuration (root position, quaternion, 23 joints) and the
  world-frame forces at the sole corners of each foot scheduled down; velocities and
  accelerations are the configuration's central differences (direct transcription: one
  configuration per frame, so contact and limit constraints act on the frames that are
  written, and there is no separate velocity state to keep consistent);
* constraints at every interior frame: the full-body dynamics with the root's six rows
  unactuated (``robot.casadi_model``: Pinocchio's model, armature included), joint
  torques within ``torque_margin`` of the effort limits, friction pyramids and unilateral
  normal forces, joint position and velocity limits; a standing foot flat on the floor
  and still (one planar pose per stance interval), a swinging sole above the floor by a
  half-sine clearance profile (``swing_clearance``: a controller's swing foot, tracked
  with a few centimetres of error, otherwise scuffs the floor and lands off its footprint);
* cost: the 24 metric bodies' world positions against the reference (what E_g-mpbpe and
  E_mpbpe measure), the joint angles' distance to the reference, accelerations and forces.

The schedule is the reference's contact mask where the reference foot really stands (the
QP's stance test). A window that does not converge is solved again with its
single-support swings whose reference ZMP leaves the stance foot held down (reported as
re-timed); a window that still does not converge is reported and the clip marked
infeasible, never written as feasible.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace

import numpy as np

from motion.contact import MIN_SWING_TIME, clean_stance, reference_stance, swing_clearance
from motion.format import RobotMotion
from motion.optimize_nlp import CORNERS, WindowNLP
from motion.optimize_report import OptimizeReport, WindowReport, summarise
from robot import rotations, support
from robot.config import GRAVITY
from robot.model import RobotModel, default_robot


@dataclass
class OptimizeConfig:
    fps: float = 50.0
    window: float = 2.0  # [s]
    overlap: float = 0.5  # [s] of each window re-solved by the next
    body_weight: float = 1.0  # per metric body, on its squared position error [1/m^2]
    joint_weight: float = 1e-3  # on the squared joint-angle distance to the reference [1/rad^2]
    acceleration_weight: float = 1e-6  # on squared joint and root accelerations
    force_weight: float = 1e-8  # on squared corner forces [1/N^2]
    # on the squared change of each corner force from one frame to the next [1/N^2]: a plan
    # that loads or unloads a foot within a frame (a one-frame push-off) asks a controller
    # for a jump of the ground force it cannot make (0: off; within each window: a jump at a
    # window's first frame against the previous window's forces is not costed)
    force_rate_weight: float = 0.0
    mu: float = 0.7  # friction cone the plan may use (the floor has 1.0), as its inscribed pyramid
    sole_margin: float = 0.01  # corners moved inwards from the foot box [m]
    swing_clearance: float = 0.05  # [m] a swinging sole's least height at mid-swing (0: the floor)
    torque_margin: float = 0.95  # joint torques within this share of the effort limits
    # [rad] joint angles kept this far inside their limits (at most a quarter of the range): a
    # plan that turns a joint round on its stop within one frame asks a controller, which
    # brakes before a limit, for what it cannot do (0: the limits themselves)
    joint_margin: float = 0.0
    # [s] each joint's position, velocity and acceleration at a frame keep it inside its
    # limits over this horizon (q + v T + a T^2 / 2), the QP's own braking rule (its
    # ``limit_horizon``), so the plan approaches a stop no faster than the QP will (0: off)
    braking_horizon: float = 0.0
    # the largest horizontal component of gravity in the root's frame (sine of the pelvis's
    # tilt): the bench ends a rollout as fallen past 0.8 (PBHC's rule), so a plan that tilts
    # further cannot be tracked to its end by any controller (Side_kick's reference reaches
    # 0.91); 0: off
    max_tilt: float = 0.0
    stance_max_speed: float = 0.5  # the QP's stance test: reference foot slower than this [m/s] ...
    stance_max_height: float = 0.05  # ... and its sole lower than this [m]
    # frames with no foot standing whose CoM does not fall freely are not a flight: the feet
    # the contact mask marks stand through them (motion.contact.keep_false_flights_down)
    keep_false_flights_down: bool = True
    # a swing shorter than this is a flicker of the mask: the foot stays down [s] (0: off)
    min_swing_time: float = MIN_SWING_TIME
    max_iter: int = 500
    tolerance: float = 1e-6
    hessian: str = "exact"  # IPOPT's hessian_approximation: "exact" or "limited-memory" (L-BFGS)
    expand: bool = True  # the whole NLP as casadi SX (scalar) expressions: slower setup, faster derivatives
    # the per-frame dynamics' Jacobian and Hessian from C compiled with gcc (cached on disk,
    # motion.optimize_compiled): the same derivatives, several times faster to evaluate
    compiled: bool = False
    threads: int = field(
        default_factory=lambda: os.cpu_count() or 1
    )  # for the per-frame dynamics and derivatives


def configurations(robot: RobotModel, motion: RobotMotion) -> np.ndarray:
    """Pinocchio configurations (T, nq), quaternions made continuous (no sign flips)."""
    qs = np.stack(
        [
            robot.configuration(*frame)
            for frame in zip(motion.root_pos, motion.root_quat, motion.dof_pos, strict=True)
        ]
    )
    for t in range(1, len(qs)):
        if qs[t, 3:7] @ qs[t - 1, 3:7] < 0:
            qs[t, 3:7] *= -1.0
    return qs


def reference_schedule(
    robot: RobotModel, motion: RobotMotion, config: OptimizeConfig
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Stance per frame and foot (T, feet) bool: the mask where the reference foot stands,
    cleaned by ``motion.contact.clean_stance`` (flights the reference does not fall through
    kept down, mask flickers held); and the flights kept down, [start, stop)."""
    from motion.dynamics_filter import com_path

    feet = robot.config.feet_bodies
    pos = robot.body_positions(motion.root_pos, motion.root_quat, motion.dof_pos, feet)
    sole = -support.sole_points(robot)[feet[0]][0, 2]
    stance = reference_stance(
        pos, motion.contact_mask, sole, motion.fps, config.stance_max_speed, config.stance_max_height
    )
    return clean_stance(
        stance, motion.contact_mask, pos[..., 2] - sole, com_path(motion, robot)[:, 2], motion.fps,
        config.keep_false_flights_down, config.min_swing_time,
    )  # fmt: skip


def window_clearance(stance: np.ndarray, window_stance: np.ndarray, start: int, peak: float) -> np.ndarray:
    """``swing_clearance`` of a window's schedule, each swing's profile taken over the whole
    clip (the clip's ``stance`` with the window's frames replaced), so a swing the window
    cuts keeps the heights it has in the neighbouring windows."""
    context = stance.copy()
    context[start : start + len(window_stance)] = window_stance
    return swing_clearance(context, peak)[start : start + len(window_stance)]


def _solve_window(
    problem: WindowNLP,
    ref_q: np.ndarray,
    ref_bodies: np.ndarray,
    stance: np.ndarray,
    fixed: np.ndarray | None,
    guess: np.ndarray,
    clearance: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """One window: ``ref_q`` (K, nq), ``ref_bodies`` (K, 24, 3), ``stance`` (K, feet);
    ``fixed`` (2, nq): the first two frames, held (None in the first window); ``clearance``
    (K, feet): the least sole height of a swinging foot [m]. Every
    per-frame term is a casadi map over the frames, and the schedule lives in the bounds:
    the derivatives are built once per window shape, not once per frame."""
    config, robot = problem.config, problem.robot
    cfg = robot.config
    n_frames, nq = ref_q.shape
    n_feet, per_foot = len(problem.feet), 3 * CORNERS
    nf = per_foot * n_feet
    inner = n_frames - 2
    solver, check = problem.solver(n_frames)
    down = stance.reshape(-1)  # frame-major, feet inner: the columns of the feet terms
    both = (stance[1:] & stance[:-1]).reshape(-1)
    bounds = [  # in the order of WindowNLP.solver's constraints
        (np.zeros((6, inner)), np.zeros((6, inner))),
        (np.tile(-config.torque_margin * cfg.effort_limit[:, None], inner), np.tile(config.torque_margin * cfg.effort_limit[:, None], inner)),
        (np.tile(-cfg.velocity_limit[:, None], inner), np.tile(cfg.velocity_limit[:, None], inner)),
        (np.ones(n_frames), np.ones(n_frames)),
        (np.full(4 * (nf // 3) * n_frames, -np.inf), np.zeros(4 * (nf // 3) * n_frames)),
        (np.where(down, 0.0, -np.inf), np.where(down, 0.0, np.inf)),
        (np.tile(np.where(down, 0.0, -np.inf), (2, 1)), np.tile(np.where(down, 0.0, np.inf), (2, 1))),
        (np.tile(np.where(down, -np.inf, clearance.reshape(-1)), (4, 1)), np.full((4, down.size), np.inf)),
        (np.tile(np.where(both, 0.0, -np.inf), (2, 1)), np.tile(np.where(both, 0.0, np.inf), (2, 1))),
        (np.where(both, 0.0, -np.inf), np.where(both, 0.0, np.inf)),
    ]  # fmt: skip
    if config.braking_horizon > 0:
        bounds.append((np.tile(cfg.dof_lower[:, None], inner), np.tile(cfg.dof_upper[:, None], inner)))
    if config.max_tilt > 0:
        bounds.append((np.full((2, n_frames), -config.max_tilt), np.full((2, n_frames), config.max_tilt)))
    lbg = np.concatenate([np.reshape(lb, -1, order="F") for lb, _ in bounds])
    ubg = np.concatenate([np.reshape(ub, -1, order="F") for _, ub in bounds])
    margin = np.minimum(config.joint_margin, 0.25 * (cfg.dof_upper - cfg.dof_lower))
    lbq = np.tile(np.concatenate([np.full(7, -np.inf), cfg.dof_lower + margin]), (n_frames, 1))
    ubq = np.tile(np.concatenate([np.full(7, np.inf), cfg.dof_upper - margin]), (n_frames, 1))
    if fixed is not None:
        lbq[:2], ubq[:2] = fixed, fixed
    force_lb = np.zeros((n_frames, nf))
    force_ub = np.zeros((n_frames, nf))
    for i in range(n_feet):  # a standing foot's corners push (fz >= 0), a swinging one's are zero
        cols = slice(per_foot * i, per_foot * (i + 1))
        force_lb[:, cols] = np.where(stance[:, i, None], np.tile([-np.inf, -np.inf, 0.0], CORNERS), 0.0)
        force_ub[:, cols] = np.where(stance[:, i, None], np.inf, 0.0)
    f0 = np.zeros((n_frames, nf))
    share = robot.mass * GRAVITY / CORNERS
    for k in range(n_frames):
        standing = np.flatnonzero(stance[k])
        for i in standing:
            f0[k, per_foot * i + 2 : per_foot * (i + 1) : 3] = share / len(standing)
    parameters = np.concatenate(
        [np.hstack(list(ref_bodies)).reshape(-1, order="F"), ref_q[:, 7:].reshape(-1)]
    )
    start = guess.copy()
    if fixed is not None:
        start[:2] = fixed
    result = solver(
        x0=np.concatenate([start.reshape(-1), f0.reshape(-1)]),
        lbx=np.concatenate([lbq.reshape(-1), force_lb.reshape(-1)]),
        ubx=np.concatenate([ubq.reshape(-1), force_ub.reshape(-1)]),
        lbg=lbg, ubg=ubg, p=parameters,
    )  # fmt: skip
    stats = solver.stats()
    solution = np.array(result["x"]).ravel()
    q_opt = solution[: nq * n_frames].reshape(n_frames, nq)
    f_opt = solution[nq * n_frames :].reshape(n_frames, nf)
    tau_opt = np.array(check(q_opt.T, f_opt.T))
    info = {
        "status": str(stats.get("return_status", "")),
        "success": bool(stats.get("success", False)),
        "iterations": int(stats.get("iter_count", 0)),
        "root_residual": float(np.abs(tau_opt[:6]).max()),
        "torque_ratio": float((np.abs(tau_opt[6:]) / cfg.effort_limit[:, None]).max()),
    }
    return q_opt, f_opt, info


def optimize(motion: RobotMotion, config: OptimizeConfig | None = None, robot: RobotModel | None = None,
             source: str = "", progress: bool = False) -> tuple[RobotMotion, np.ndarray, OptimizeReport]:  # fmt: skip
    """The optimised motion (at ``config.fps``, its contact mask the schedule), its sole-corner
    forces (T, feet, 4, 3) [N, world frame; at ``sole_points(margin=sole_margin)``] and the
    report."""
    from motion.feasibility import check_feasibility, infeasible_swings

    config = config or OptimizeConfig()
    robot = robot or default_robot()
    started = time.perf_counter()
    ref = motion.resample(config.fps)
    n = ref.num_frames
    ref_q = configurations(robot, ref)
    ref_bodies = robot.body_positions(ref.root_pos, ref.root_quat, ref.dof_pos)
    stance, kept_down = reference_schedule(robot, ref, config)
    problem = WindowNLP(robot, config)
    size = max(int(round(config.window * config.fps)), 8)
    step = max(size - int(round(config.overlap * config.fps)), 4)
    solved = ref_q.copy()
    forces = np.zeros((n, 3 * CORNERS * len(problem.feet)))
    windows: list[WindowReport] = []
    starts = list(range(0, max(n - 2, 1), step))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(starts), desc="optimize", unit="window")

    def solve(a: int, b: int, span_stance: np.ndarray, held: np.ndarray | None, guess: np.ndarray):
        """Frames ``a:b`` with their schedule, held first frames and warm start."""
        clearance = window_clearance(stance, span_stance, a, config.swing_clearance)
        return _solve_window(problem, ref_q[a:b], ref_bodies[a:b], span_stance, held, guess, clearance)

    for start in starts:
        stop = min(start + size, n)
        if stop - start < 4:
            break
        window_stance = stance[start:stop].copy()
        # after a window that failed, start afresh from the reference: held to a solution that
        # is not one, the next window would fail for its predecessor's frames, not its own
        free_start = start == 0 or not windows[-1].success
        fixed = None if free_start else solved[start : start + 2]
        guess = ref_q[start:stop] if free_start else solved[start:stop]
        clock = time.perf_counter()
        q, f, info = solve(start, stop, window_stance, fixed, guess)
        retimed: list = []
        if not info["success"]:  # hold down the swings the reference itself cannot balance
            outside = check_feasibility(ref.slice(start, stop), robot).zmp_outside_m
            retimed = infeasible_swings(window_stance.astype(float), outside, peak=0.05)
            for foot, a, b in retimed:
                window_stance[a:b, foot] = True
            if retimed:
                q, f, info = solve(start, stop, window_stance, fixed, guess)
        commit = stop if stop == n else min(start + step, n)
        merged, retimed_frames = False, [(int(a), start + int(b), start + int(c)) for a, b, c in retimed]
        seconds = 0.0
        if not info["success"] and not free_start and not windows[-1].merged:
            # held to the previous window's last frames, this one may have inherited a state it
            # cannot recover from: solve both windows as one, from where the previous one began
            previous = windows[-1]
            held = (
                None
                if previous.start == 0 or previous.free_start
                else solved[previous.start : previous.start + 2]
            )
            # the schedule as committed so far (the previous window's re-timed swings kept), this
            # window's own frames as scheduled: its re-timing did not make it converge
            span_stance = stance[previous.start : stop].copy()
            q_m, f_m, info_m = solve(previous.start, stop, span_stance, held, solved[previous.start : stop])
            if info_m["success"]:  # the previous window's report gives way to the pair's
                merged, free_start, seconds = True, previous.free_start, previous.seconds
                retimed_frames = previous.retimed_swings
                windows.pop()
                start, window_stance, q, f, info = previous.start, span_stance, q_m, f_m, info_m
        solved[start:stop] = q
        # a window's first frame is not in its dynamics (its forces are free there): after the
        # first window, that frame keeps the previous window's forces, which balance it
        first = 0 if start == 0 else 1
        forces[start + first : stop] = f[first:]
        stance[start:commit] = window_stance[: commit - start]
        windows.append(WindowReport(
            start=start, stop=stop, status=info["status"], success=info["success"], iterations=info["iterations"],
            free_start=start > 0 and free_start, merged=merged,
            seconds=seconds + time.perf_counter() - clock, retimed_swings=retimed_frames,
            max_root_residual=info["root_residual"], peak_torque_ratio=info["torque_ratio"],
        ))  # fmt: skip
        if bar is not None:
            bar.update()
        if stop == n:
            break
    if bar is not None:
        bar.close()
    out = replace(
        ref,
        root_pos=solved[:, 0:3].copy(),
        root_quat=rotations.xyzw_to_wxyz(
            solved[:, 3:7] / np.linalg.norm(solved[:, 3:7], axis=1, keepdims=True)
        ),
        dof_pos=solved[:, 7:].copy(),
        contact_mask=stance.astype(float),
    )
    if n > 2:  # the clip's own first and last frames are in no window's dynamics: their neighbours'
        forces[0], forces[-1] = forces[1], forces[-2]
    corner_forces = forces.reshape(n, len(problem.feet), CORNERS, 3)
    pos, rot = robot.body_poses(out.root_pos, out.root_quat, out.dof_pos, problem.feet)
    corners = np.stack(
        [support.world_corners(problem.corners[i], pos[:, i], rot[:, i]) for i in range(len(problem.feet))],
        axis=1,
    )
    out.contact_wrench = support.corner_wrench(corners, pos, corner_forces)  # what a controller can follow
    report = summarise(robot, problem.feet, problem.corners, ref, out, forces, stance, windows, source)
    report.kept_down_flights = [list(run) for run in kept_down]
    # a controller may take this motion's steps as they are (wbc.schedule: no swing skipping)
    out.meta = {**ref.meta, "dynamically_feasible": report.feasible}
    report.seconds = time.perf_counter() - started
    return out, corner_forces, report
