"""The report of a trajectory optimisation (``motion.optimize``): per window and for the clip,
the distance to the original, the largest dynamics residual, the peak torque ratio, the
centre-of-pressure margin, the solver's status, iterations and time."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from robot import support


@dataclass
class WindowReport:
    start: int
    stop: int
    status: str
    success: bool
    iterations: int
    seconds: float
    retimed_swings: list = field(default_factory=list)
    max_root_residual: float = 0.0  # [N or N m], largest of the six unactuated rows
    peak_torque_ratio: float = 0.0
    min_zmp_margin_mm: float = 0.0  # the forces' centre of pressure inside the stance corners (>0)
    # not held to the previous window's frames (that window did not converge): solved from the
    # reference alone, its verdict is about its own frames
    free_start: bool = False
    # solved as one with the window before it, from where that one began: held to that
    # window's last frames, this one alone did not converge
    merged: bool = False


@dataclass
class OptimizeReport:
    source: str
    frames: int
    fps: float
    feasible: bool
    windows: list[WindowReport]
    distance_mm_mean: float = 0.0  # metric bodies, world frame, against the original
    distance_mm_per_body: dict = field(default_factory=dict)
    kept_down_flights: list = field(default_factory=list)  # [start, stop) frames, not flights
    max_root_residual: float = 0.0
    peak_torque_ratio: float = 0.0
    min_zmp_margin_mm: float = 0.0
    seconds: float = 0.0
    failed_frames: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


def summarise(robot, feet, corners_local, ref, out, forces, stance, windows, source) -> OptimizeReport:
    """The clip's report from its windows': distance to the original per metric body, the
    forces' centre-of-pressure margin per window, the worst residual and torque ratio, and the
    frames of the windows that did not converge (``feasible`` False where any)."""
    bodies = robot.config.metric_bodies
    error = np.linalg.norm(
        robot.body_positions(out.root_pos, out.root_quat, out.dof_pos) - robot.body_positions(ref.root_pos, ref.root_quat, ref.dof_pos),
        axis=-1,
    )  # fmt: skip
    pos, rot = robot.body_poses(out.root_pos, out.root_quat, out.dof_pos, feet)
    per_foot = forces.shape[1] // len(feet)  # 3 force components a sole corner
    for window in windows:
        margins = []
        for t in range(window.start + 1, window.stop - 1):
            down = np.flatnonzero(stance[t])
            if not len(down):
                continue
            corners = [support.world_corners(corners_local[i], pos[t, i], rot[t, i]) for i in down]
            fz = np.concatenate([forces[t, per_foot * i + 2 : per_foot * (i + 1) : 3] for i in down])
            if fz.sum() <= 1e-6:
                continue
            cop = (np.vstack(corners)[:, :2] * fz[:, None]).sum(axis=0) / fz.sum()
            margins.append(-support.signed_distance(cop, support.support_polygon(corners)))
        window.min_zmp_margin_mm = 1000.0 * float(min(margins)) if margins else 0.0
    failed = [w for w in windows if not w.success]
    return OptimizeReport(
        source=source, frames=out.num_frames, fps=out.fps, feasible=not failed, windows=windows,
        distance_mm_mean=1000.0 * float(error.mean()),
        distance_mm_per_body={b: 1000.0 * float(error[:, j].mean()) for j, b in enumerate(bodies)},
        max_root_residual=max((w.max_root_residual for w in windows), default=0.0),
        peak_torque_ratio=max((w.peak_torque_ratio for w in windows), default=0.0),
        min_zmp_margin_mm=min((w.min_zmp_margin_mm for w in windows), default=0.0),
        failed_frames=[[w.start, w.stop] for w in failed],
    )  # fmt: skip
