"""``python -m benchmarks.qp_floor [--motion NAME] [--steps N] [--builds]``: how far below
the 0.5 ms QP step the issue's 100 us goal lies, and what no Python-side work can remove.

It records every QP of a closed-loop ProxQP rollout (front_kick by default), then
re-solves that sequence alone, warm-started step to step as the controller does, with:

* ProxQP dense through ``wbc.qp.QPSolver`` (update + solve, wall time around the call),
  and ProxQP's own ``info.solve_time`` for the same solves (its C++ time, no Python);
* daqp through qpsolvers and through daqp's own API (the route ``QPSolver("daqp")``
  takes), with the largest difference between their solutions;

and times the Pinocchio terms of one step (``DynamicsState.compute``) against the bare
``computeAllTerms`` call at the same states. All in one run; the closed-loop split of
``kungfubot perf --qp`` runs the same code with the simulator in between, which costs
cache misses on top (compare the two on one machine).

``--builds`` instead compares proxsuite's three compiled builds (``robot.proxsuite_build``),
each in its own process as only one can be loaded: per build, the median warm solve of
the recorded sequence and how many distinct solution sequences (bit for bit) fresh
solver objects return for it, with the heap moved between them. 1 means reproducible.
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np

from wbc.qp import QPProblem, QPSolver


def record_problems(motion_name: str, steps: int) -> tuple[list[QPProblem], list, object]:
    """The QPs and (q, v) states of a ProxQP rollout of ``steps`` control steps."""
    from motion.io import load_motion
    from sim.rollout import rollout
    from wbc.controller import QPController

    motion = load_motion(motion_name)
    motion = motion.slice(0, min(motion.num_frames, int(steps * motion.fps / 50) + 1))
    controller = QPController()
    problems, states = [], []
    solve, compute = controller.solver.solve, controller.dyn.compute

    def recording_solve(problem):
        problems.append(copy.deepcopy(problem))
        return solve(problem)

    def recording_compute(q, v):
        states.append((q.copy(), v.copy()))
        return compute(q, v)

    controller.solver.solve = recording_solve
    controller.dyn.compute = recording_compute
    rollout(controller, motion)
    del controller.solver.solve, controller.dyn.compute  # the class methods again
    return problems, states, controller


def _through_solver(
    problems: list[QPProblem], backend: str, via_qpsolvers: bool = False
) -> tuple[np.ndarray, list, list]:
    """Warm-started solves of the sequence; ``via_qpsolvers``: daqp through qpsolvers
    (the route ``QPSolver`` takes for every backend but ProxQP and daqp)."""
    p0 = problems[0]
    solver = QPSolver(p0.H.shape[0], p0.A.shape[0], p0.C.shape[0], backend)
    if solver._proxqp is not None:
        solver._proxqp.settings.compute_timings = True
    solve = solver._solve_qpsolvers if via_qpsolvers else solver.solve
    times, xs, inner = [], [], []
    for p in problems:
        start = time.perf_counter()
        result = solve(p)
        times.append(time.perf_counter() - start)
        xs.append(result.x)
        if solver._proxqp is not None:
            inner.append(solver._proxqp.results.info.solve_time)  # [us]
    return 1e6 * np.array(times), xs, inner


def build_check(motion_name: str, steps: int, solvers: int = 12) -> dict:
    """In this process: the recorded sequence solved by ``solvers`` fresh ProxQP solver
    objects, each made after a differently sized allocation; the distinct digests of
    their solution sequences and the pooled median solve [us]."""
    import hashlib

    from robot.proxsuite_build import loaded_build

    problems, _, _ = record_problems(motion_name, steps)
    digests, times, ballast = set(), [], []
    for i in range(solvers):
        ballast.append(np.zeros(1000 * i + 1))  # moves where the next solver's workspace lands
        wall, xs, _ = _through_solver(problems, "proxqp")
        times.extend(wall)
        solved = [x if x is not None else np.full(1, np.nan) for x in xs]
        digests.add(hashlib.sha256(np.concatenate(solved).tobytes()).hexdigest()[:12])
    return {
        "build": loaded_build(),
        "problems": len(problems),
        "solvers": solvers,
        "distinct_solutions": len(digests),
        "median_us": float(np.median(times)),
    }


def compare_builds(motion_name: str, steps: int) -> int:
    import json
    import os
    import subprocess
    import sys

    from robot.proxsuite_build import BUILDS, ENV

    rows = []
    for build in BUILDS:
        command = [
            sys.executable,
            "-m",
            "benchmarks.qp_floor",
            "--motion",
            motion_name,
            "--steps",
            str(steps),
        ]
        out = subprocess.run(
            [*command, "--build-check"],
            env={**os.environ, ENV: build},
            capture_output=True,
            text=True,
        )
        if out.returncode != 0:
            print(f"{build}: not available ({out.stderr.strip().splitlines()[-1:] or out.returncode})")
            continue
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    if not rows:
        return 1
    print(
        f"{rows[0]['problems']} QPs of a ProxQP rollout of {motion_name}, each build solving them"
        f" with {rows[0]['solvers']} fresh solver objects"
    )
    print(f"{'build':10s} {'median solve [us]':>18s} {'vs generic':>11s} {'distinct solutions':>19s}")
    generic = next((r["median_us"] for r in rows if r["build"] == "generic"), None)
    for r in rows:
        ratio = f"{r['median_us'] / generic:.2f}" if generic else "-"
        print(f"{r['build']:10s} {r['median_us']:18.1f} {ratio:>11s} {r['distinct_solutions']:19d}")
    return 0


def main(argv: list[str] | None = None) -> int:
    import pinocchio as pin

    parser = argparse.ArgumentParser(prog="python -m benchmarks.qp_floor")
    parser.add_argument("--motion", default="front_kick")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3, help="rounds of every solver; medians pooled")
    parser.add_argument(
        "--builds", action="store_true", help="compare proxsuite's builds: solve time and reproducibility"
    )
    parser.add_argument("--build-check", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.build_check:
        import json

        print(json.dumps(build_check(args.motion, args.steps)))
        return 0
    if args.builds:
        return compare_builds(args.motion, args.steps)

    problems, states, controller = record_problems(args.motion, args.steps)
    n, n_eq, n_in = problems[0].H.shape[0], problems[0].A.shape[0], problems[0].C.shape[0]
    print(
        f"{len(problems)} QPs of a ProxQP rollout of {args.motion}: {n} variables, {n_eq} equalities, "
        f"{n_in} inequality rows and {n} bounds"
    )
    pooled: dict[str, list] = {k: [] for k in ("proxqp", "proxqp_inner", "daqp_qpsolvers", "daqp_native")}
    for _ in range(args.repeats):
        wall, x_proxqp, inner = _through_solver(problems, "proxqp")
        pooled["proxqp"].extend(wall)
        pooled["proxqp_inner"].extend(inner)
        wall, x_qps, _ = _through_solver(problems, "daqp", via_qpsolvers=True)
        pooled["daqp_qpsolvers"].extend(wall)
        wall, x_native, _ = _through_solver(problems, "daqp")
        pooled["daqp_native"].extend(wall)
    agree = [
        float(np.abs(a - b).max())
        for a, b in zip(x_qps, x_native, strict=True)
        if a is not None and b is not None
    ]
    rows = [
        ("ProxQP dense, QPSolver (update + solve)", pooled["proxqp"]),
        ("ProxQP dense, its own solve_time", pooled["proxqp_inner"]),
        ("daqp through qpsolvers", pooled["daqp_qpsolvers"]),
        ("daqp, its own API (QPSolver's route)", pooled["daqp_native"]),
    ]
    print(f"\n{'solve, warm, alone':44s} {'median':>8s} {'p90':>8s}  [us]")
    for name, values in rows:
        print(f"{name:44s} {np.median(values):8.1f} {np.percentile(values, 90):8.1f}")
    print(
        f"daqp native vs qpsolvers: median ratio {np.median(pooled['daqp_qpsolvers']) / np.median(pooled['daqp_native']):.2f}, "
        f"solutions agree to {np.median(agree):.1e} (median), {max(agree):.1e} (max)"
    )

    model, data, dyn = controller.robot.model, controller.robot.model.createData(), controller.dyn
    bare, full = [], []
    for _ in range(args.repeats):
        for q, v in states:
            start = time.perf_counter()
            pin.computeAllTerms(model, data, q, v)
            bare.append(time.perf_counter() - start)
            start = time.perf_counter()
            dyn.compute(q, v)
            full.append(time.perf_counter() - start)
    bare_us, full_us = 1e6 * np.median(bare), 1e6 * np.median(full)
    print(f"\n{'Pinocchio terms, alone':44s} {'median':>8s}  [us]")
    print(f"{'computeAllTerms':44s} {bare_us:8.1f}")
    print(f"{'DynamicsState.compute (+ CoM, 4 frames)':44s} {full_us:8.1f}")
    floor = np.median(pooled["proxqp_inner"])
    print(
        f"\nProxQP's own solve alone is {floor:.0f} us, {floor / 100:.1f}x the 100 us goal for the whole step."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
