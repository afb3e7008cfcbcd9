"""``python -m motion`` / ``kungfubot motion``: import, inspect and build motions."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from motion.format import MotionValidationError, RobotMotion


def info(motion: RobotMotion, source: str) -> str:
    from motion.config import load_robot_config

    cfg = load_robot_config()
    lines = [
        f"{source}: '{motion.name}'  {motion.num_frames} frames @ {motion.fps:g} fps = {motion.duration:.2f} s",
        f"  meta: {motion.meta}" if motion.meta else "  meta: -",
        f"  root z [{motion.root_pos[:, 2].min():.3f}, {motion.root_pos[:, 2].max():.3f}] m, "
        f"xy travel {np.linalg.norm(motion.root_pos[-1, :2] - motion.root_pos[0, :2]):.3f} m",
        f"  contact (left, right): {motion.contact_mask.mean(axis=0).round(3).tolist()} of frames",
        f"  peak joint speed {np.abs(motion.dof_vel).max():.2f} rad/s",
        "  joint                          min      max    limit",
    ]
    for j, name in enumerate(cfg.joint_names):
        lines.append(
            f"  {name:<28}{motion.dof_pos[:, j].min():>8.3f} {motion.dof_pos[:, j].max():>8.3f}"
            f"   [{cfg.dof_lower[j]:.2f}, {cfg.dof_upper[j]:.2f}]"
        )
    lines.append("  valid: yes")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from motion.io import load_motion, save_motion

    parser = argparse.ArgumentParser(prog="kungfubot motion")
    sub = parser.add_subparsers(dest="command", required=True)
    p_import = sub.add_parser("import", help="convert SRC (.pkl, .csv, .npz) to a RobotMotion file")
    p_import.add_argument("src")
    p_import.add_argument("--out", required=True, type=Path, help="output .npz (or .csv / .pkl)")
    p_import.add_argument("--fps", type=float, help="resample to this rate")
    p_info = sub.add_parser("info", help="summary and validation of a motion file or built-in name")
    p_info.add_argument("file")
    p_build = sub.add_parser("builtins", help="regenerate assets/motions from their keyframes")
    p_build.add_argument("--out-dir", type=Path)
    args = parser.parse_args(argv)

    try:
        if args.command == "import":
            motion = load_motion(args.src)
            if args.fps:
                motion = motion.resample(args.fps)
            out = save_motion(motion, args.out)
            print(f"wrote {out}: {motion.num_frames} frames @ {motion.fps:g} fps")
        elif args.command == "info":
            print(info(load_motion(args.file), args.file))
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
