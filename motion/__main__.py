"""``python -m motion`` / ``kungfubot motion``: import, inspect and build motions."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from motion.format import MotionValidationError, RobotMotion


def info(motion: RobotMotion, source: str) -> str:
    from robot.config import load_robot_config

    cfg = load_robot_config()
    lines = [
        f"{source}: '{motion.name}'  {motion.num_frames} frames @ {motion.fps:g} fps = {motion.duration:.2f} s",
        f"  meta: {motion.meta}" if motion.meta else "  meta: -",
        f"  root z [{motion.root_pos[:, 2].min():.3f}, {motion.root_pos[:, 2].max():.3f}] m, "
        f"xy travel {np.linalg.norm(motion.root_pos[-1, :2] - motion.root_pos[0, :2]):.3f} m",
        f"  contact (left, right): {motion.contact_mask.mean(axis=0).round(3).tolist()} of frames",
        f"  peak joint speed {np.abs(motion.dof_vel).max():.2f} rad/s",
        "  planned contact wrench: -"
        if motion.contact_wrench is None
        else f"  planned contact wrench: yes, total normal force {motion.contact_wrench[:, :, 2].sum(axis=1).min():.0f}"
        f" .. {motion.contact_wrench[:, :, 2].sum(axis=1).max():.0f} N",
        "  joint                          min      max    limit",
    ]
    for j, name in enumerate(cfg.joint_names):
        lines.append(
            f"  {name:<28}{motion.dof_pos[:, j].min():>8.3f} {motion.dof_pos[:, j].max():>8.3f}"
            f"   [{cfg.dof_lower[j]:.2f}, {cfg.dof_upper[j]:.2f}]"
        )
    lines.append("  valid: yes")
    return "\n".join(lines)


def _process(args) -> int:
    import json

    from motion.io.bvh import read_bvh
    from motion.pipeline import process

    config = args.pipeline_flags.build(args)
    if Path(args.src).suffix == ".npz":
        from motion.io.smpl import read_smpl_motion

        human = read_smpl_motion(args.src, model=args.smpl)
        config = dataclasses.replace(config, skeleton="smpl")
    elif Path(args.src).suffix == ".pt":
        from motion.io.smpl import read_gvhmr

        human = read_gvhmr(args.src, model=args.smpl)
        config = dataclasses.replace(config, skeleton="smpl")
    else:
        human = read_bvh(args.src)
    if args.optimize:
        from motion.optimize import OptimizeConfig

        config = dataclasses.replace(config, optimize=OptimizeConfig(fps=config.fps))
    motion, report = process(human, config)
    if "optimize" in report and not report["optimize"]["feasible"]:
        frames = ", ".join(f"{a}-{b}" for a, b in report["optimize"]["failed_frames"])
        print(
            f"error: {args.src}: the optimisation found no feasible motion for frames {frames}",
            file=sys.stderr,
        )
        return 2
    motion.save(args.out)
    f, r, c, k = report["filter"], report["retarget"], report["correction"], report["contact"]
    print(
        f"{args.src}: {report['human_frames']} frames @ {report['human_fps']:g} fps -> {args.out}: "
        f"{motion.num_frames} frames @ {motion.fps:g} fps"
    )
    print(
        f"  physics filter: {'ACCEPTED' if f['accepted'] else 'REJECTED'} ({f['reason']}); "
        f"stable {f['stable_fraction']:.0%} of frames"
    )
    print(
        f"  contact: left {k['left_fraction']:.0%}, right {k['right_fraction']:.0%}, flight frames {k['flight_frames']}"
    )
    print(f"  correction: root shifted {c['shift_mm_mean']:.1f} mm on average (max {c['shift_mm_max']:.1f})")
    print(
        f"  retargeting: scale {r['scale']:.3f}, residual {r['residual_mm_mean']:.1f} mm mean, "
        f"{r['residual_mm_max']:.1f} mm max"
    )
    fe = report["feasibility"]
    print(
        f"  robot feasibility: {fe['flagged_frames']} frames flagged ({fe['zmp_outside_frames']} ZMP outside the "
        f"support, {fe['torque_over_limit_frames']} over a torque limit; peak torque {fe['torque_ratio_max']:.1f}x limit)"
    )
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(report, indent=1))
        print(f"  report: {args.report}")
    return 1 if args.strict and not f["accepted"] else 0


def _feasibility(motion: RobotMotion, args) -> str:
    from motion.feasibility import check_feasibility, feasibility_windows, frame_flags

    report = check_feasibility(motion)
    window = max(int(round(args.window * motion.fps)), 1)
    rows = feasibility_windows(report, motion.contact_mask, window, args.zmp_tolerance)
    tol = f"{1000 * args.zmp_tolerance:.0f} mm"
    lines = [
        f"{args.file}: {motion.num_frames} frames @ {motion.fps:g} fps, windows of {window} frames",
        f"{'frames':>11} {'torque > limit':>15} {'peak torque':>12} {'ZMP out > ' + tol:>17} {'single support':>15}",
    ]
    for r in rows:
        lines.append(
            f"{r['start']:5d}-{r['stop']:<5d} {r['torque_over']:15.0%} {r['torque_peak']:11.2f}x"
            f" {r['zmp_out']:17.0%} {r['single_support']:15.0%}"
        )
    whole = feasibility_windows(report, motion.contact_mask, motion.num_frames, args.zmp_tolerance)[0]
    lines.append(
        f"{'all':>11} {whole['torque_over']:15.0%} {whole['torque_peak']:11.2f}x"
        f" {whole['zmp_out']:17.0%} {whole['single_support']:15.0%}"
    )
    _, outside, single = frame_flags(report, motion.contact_mask, args.zmp_tolerance)
    lines.append(
        f"ZMP out > {tol} on {int(outside.sum())} frames, {int((outside & single).sum())} of them in single support"
    )
    over = (report.torque_ratio > 1.0).sum(axis=0)
    worst = [j for j in np.argsort(-over, kind="stable")[:4] if over[j] > 0]
    if worst:
        names = motion.joint_names
        lines.append(
            "joints over their limit (frames, peak): "
            + ", ".join(f"{names[j]} ({over[j]}, {report.torque_ratio[:, j].max():.2f}x)" for j in worst)
        )
    return "\n".join(lines)


def _optimize(args) -> int:
    import json

    from motion.io import load_motion, save_motion
    from motion.optimize import optimize

    motion = load_motion(args.src)
    if args.frames:
        start, _, stop = args.frames.partition(":")
        motion = motion.slice(int(start or 0), int(stop) if stop else motion.num_frames)
    config = args.optimize_flags.build(args)
    result, _, report = optimize(motion, config, source=str(args.src), progress=True)
    for w in report.windows:
        retimed = f", re-timed swings {w.retimed_swings}" if w.retimed_swings else ""
        retimed += ", started from the reference (the window before failed)" if w.free_start else ""
        retimed += ", solved as one with the window before it" if w.merged else ""
        print(
            f"  frames {w.start:4d}-{w.stop:4d}: {w.status} after {w.iterations} iterations, {w.seconds:.1f} s; "
            f"root residual {w.max_root_residual:.1e}, peak torque {w.peak_torque_ratio:.2f} of the limit, "
            f"CoP {w.min_zmp_margin_mm:.0f} mm inside{retimed}"
        )
    if args.report:
        args.report.write_text(json.dumps(report.as_dict(), indent=1))
    print(
        f"{report.frames} frames in {report.seconds:.0f} s ({report.seconds / max(result.duration, 1e-9):.1f} s per "
        f"second of motion); distance to the original {report.distance_mm_mean:.1f} mm (metric bodies, mean)"
    )
    if not report.feasible:
        frames = ", ".join(f"{a}-{b}" for a, b in report.failed_frames)
        print(f"error: {args.src}: no dynamically feasible motion found for frames {frames} (50 Hz); "
              "nothing written", file=sys.stderr)  # fmt: skip
        return 2
    print(f"wrote {save_motion(result, args.out)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """``kungfubot motion``'s parser (its subcommands are listed by ``kungfubot --help``)."""
    parser = argparse.ArgumentParser(prog="kungfubot motion")
    sub = parser.add_subparsers(dest="command", required=True)
    p_import = sub.add_parser(
        "import", help="convert SRC (PBHC/GMR .pkl, .csv, our/BeyondMimic .npz) to a RobotMotion file"
    )
    p_import.add_argument("src")
    p_import.add_argument("--out", required=True, type=Path, help="output .npz (or .csv / .pkl)")
    p_import.add_argument("--fps", type=float, help="resample to this rate")
    p_import.add_argument(
        "--speed", type=float, help="play back this many times as fast (0.5: half speed, twice as long)"
    )
    p_import.add_argument("--frames", help="keep frames START:STOP (after resampling), e.g. 0:140")
    p_export = sub.add_parser("export", help="write SRC in another tool's layout (--format)")
    p_export.add_argument("src")
    p_export.add_argument("--format", required=True, choices=("gmr", "beyondmimic", "pbhc", "csv", "npz"))
    p_export.add_argument("--out", required=True, type=Path)
    p_export.add_argument(
        "--dof",
        type=int,
        choices=(23, 29),
        help="joint columns of csv and gmr (default: 29 for gmr, 23 for csv)",
    )
    p_export.add_argument(
        "--order", choices=("mjlab", "isaac"), default="mjlab", help="beyondmimic joint and body order"
    )
    p_export.add_argument("--fps", type=float, help="resample to this rate first")
    p_info = sub.add_parser("info", help="summary and validation of a motion file or built-in name")
    p_info.add_argument("file")
    p_proc = sub.add_parser(
        "process", help="human motion (.bvh) -> filtered, retargeted, corrected G1 motion"
    )
    p_proc.add_argument("src")
    p_proc.add_argument("--out", required=True, type=Path)
    p_proc.add_argument("--report", type=Path, help="write the step-by-step report as JSON")
    from motion.pipeline import PipelineConfig
    from robot.config_flags import ConfigFlags

    pipeline_flags = ConfigFlags(p_proc, PipelineConfig())
    pipeline_flags.add("--skeleton", "skeleton", help="cmu | lafan | smpl (assets/skeletons.toml)")
    pipeline_flags.add(
        "--scale", "scale", type=float, help="human-to-robot scale (default: leg-length ratio)"
    )
    pipeline_flags.add("--fps", "fps")
    pipeline_flags.add("--transition", "transition_seconds", help="seconds of blend from/to the default pose")
    pipeline_flags.add("--zmp-filter", "zmp_filter", help="move the CoM so the ZMP stays in the support")
    p_proc.set_defaults(pipeline_flags=pipeline_flags)
    p_proc.add_argument(
        "--smpl", help="SMPL model .npz or folder, for SMPL/AMASS .npz input (or $KUNGFUBOT_SMPL_MODEL)"
    )
    p_proc.add_argument(
        "--strict", action="store_true", help="exit 1 when the physics filter rejects the motion"
    )
    p_proc.add_argument(
        "--optimize", action="store_true", help="end with the trajectory optimisation (motion optimize)"
    )
    p_plot = sub.add_parser("plot", help="joint curves, contacts, CoM / ZMP track as a PNG")
    p_plot.add_argument("file")
    p_plot.add_argument("--out", required=True, type=Path)
    p_zmp = sub.add_parser(
        "zmp-filter", help="move a robot motion's CoM so its ZMP stays inside the stance support"
    )
    p_zmp.add_argument("src")
    p_zmp.add_argument("--out", required=True, type=Path)
    from motion.dynamics_filter import dynamics_filter
    from motion.feasibility import feasibility_windows
    from robot.config_flags import default_of

    p_zmp.add_argument(
        "--margin", type=float, default=default_of(dynamics_filter, "margin"), help="support shrink [m]"
    )
    p_zmp.add_argument(
        "--smooth",
        type=float,
        default=default_of(dynamics_filter, "smooth"),
        help="weight of CoM acceleration",
    )
    p_feas = sub.add_parser(
        "feasibility", help="where the robot cannot perform a motion as given: torque and ZMP per window"
    )
    p_feas.add_argument("file")
    p_feas.add_argument("--fps", type=float, default=50.0, help="resample to this rate first")
    p_feas.add_argument("--window", type=float, default=2.0, help="window length [s]")
    p_feas.add_argument(
        "--zmp-tolerance",
        type=float,
        default=default_of(feasibility_windows, "zmp_tolerance"),
        help="ZMP outside by more than this [m]",
    )
    p_opt = sub.add_parser(
        "optimize", help="the dynamically feasible G1 motion nearest to SRC (trajectory optimisation)"
    )
    p_opt.add_argument("src")
    p_opt.add_argument("--out", required=True, type=Path, help="the optimised motion (.npz)")
    p_opt.add_argument("--report", type=Path, help="per window and for the clip, as JSON")
    p_opt.add_argument("--frames", help="optimise frames START:STOP (at the clip's rate) only, e.g. 0:100")
    from motion.optimize import OptimizeConfig
    from robot.config_flags import ConfigFlags

    flags = ConfigFlags(p_opt, OptimizeConfig())
    flags.add("--window", "window", help="window length [s]")
    flags.add("--overlap", "overlap", help="seconds of each window that the next solves again")
    flags.add("--body-weight", "body_weight", help="cost of the metric bodies' squared position error")
    flags.add("--mu", "mu", help="friction coefficient the plan may use")
    flags.add(
        "--acceleration-weight",
        "acceleration_weight",
        help="cost of the squared joint and root accelerations",
    )
    flags.add(
        "--force-rate-weight",
        "force_rate_weight",
        help="cost of the squared change of each corner force per frame, against one-frame push-offs (0: off)",
    )
    flags.add("--sole-margin", "sole_margin", help="corners moved inwards from the foot box [m]")
    flags.add(
        "--swing-clearance",
        "swing_clearance",
        help="a swinging sole's least height at mid-swing, a half sine over the swing [m] (0: the floor)",
    )
    flags.add("--joint-margin", "joint_margin", help="joint angles kept this far inside their limits [rad]")
    flags.add(
        "--braking-horizon",
        "braking_horizon",
        help="each joint can stop before its limits within this horizon, as the QP brakes [s] (0: off)",
    )
    flags.add(
        "--max-tilt",
        "max_tilt",
        help="the pelvis tilt's sine at most this (gravity's horizontal part in the root frame); the bench "
        "counts a rollout past 0.8 as fallen (0: off)",
    )
    flags.add("--torque-margin", "torque_margin", help="joint torques within this share of the effort limits")
    flags.add("--max-iter", "max_iter", help="IPOPT iterations per window")
    flags.add("--threads", "threads", help="threads for the per-frame dynamics")
    flags.add(
        "--expand",
        "expand",
        help="build the NLP in casadi SX (scalar) form: slower setup, faster derivatives",
    )
    flags.add(
        "--compiled",
        "compiled",
        help="the per-frame dynamics' derivatives as C compiled with gcc (cached under ~/.cache/kungfubot "
        "or $KUNGFUBOT_CACHE; the first run compiles for a few minutes)",
    )
    p_opt.set_defaults(optimize_flags=flags)
    p_build = sub.add_parser("builtins", help="regenerate assets/motions from their keyframes")
    p_build.add_argument("--out-dir", type=Path)
    return parser


def main(argv: list[str] | None = None) -> int:
    from motion.io import load_motion, save_motion

    args = build_parser().parse_args(argv)
    if args.command == "import" and args.speed is not None and args.speed <= 0:
        print(f"error: --speed must be positive, got {args.speed}", file=sys.stderr)
        return 1

    try:
        if args.command == "import":
            motion = load_motion(args.src)
            if args.speed is not None:  # one resampling, to --fps or the clip's own rate
                motion = dataclasses.replace(
                    motion, fps=motion.fps * args.speed, contact_wrench=None
                ).resample(args.fps or motion.fps)
            elif args.fps:
                motion = motion.resample(args.fps)
            if args.frames:
                start, _, stop = args.frames.partition(":")
                motion = motion.slice(int(start or 0), int(stop) if stop else motion.num_frames)
            out = save_motion(motion, args.out)
            print(f"wrote {out}: {motion.num_frames} frames @ {motion.fps:g} fps")
        elif args.command == "export":
            motion = load_motion(args.src)
            if args.fps:
                motion = motion.resample(args.fps)
            options = {"order": args.order} if args.format == "beyondmimic" else {}
            if args.dof is not None:
                if args.format not in ("csv", "gmr"):
                    print(f"error: --dof applies to csv and gmr, not {args.format}", file=sys.stderr)
                    return 1
                options["dof"] = args.dof
            out = save_motion(motion, args.out, format=args.format, **options)
            print(f"wrote {out} ({args.format}): {motion.num_frames} frames @ {motion.fps:g} fps")
        elif args.command == "info":
            print(info(load_motion(args.file), args.file))
        elif args.command == "plot":
            from motion.plot import plot_motion

            print(f"wrote {plot_motion(load_motion(args.file), args.out)}")
        elif args.command == "process":
            return _process(args)
        elif args.command == "zmp-filter":
            from motion.dynamics_filter import dynamics_filter

            filtered, report = dynamics_filter(load_motion(args.src), margin=args.margin, smooth=args.smooth)
            out = save_motion(filtered, args.out)
            print(
                f"wrote {out}: ZMP outside the support on {report.zmp_outside_before} -> "
                f"{report.zmp_outside_after} frames; CoM moved {report.com_shift_mm_mean:.1f} mm mean, "
                f"{report.com_shift_mm_max:.1f} mm max; IK residual {report.ik_residual_mm_mean:.1f} mm"
            )
        elif args.command == "feasibility":
            print(_feasibility(load_motion(args.file).resample(args.fps), args))
        elif args.command == "optimize":
            return _optimize(args)
        elif args.command == "builtins":
            from motion.builtin import write_builtins

            for path in write_builtins(args.out_dir):
                print(f"wrote {path}")
    except (MotionValidationError, FileNotFoundError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
