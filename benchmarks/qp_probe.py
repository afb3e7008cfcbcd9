"""``python -m benchmarks.qp_probe MOTION [MOTION ...] [--set KEY=VALUE ...] [--seeds N] [--workers N] [--trace A:B] [--grid KEY=V1,V2 ...]``.

The QP controller on motions (names, files or folders) with ``QPConfig`` fields
overridden: ELR, E_mpbpe and the controller's counters per seed (initial joint noise
0.02 rad), then per motion the mean ELR, the ELR per seed and the mean E_mpbpe. ``--trace A:B`` also prints,
for seed 0 without noise (``--trace-seed S``: seed S's initial joint noise) and every third control step in [A, B)
(``--trace-every N``: every N-th), what decides a fall: the reference's
contact mask and its ZMP margin and peak torque ratio (``check_feasibility``), the robot's
foot errors, the floor load per foot, the distances of the CoM and of the measured CoP
(from MuJoCo's contacts) to the robot's real double support (negative: inside), and of
the CoM to each foot alone, each foot's force-bound level, and the lowest sole corner of
the robot's and the reference's feet; with ``--trace-tasks`` also each task's cost at the
applied solution and the CoM's horizontal acceleration asked for against delivered.
``--grid`` runs every combination of the listed
``QPConfig`` values (on top of ``--set``) and prints one row per combination: ELR and
E_mpbpe per seed and their means. ``--control-hz`` runs the world (and the QP) at another
control rate than the robot config's 50 Hz. ``--swings`` instead lists each motion's
single-support swings with the reference ZMP's peak and share outside the standing foot,
the peak torque ratio, and whether the QP's rules skip them.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import mujoco
import numpy as np

INIT_DOF_NOISE = 0.02  # initial joint perturbation of every rollout [rad]


def _parse_overrides(items: list[str]) -> dict:
    from wbc.config import qp_config_overrides

    try:
        return qp_config_overrides(items)
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc


def task_costs(controller) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    """Each active task's cost ``w |J qdd - a*|^2`` at the solution just applied, and the CoM
    task's horizontal acceleration asked for and the one the QP delivered."""
    dyn, qdd = controller.last_dyn, controller.last_qdd
    costs = {}
    for task in controller.tasks.all:
        if task.active:
            jac, a_star = task.objective(dyn)
            residual = jac @ qdd - a_star
            costs[task.name] = float(task.weight * residual @ residual)
    jac, a_star = controller.tasks.com.objective(dyn)
    return costs, a_star[:2], (jac @ qdd)[:2]


def _task_line(controller) -> str:
    costs, asked, got = task_costs(controller)
    listed = ", ".join(f"{name} {cost:.0f}" for name, cost in costs.items())
    return f"        task costs: {listed}; CoM xy acc asked {np.round(asked, 2)} got {np.round(got, 2)} m/s^2"


def _trace(
    motion,
    config,
    start: int,
    stop: int,
    seed: int | None = None,
    tasks: bool = False,
    every: int = 3,
    control_hz: int | None = None,
) -> None:
    from motion.feasibility import check_feasibility
    from robot import support
    from robot.model import default_robot
    from robot.support import sole_points
    from sim.rollout import initial_dof_noise
    from sim.world import World, WorldConfig
    from wbc.controller import QPController

    world = World(world_config=WorldConfig(control_hz=control_hz))
    ref = motion.resample(world.control_hz)
    robot = default_robot()
    feet = robot.config.feet_bodies
    ref_feet = robot.body_positions(ref.root_pos, ref.root_quat, ref.dof_pos, feet)
    feasibility = check_feasibility(ref)
    corners = sole_points(robot)
    noise = np.zeros(ref.dof_pos.shape[1])
    if seed is not None:
        noise = initial_dof_noise(seed, INIT_DOF_NOISE, ref.dof_pos.shape[1])
    state = world.reset(
        ref.root_pos[0],
        ref.root_quat[0],
        ref.dof_pos[0] + noise,
        ref.root_lin_vel[0],
        ref.root_ang_vel[0],
        ref.dof_vel[0],
    )
    controller = QPController(config)
    controller.reset(ref, state)
    wrench = np.zeros(6)
    print(
        f"{'frame':>5} {'mask':>9} {'ref ZMP':>8} {'ref tau':>8} {'foot err L/R mm':>16} {'load L/R N':>12}"
        f" {'CoM':>6} {'CoP':>6} {'CoM-L':>6} {'CoM-R':>6} {'level L/R':>10} {'sole z L/R mm':>14} {'ref z L/R':>10}"
        "  (CoM, CoP, CoM-L, CoM-R: mm to support, <0 inside)  events"
    )
    previous = dict(controller.stats)
    for k in range(min(stop, ref.num_frames - 1)):
        state = world.step(controller.act(state, k * world.control_dt))
        events = {
            key: v - previous.get(key, 0)
            for key, v in controller.stats.items()
            if key != "steps" and v != previous.get(key, 0)
        }
        previous = dict(controller.stats)
        fell = world.has_fallen(state)
        if (k >= start and (k - start) % every == 0) or fell:
            d = world.data
            cop, load = np.zeros(2), 0.0
            for i in range(d.ncon):
                mujoco.mj_contactForce(world.model, d, i, wrench)
                cop += wrench[0] * d.contact[i].pos[:2]
                load += wrench[0]
            cop /= max(load, 1e-9)
            soles, sole_z = [], []
            for body in feet:
                b = world.model.body(body).id
                points = support.world_corners(corners[body], d.xpos[b], d.xmat[b].reshape(3, 3))
                soles.append(points[:, :2])
                sole_z.append(1000 * points[:, 2].min())
            ref_z = [1000 * (ref_feet[k, j, 2] + corners[body][:, 2].min()) for j, body in enumerate(feet)]
            levels = controller.last_levels
            both = support.support_polygon(soles)
            mujoco.mj_comPos(world.model, d)
            com = d.subtree_com[1][:2]  # body 1: the pelvis, root of the whole robot
            foot_err = [
                1000 * np.linalg.norm(d.xpos[world.model.body(b).id][:2] - ref_feet[k, j, :2])
                for j, b in enumerate(feet)
            ]
            print(
                f"{k:5d} {ref.contact_mask[k]!s:>9} {1000 * feasibility.zmp_outside_m[k]:8.0f}"
                f" {feasibility.torque_ratio[k].max():8.2f} {foot_err[0]:8.0f}{foot_err[1]:8.0f}"
                f" {state.foot_force[0]:6.0f}{state.foot_force[1]:6.0f}"
                f" {1000 * support.signed_distance(com, both):6.0f} {1000 * support.signed_distance(cop, both):6.0f}"
                f" {1000 * support.signed_distance(com, support.convex_hull(soles[0])):6.0f}"
                f" {1000 * support.signed_distance(com, support.convex_hull(soles[1])):6.0f}"
                f" {levels[0]:5.2f}{levels[1]:5.2f} {sole_z[0]:7.0f}{sole_z[1]:7.0f} {ref_z[0]:5.0f}{ref_z[1]:5.0f}"
                f"  {events or ''}"
            )
            if tasks:
                print(_task_line(controller))
        if fell:
            print(f"fell at frame {k}")
            break


def _swing_table(motion, config) -> str:
    """Per single-support swing of the QP's schedule (before any skip): frames, foot, the
    reference ZMP's peak distance outside the standing foot and the share of frames over
    ``skip_swing_share_zmp``, the peak torque ratio, and whether today's rules skip it."""
    from motion.feasibility import check_feasibility, single_support_swings
    from sim.world import World
    from wbc.controller import QPController

    ref = motion.resample(World().control_hz)
    controller = QPController(config)
    controller.reset(ref, World().reset(ref.root_pos[0], ref.root_quat[0], ref.dof_pos[0]))
    schedule = controller.schedule.reference_stance.astype(float)  # the reference's, before any skip
    report = check_feasibility(ref)
    outside = np.nan_to_num(report.zmp_outside_m, nan=0.0)
    torque = report.torque_ratio.max(axis=1)
    every = single_support_swings(schedule)
    skipped = set(controller.schedule.skipped_swings)
    cut = config.schedule.skip_swing_share_zmp
    lines = [
        f"{motion.name}: {len(every)} single-support swings, {len(skipped)} skipped",
        f"{'frames':>11} {'foot':>5} {'ZMP peak out':>13} {f'share > {1000 * cut:.0f} mm':>14} {'peak torque':>12}  skipped",
    ]
    for foot, start, end in sorted(every, key=lambda s: s[1]):
        part = slice(start, end)
        lines.append(
            f"{start:5d}-{end:<5d} {controller.robot.config.feet_bodies[foot].split('_')[0]:>5}"
            f" {1000 * outside[part].max():10.0f} mm"
            f" {(outside[part] > cut).mean():13.0%} {torque[part].max():11.2f}x  {'yes' if (foot, start, end) in skipped else ''}"
        )
    return "\n".join(lines)


def _rollout_job(job: tuple[str, dict, int, int | None]) -> tuple[float, float, dict]:
    from motion.io import load_motion
    from motion.metrics import tracking_metrics
    from sim.rollout import rollout
    from sim.world import WorldConfig
    from wbc.config import qp_config
    from wbc.controller import QPController

    motion_arg, overrides, seed, control_hz = job
    traj = rollout(
        QPController(qp_config(**overrides)),
        load_motion(motion_arg),
        seed=seed,
        init_dof_noise=INIT_DOF_NOISE,
        world_config=WorldConfig(control_hz=control_hz),
    )
    error = tracking_metrics(traj.achieved, traj.reference).as_dict()["E_mpbpe_mm"]
    return traj.elr, error, traj.stats


def main(argv: list[str] | None = None) -> int:
    from benchmarks.bench import expand_motions
    from motion.io import load_motion
    from wbc.config import qp_config

    parser = argparse.ArgumentParser(prog="python -m benchmarks.qp_probe", description=__doc__)
    parser.add_argument("motions", nargs="+", help="names, files or folders")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="QPConfig overrides")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=1, help="rollouts in parallel processes")
    parser.add_argument("--trace", help="START:STOP control steps to trace (first motion, seed 0, no noise)")
    parser.add_argument(
        "--trace-seed", type=int, help="trace with this seed's initial joint noise (as the rollouts draw it)"
    )
    parser.add_argument(
        "--trace-tasks",
        action="store_true",
        help="also print each task's cost and the CoM acceleration asked for against the one delivered",
    )
    parser.add_argument("--trace-every", type=int, default=3, help="trace every N-th control step")
    parser.add_argument(
        "--swings",
        action="store_true",
        help="list each motion's single-support swings: ZMP peak and share outside, torque, skipped",
    )
    parser.add_argument(
        "--control-hz",
        type=int,
        help="world control rate (default: the robot config's 50 Hz; must divide the physics rate)",
    )
    parser.add_argument(
        "--grid", nargs="*", default=[], metavar="KEY=V1,V2", help="QPConfig values to combine"
    )
    args = parser.parse_args(argv)
    motions = expand_motions(args.motions)
    base = _parse_overrides(args.set)
    if args.swings:
        for motion_arg in motions:
            print(_swing_table(load_motion(motion_arg), qp_config(**base)))
        return 0
    pool = None
    if args.workers > 1:
        import multiprocessing

        pool = multiprocessing.get_context("spawn").Pool(args.workers)

    def run(overrides: dict, verbose: bool) -> dict[str, list[tuple[float, float]]]:
        jobs = [(m, overrides, seed, args.control_hz) for m in motions for seed in range(args.seeds)]
        results = pool.map(_rollout_job, jobs) if pool else [_rollout_job(j) for j in jobs]
        out: dict[str, list[tuple[float, float]]] = {}
        for (motion_arg, _, seed, _), (elr, error, stats) in zip(jobs, results, strict=True):
            out.setdefault(motion_arg, []).append((elr, error))
            if verbose:
                print(f"{Path(motion_arg).stem} seed {seed}: ELR {elr:.2f}  E_mpbpe {error:.1f} mm  {stats}")
        return out

    def summary(rows: dict[str, list[tuple[float, float]]]) -> str:
        cells = []
        for motion_arg, per_seed in rows.items():
            elr, err = np.array(per_seed).T
            cells.append(
                f"{Path(motion_arg).stem} ELR {elr.mean():.2f} [{' '.join(f'{e:.2f}' for e in elr)}]"
                f" E_mpbpe {err.mean():.1f}"
            )
        return " | ".join(cells)

    try:
        if args.grid:
            keys = [item.partition("=")[0] for item in args.grid]
            values = [item.partition("=")[2].split(",") for item in args.grid]
            print(f"{' '.join(keys)} | per motion: mean ELR [per seed] mean E_mpbpe (mm)")
            for combo in itertools.product(*values):
                overrides = _parse_overrides([f"{k}={v}" for k, v in zip(keys, combo, strict=True)])
                print(f"{' '.join(combo)} | {summary(run({**base, **overrides}, verbose=False))}", flush=True)
        else:
            print(summary(run(base, verbose=True)))
    finally:
        if pool:
            pool.close()
            pool.join()
    if args.trace:
        start, _, stop = args.trace.partition(":")
        _trace(
            load_motion(motions[0]),
            qp_config(**base),
            int(start),
            int(stop),
            args.trace_seed,
            args.trace_tasks,
            args.trace_every,
            args.control_hz,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
