"""``kungfubot track MOTION --controller SPEC``: roll out, score, print a table, write JSON."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.controllers import ControllerSpecError, make_controller
from motion.format import MotionValidationError, RobotMotion
from motion.io import load_motion
from motion.metrics import METRIC_KEYS, error_breakdown, tracking_metrics
from robot.config import robot_name
from sim.rollout import BENCH_INIT_NOISE, rollout

UNITS = {
    "E_g_mpbpe_mm": "mm",
    "E_mpbpe_mm": "mm",
    "E_mpjpe_mrad": "1e-3 rad",
    "E_mpjve": "1e-3 rad/step",
    "E_mpbve": "mm/step",
    "E_mpbae": "mm/step^2",
    "E_contact": "fraction",
    "elr": "ratio",
}


def track(
    motion: RobotMotion,
    controller_spec: str,
    seeds: int = 1,
    init_dof_noise: float = 0.0,
    progress: bool = False,
    motion_label: str | None = None,
    score_against: RobotMotion | None = None,
    breakdown: bool = False,
) -> dict:
    """Roll the controller out once per seed and return the JSON-ready result. The metrics
    compare the robot with ``motion``, or with ``score_against`` (e.g. the original clip
    when ``motion`` is its optimised version; the same duration, resampled to the world's
    rate)."""
    rollouts, parts = [], []
    for seed in range(seeds):
        controller = make_controller(controller_spec)
        traj = rollout(controller, motion, seed=seed, init_dof_noise=init_dof_noise, progress=progress)
        scored = traj.reference if score_against is None else same_frames(score_against, traj.reference)
        metrics = tracking_metrics(traj.achieved, scored)
        if breakdown:
            parts.append(error_breakdown(traj.achieved, scored))
        rollouts.append(
            {
                "seed": seed,
                "fell": traj.fell,
                "elr": traj.elr,
                "frames": metrics.frames,
                "reference_frames": traj.reference.num_frames,
                "metrics": metrics.as_dict(),
                "stats": traj.stats,
            }
        )
    keys = [*METRIC_KEYS, "elr"]

    def column(key: str) -> np.ndarray:
        return np.array([r["elr"] if key == "elr" else r["metrics"][key] for r in rollouts], dtype=float)

    result = {
        "motion": motion_label or motion.name,
        "robot": robot_name(),
        "scored_against": "the tracked motion" if score_against is None else score_against.name,
        "controller": controller_spec,
        "fps": motion.fps,
        "init_dof_noise": init_dof_noise,
        "rollouts": rollouts,
        "fell_fraction": float(np.mean([r["fell"] for r in rollouts])),
        "mean": {k: float(np.mean(column(k))) for k in keys},
        "std": {k: float(np.std(column(k))) for k in keys},
    }
    if parts:  # the mean over seeds of each entry
        result["breakdown"] = {
            group: {name: float(np.mean([p[group][name] for p in parts])) for name in parts[0][group]}
            for group in parts[0]
            if group != "windows"
        }
        result["breakdown"]["windows"] = mean_windows([p["windows"] for p in parts])
    return result


def mean_windows(per_seed: list[dict]) -> dict:
    """Per window, over the rollouts that reached it: its E_mpbpe, and the body with the
    largest mean share there."""
    out = {}
    for start in sorted({int(k) for w in per_seed for k in w}):
        reached = [w[str(start)] for w in per_seed if str(start) in w]
        bodies = reached[0]["body_local_mm"]
        share = {b: float(np.mean([r["body_local_mm"][b] for r in reached])) for b in bodies}
        worst = max(share, key=share.get)
        out[str(start)] = {
            "end": max(r["end"] for r in reached),
            "E_mpbpe_mm": float(np.mean(list(share.values()))),
            "worst_body": worst,
            "worst_mm": share[worst],
            "rollouts": len(reached),
        }
    return out


def same_frames(original: RobotMotion, tracked: RobotMotion) -> RobotMotion:
    """``original`` at ``tracked``'s rate and frame count (ValueError if they do not last as long)."""
    out = original.resample(tracked.fps)
    if abs(out.num_frames - tracked.num_frames) > 1:
        raise ValueError(
            f"the motion to score against lasts {original.duration:.2f} s, the tracked one {tracked.duration:.2f} s"
        )
    if out.num_frames < tracked.num_frames:  # one frame short after resampling: hold the last
        out = replace(out, **{k: np.concatenate([getattr(out, k), getattr(out, k)[-1:]])
                              for k in ("root_pos", "root_quat", "dof_pos", "contact_mask")})  # fmt: skip
    return out.slice(0, tracked.num_frames)


def format_table(result: dict) -> str:
    lines = [
        f"motion {result['motion']}  controller {result['controller']}  scored against {result['scored_against']}  "
        f"rollouts {len(result['rollouts'])}  fell {sum(r['fell'] for r in result['rollouts'])}",
        f"{'metric':<14}{'mean':>12}{'std':>10}  unit",
    ]
    for key in [*METRIC_KEYS, "elr"]:
        lines.append(f"{key:<14}{result['mean'][key]:>12.3f}{result['std'][key]:>10.3f}  {UNITS[key]}")
    return "\n".join(lines)


def format_breakdown(breakdown: dict, rows: int = 8) -> str:
    """The bodies and joints that carry most of the error, and the root height."""
    body = sorted(breakdown["body_local_mm"].items(), key=lambda kv: -kv[1])[:rows]
    joint = sorted(breakdown["joint_abs_mrad"].items(), key=lambda kv: -kv[1])[:rows]
    root = breakdown["root"]
    lines = [f"root height error: mean {root['height_bias_mm']:+.1f} mm, |mean| {root['height_abs_mm']:.1f} mm",
             f"{'body (E_mpbpe share)':<28}{'mm':>8}{'global mm':>11}    {'joint':<28}{'|err| mrad':>11}{'bias':>8}"]  # fmt: skip
    for (b, v), (j, a) in zip(body, joint, strict=True):
        g, bias = breakdown["body_global_mm"][b], breakdown["joint_bias_mrad"][j]
        lines.append(f"{b:<28}{v:>8.1f}{g:>11.1f}    {j:<28}{a:>11.0f}{bias:>+8.0f}")
    windows = breakdown.get("windows", {})
    if windows:
        lines.append(f"{'frames':<12}{'E_mpbpe mm':>11}    {'largest share':<28}{'mm':>8}{'rollouts':>10}")
        for start in sorted(int(k) for k in windows):
            w = windows[str(start)]
            span = f"{start}-{w['end']}"
            lines.append(
                f"{span:<12}{w['E_mpbpe_mm']:>11.1f}    {w['worst_body']:<28}{w['worst_mm']:>8.1f}{w['rollouts']:>10d}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kungfubot track", description=__doc__)
    parser.add_argument("motion", help="motion file (.npz, .pkl, .csv) or built-in motion name")
    parser.add_argument("--controller", default="pd", help="pd | onnx:PATH | qp[:BACKEND]")
    parser.add_argument("--seeds", type=int, default=1, help="rollouts, seeds 0..N-1")
    parser.add_argument(
        "--init-noise",
        type=float,
        default=BENCH_INIT_NOISE,
        help="uniform +- rad perturbation of the initial joints, drawn per seed "
        "(the world is otherwise deterministic; 0 makes all seeds identical)",
    )
    parser.add_argument("--json", type=Path, help="write the full result here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--score-against",
        metavar="ORIGINAL",
        help="compute the metrics against this motion (the original of an optimised MOTION) instead",
    )
    parser.add_argument(
        "--breakdown",
        action="store_true",
        help="also where the error lies: per body, per joint (bias), root height, and per 25 frames",
    )
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds {args.seeds}: at least 1")
    try:
        motion = load_motion(args.motion)
        result = track(
            motion,
            args.controller,
            args.seeds,
            args.init_noise,
            progress=not args.quiet,
            motion_label=args.motion,
            score_against=load_motion(args.score_against) if args.score_against else None,
            breakdown=args.breakdown,
        )
    except (ControllerSpecError, MotionValidationError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(result))
    if "breakdown" in result:
        print(format_breakdown(result["breakdown"]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
