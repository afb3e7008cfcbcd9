"""``kungfubot bench``: controllers x motions x seeds, the same rollout and the same metrics.

Writes to the output folder:

* ``results.json``: every rollout (or the error that stopped it), with its settings;
* ``metrics.csv``: one row per controller x motion, mean and std over seeds;
* ``metrics.md``: the paper's Table 1 layout, grouped by tier (easy / medium / hard),
  mean +- std, the best value per column and tier in bold;
* ``summary.png``: one bar chart per metric, controllers side by side per motion.

A controller spec or motion that cannot be built (unknown name, missing checkpoint, a
file that fails validation) becomes an error row in every output; the rest carry on.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tomllib
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.report import (
    PUSH,
    TIERS,
    aggregate,
    markdown_table,
    push_markdown,
    push_table,
    summary_plot,
    write_csv,
)
from robot.config import assets_dir, robot_name
from sim.rollout import BENCH_INIT_NOISE

MOTION_SUFFIXES = (".npz", ".pkl", ".csv")


@dataclass
class Job:
    controller: str
    motion: str
    seed: int
    init_noise: float
    dr: bool
    pushes: bool
    score_frames: int | None = None  # score only the first N reference frames of the whole-clip rollout
    push_velocity: float = PUSH.push_velocity  # PBHC's push: a 0.1 m/s velocity kick ...
    push_interval: tuple[float, float] = PUSH.push_interval  # ... every 5-10 s
    # the motion the metrics compare with, if not the tracked one: e.g. the original of a
    # clip `motion optimize` made feasible (the robot tracks the optimised one)
    score_against: str = ""


def default_controllers() -> list[str]:
    """``pd``, ``qp`` and every RL / residual checkpoint shipped under ``assets/policies``."""
    specs = ["pd", "qp"]
    shipped = assets_dir() / "policies"
    if shipped.is_dir():
        for ckpt in sorted(shipped.glob("*/*.pt")):
            kind = "residual" if "residual" in ckpt.parent.name else "rl"
            specs.append(f"{kind}:{ckpt}")
    return specs


def expand_motions(items: list[str]) -> list[str]:
    """Names, files and folders (every motion file inside) -> motion arguments."""
    out = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            out.extend(str(p) for p in sorted(path.iterdir()) if p.suffix in MOTION_SUFFIXES)
        else:
            out.append(item)
    return out


def motion_tier(motion, label: str) -> str:
    if motion is not None and motion.meta.get("tier") in TIERS:
        return motion.meta["tier"]
    table = tomllib.loads((assets_dir() / "tiers.toml").read_text())["tiers"]
    return table.get(Path(label).stem, "unknown")


def run_job(job: Job) -> dict:
    """One rollout, in a worker process. Never raises: errors become the row's ``error``."""
    from benchmarks.controllers import make_controller
    from motion.io import load_motion
    from motion.metrics import tracking_metrics
    from sim.randomization import DomainRandomization, pushes_only
    from sim.rollout import rollout
    from sim.world import WorldConfig

    row = {"controller": job.controller, "motion": job.motion, "seed": job.seed, "tier": "unknown"}
    motion = None
    try:
        motion = load_motion(job.motion)
        row["tier"] = motion_tier(motion, job.motion)
        rng = np.random.default_rng(10_000 + job.seed)
        if job.dr:
            randomisation = DomainRandomization(
                pushes=job.pushes, push_velocity=job.push_velocity, push_interval=job.push_interval
            )
            world_config = randomisation.sample(rng, motion.duration)
        elif job.pushes:
            world_config = pushes_only(rng, motion.duration, job.push_velocity, job.push_interval)
        else:
            world_config = WorldConfig()
        controller = make_controller(job.controller)
        start = time.perf_counter()
        traj = rollout(
            controller, motion, seed=job.seed, world_config=world_config, init_dof_noise=job.init_noise
        )
        achieved, reference = traj.achieved, traj.reference
        if job.score_against:
            row["scored_against"] = job.score_against
            from benchmarks.track import same_frames

            reference = same_frames(load_motion(job.score_against), reference)
        if job.score_frames is not None:
            reference = reference.slice(0, min(job.score_frames, reference.num_frames))
            achieved = achieved.slice(0, min(achieved.num_frames, reference.num_frames))
        metrics = tracking_metrics(achieved, reference)
        row.update(
            fell=traj.fell and metrics.frames < reference.num_frames,
            elr=metrics.elr,
            frames=metrics.frames,
            reference_frames=reference.num_frames,
            metrics=metrics.as_dict(),
            stats=traj.stats,
            wall_s=time.perf_counter() - start,
            physical_parameters=world_config.physical_parameters(),
        )
        if job.pushes:
            row["pushes"] = push_outcomes(
                world_config.pushes, traj.fell, traj.achieved.num_frames / motion.fps
            )
        if traj.error:  # a bad command ended it: an error row, with the frames before it scored
            row["error"] = f"CommandError: {traj.error}"
    except Exception as exc:  # noqa: BLE001 -- reported as an error row, never dropped
        if motion is None:
            row["tier"] = motion_tier(None, job.motion)
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=3)
    return row


def push_outcomes(pushes, fell: bool, end_s: float) -> list[dict]:
    """Each push that started before the rollout ended, and whether the robot was still up
    when the next push came (or at the clip's end): a fall counts against the last push
    before it."""
    started = [p for p in pushes if p.start < end_s]
    out = []
    for i, push in enumerate(started):
        until = started[i + 1].start if i + 1 < len(started) else float("inf")
        survived = not (fell and push.start <= end_s < until)
        out.append({"start_s": push.start, "force_n": list(push.force), "survived": bool(survived)})
    return out


def _run_pool(jobs: list[Job], workers: int, bar) -> list[dict]:
    """The jobs over ``workers`` processes. A worker that dies (killed, crashed, out of
    memory) breaks the pool and every job still in it; those jobs run again one process
    each, so the one that kills its process becomes an error row and the others complete."""
    rows, broken = [], []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run_job, job): job for job in jobs}
        for future in as_completed(futures):
            try:
                rows.append(future.result())
                bar.update()
            except BrokenProcessPool:
                broken.append(futures[future])
    for job in broken:
        rows.append(_run_alone(job))
        bar.update()
    return rows


def _run_alone(job: Job) -> dict:
    with ProcessPoolExecutor(max_workers=1) as pool:
        try:
            return pool.submit(run_job, job).result()
        except BrokenProcessPool:
            return {
                "controller": job.controller, "motion": job.motion, "seed": job.seed,
                "tier": motion_tier(None, job.motion),
                "error": "WorkerDied: the rollout's process ended without a result (killed, crashed or out of memory)",
            }  # fmt: skip


def run_bench(
    controllers: list[str],
    motions: list[str],
    seeds: int,
    out: Path,
    workers: int = 1,
    init_noise: float = BENCH_INIT_NOISE,
    dr: bool = False,
    pushes: bool = False,
    command: str = "",
    progress: bool = True,
    score_frames: int | None = None,
    push_velocity: float = PUSH.push_velocity,
    push_interval: tuple[float, float] = PUSH.push_interval,
    score_against: list[str] | None = None,
) -> list[dict]:
    """``score_against``: per motion (same order), the motion to score against instead."""
    if score_against is not None and len(score_against) != len(motions):
        raise ValueError(f"{len(score_against)} motions to score against for {len(motions)} motions tracked")
    against = score_against or [""] * len(motions)
    jobs = [
        Job(c, m, s, init_noise, dr, pushes, score_frames, push_velocity, tuple(push_interval), a)
        for m, a in zip(motions, against, strict=True)
        for c in controllers
        for s in range(seeds)
    ]
    rows: list[dict] = []
    start = time.perf_counter()
    bar = tqdm(total=len(jobs), desc="bench", disable=not progress)
    if workers <= 1:
        for job in jobs:
            rows.append(run_job(job))
            bar.update()
    else:
        rows = _run_pool(jobs, workers, bar)
    bar.close()
    wall = time.perf_counter() - start
    order = {(j.controller, j.motion, j.seed): i for i, j in enumerate(jobs)}
    rows.sort(key=lambda r: order[(r["controller"], r["motion"], r["seed"])])
    table = aggregate(rows)
    out.mkdir(parents=True, exist_ok=True)
    settings = {
        "command": command,
        "robot": robot_name(),
        "controllers": controllers,
        "motions": motions,
        "seeds": seeds,
        "workers": workers,
        "init_noise": init_noise,
        "domain_randomization": dr,
        "pushes": pushes,
        "push_velocity": push_velocity,
        "push_interval": list(push_interval),
        "score_frames": score_frames,
        "score_against": score_against or [],
        "wall_s": wall,
        "cpu": os.cpu_count(),
    }
    partial = out / "results.json.partial"  # written whole, then renamed: never half a file
    partial.write_text(json.dumps({"settings": settings, "rollouts": rows}, indent=1))
    partial.replace(out / "results.json")
    write_csv(table, out / "metrics.csv")
    md = markdown_table(table)
    (out / "metrics.md").write_text(f"Produced by `{command}` in {wall:.0f} s.\n\n" + md)
    summary_plot(table, out / "summary.png")
    if pushes:
        survival = push_markdown(push_table(rows), push_velocity, push_interval)
        (out / "push_recovery.md").write_text(f"Produced by `{command}`.\n\n" + survival)
        if progress:
            print(survival)
    return table


QUICK_MOTIONS = ["slow_squat"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kungfubot bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--motions", nargs="+", help="names, files or folders (default: the built-in set)")
    parser.add_argument(
        "--controllers", nargs="+", help="controller specs (default: pd, qp, shipped checkpoints)"
    )
    parser.add_argument("--onnx", nargs="+", default=[], help="ONNX policies to add as onnx:PATH")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument(
        "--init-noise",
        type=float,
        default=BENCH_INIT_NOISE,
        help="initial joint perturbation [rad], per seed",
    )
    parser.add_argument("--dr", action="store_true", help="domain randomisation on (PBHC Table 7 ranges)")
    parser.add_argument(
        "--pushes", action="store_true", help="random pushes (PBHC's: 0.1 m/s every 5-10 s); push_recovery.md"
    )
    parser.add_argument(
        "--push-velocity", type=float, default=PUSH.push_velocity, help="with --pushes: the kick [m/s]"
    )
    parser.add_argument(
        "--push-interval", type=float, nargs=2, default=PUSH.push_interval, metavar=("MIN", "MAX"),
        help="with --pushes: seconds between pushes (the first comes after one interval)",
    )  # fmt: skip
    parser.add_argument("--workers", type=int, default=1, help="parallel processes")
    parser.add_argument("--out", type=Path, default=Path("runs/bench"))
    parser.add_argument(
        "--score-frames",
        type=int,
        metavar="N",
        help="roll out the whole clip but score (metrics and ELR) only its first N control frames",
    )
    parser.add_argument(
        "--score-against",
        nargs="+",
        metavar="MOTION",
        help="one per --motions entry, in order: score each tracked motion against this one instead "
        "(e.g. track `motion optimize`'s output, score against the original clip)",
    )
    parser.add_argument(
        "--quick", action="store_true", help="small preset: pd and qp on slow_squat, 1 seed, 3 s"
    )
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds {args.seeds}: at least 1")
    from motion.io import builtin_motions

    command = "kungfubot bench " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.quick:
        controllers = args.controllers or ["pd", "qp"]
        motions = expand_motions(args.motions or QUICK_MOTIONS)
        seeds = 1
    else:
        controllers = args.controllers or default_controllers()
        motions = expand_motions(args.motions or builtin_motions())
        seeds = args.seeds
    controllers = controllers + [f"onnx:{p}" for p in args.onnx]
    if args.score_against and len(args.score_against) != len(motions):
        parser.error(f"--score-against: {len(args.score_against)} motions for {len(motions)} in --motions")
    table = run_bench(
        controllers,
        motions,
        seeds,
        args.out,
        workers=args.workers,
        init_noise=args.init_noise,
        dr=args.dr,
        pushes=args.pushes,
        command=command,
        score_frames=args.score_frames,
        push_velocity=args.push_velocity,
        push_interval=tuple(args.push_interval),
        score_against=args.score_against,
    )
    print(markdown_table(table))
    print(f"wrote {args.out}/results.json, metrics.csv, metrics.md, summary.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
