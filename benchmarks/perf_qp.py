"""``kungfubot perf --qp``: the QP controller's control step, split into Pinocchio terms,
assembly (with the schedule, targets and ZMP plan) and solve, per backend; with
``--baseline-tree`` against another source tree in alternating rounds."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def measure_qp(
    backends: list[str],
    motion_name: str = "front_kick",
    steps: int = 150,
    repeats: int = 1,
    without_plan: bool = False,
) -> list[dict]:
    """Per QP backend: median / p90 of one control step split into Pinocchio terms, QP
    assembly (with the contact schedule, the targets and the ZMP-preview CoM plan) and
    solve, and the real-time factor of the closed-loop rollout (median over rounds). One
    untimed rollout warms caches first; then ``repeats`` rounds run every backend in turn,
    so slow spells of a shared machine fall on all of them alike, and the step times of
    all rounds are pooled. ``without_plan`` adds each backend without the ZMP-preview
    plan (rows "BACKEND no plan"), timed in the same rounds."""
    from motion.io import load_motion
    from sim.rollout import rollout
    from wbc.config import qp_config
    from wbc.controller import QPController

    motion = load_motion(motion_name)
    motion = motion.slice(0, min(motion.num_frames, int(steps * motion.fps / 50) + 1))
    variants = {b: {"backend": b} for b in backends}
    if without_plan:
        variants.update({f"{b} no plan": {"backend": b, "com_mpc": False} for b in backends})
    rollout(QPController(qp_config(backend=backends[0])), motion)
    parts = {b: {"pinocchio": [], "assemble": [], "solve": []} for b in variants}
    factors = {b: [] for b in variants}
    fell = dict.fromkeys(variants, False)
    for _ in range(repeats):
        for backend, fields in variants.items():
            controller = QPController(qp_config(**fields, timing=True))
            start = time.perf_counter()
            traj = rollout(controller, motion)
            wall = time.perf_counter() - start
            for key, values in controller.timings.items():
                parts[backend][key].extend(values)
            factors[backend].append((traj.achieved.num_frames - 1) / traj.achieved.fps / wall)
            fell[backend] |= traj.fell
    rows = []
    for backend in variants:
        timed = {k: 1e6 * np.array(v) for k, v in parts[backend].items()}
        total = timed["pinocchio"] + timed["assemble"] + timed["solve"]
        row = {"backend": backend, "fell": fell[backend], "steps": len(total), "rounds": repeats}
        for key, values in (*timed.items(), ("step", total)):
            row[f"{key}_median_us"] = float(np.median(values))
            row[f"{key}_p90_us"] = float(np.percentile(values, 90))
        row["realtime_factor"] = float(np.median(factors[backend]))
        rows.append(row)
    return rows


_QP_BASELINE_SCRIPT = """
import json, sys
from benchmarks.perf import measure_qp
backends, motion, steps, without_plan = json.loads(sys.argv[1])
print(json.dumps(measure_qp(backends, motion_name=motion, steps=steps, without_plan=without_plan)))
"""


def compare_qp_trees(
    tree: str | Path,
    backends: list[str],
    motion_name: str = "front_kick",
    steps: int = 150,
    rounds: int = 3,
    without_plan: bool = False,
) -> list[dict]:
    """The QP step of this tree against the source tree ``tree`` (e.g. a worktree of an
    old commit), rounds alternating between the two (this process, then a subprocess whose
    imports resolve to ``tree``), so that a shared machine's slow spells fall on both.
    Per variant: the median over rounds of each side's median step, and their ratio."""
    import json

    from benchmarks.perf_train import run_in_tree

    arg = json.dumps([backends, str(Path(motion_name).resolve()) if Path(motion_name).exists() else motion_name,
                      steps, without_plan])  # fmt: skip
    ours: dict[str, list[float]] = {}
    theirs: dict[str, list[float]] = {}
    for _ in range(rounds):
        for row in measure_qp(backends, motion_name=motion_name, steps=steps, without_plan=without_plan):
            ours.setdefault(row["backend"], []).append(row["step_median_us"])
        for row in json.loads(run_in_tree(tree, _QP_BASELINE_SCRIPT, arg)):
            theirs.setdefault(row["backend"], []).append(row["step_median_us"])
    return [
        {
            "backend": b,
            "step_median_us": float(np.median(ours[b])),
            "baseline_step_median_us": float(np.median(theirs[b])),
            "ratio": float(np.median(theirs[b]) / np.median(ours[b])),
            "rounds": rounds,
        }
        for b in ours
    ]


def print_qp(args) -> None:
    """``kungfubot perf --qp``'s tables (and, with ``--baseline-tree``, the comparison)."""
    from wbc.qp import import_qpsolvers

    qpsolvers = import_qpsolvers()

    backends = args.qp or ["proxqp"] + [
        b for b in ("daqp", "osqp", "quadprog") if b in qpsolvers.available_solvers
    ]
    motion = args.qp_motion
    print(
        f"\nQP controller on {motion}, one control step [us] (median / p90 over {args.repeats} rounds);"
        " backend proxqp = ProxQP dense direct"
    )
    print(f"{'backend':<17}{'pinocchio':>16}{'assemble':>16}{'solve':>16}{'step':>16}{'RTF':>8}  fell")
    rows = measure_qp(
        backends, motion_name=motion, steps=args.qp_steps, repeats=args.repeats, without_plan=args.no_plan
    )
    for row in rows:
        cells = "".join(
            f"{row[f'{k}_median_us']:>8.0f} /{row[f'{k}_p90_us']:>6.0f}"
            for k in ("pinocchio", "assemble", "solve", "step")
        )
        print(f"{row['backend']:<17}{cells}{row['realtime_factor']:>8.2f}  {row['fell']}")
    if args.baseline_tree is not None:
        print(
            f"\nthis tree against {args.baseline_tree}, QP step median [us] (median over"
            f" {args.repeats} alternating rounds of one rollout each)"
        )
        print(f"{'backend':<17}{'this tree':>11}{'baseline':>11}{'speed-up':>10}")
        for row in compare_qp_trees(
            args.baseline_tree, backends, motion, args.qp_steps, args.repeats, args.no_plan
        ):
            print(
                f"{row['backend']:<17}{row['step_median_us']:>11.0f}{row['baseline_step_median_us']:>11.0f}"
                f"{row['ratio']:>9.2f}x"
            )
