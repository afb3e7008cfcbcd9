"""The ``kungfubot`` console script: one entry that dispatches to each package's command."""

from __future__ import annotations

import os
import sys

USAGE = """usage: kungfubot COMMAND ... [--robot g1|g1_29dof]

--robot NAME, on any command, picks the robot: g1 (23 DoF, wrists locked: PBHC's robot, the
default) or g1_29dof (the wrists actuated; assets/g1_29dof.toml).

commands:
  motion import SRC --out OUT.npz   convert a PBHC/GMR .pkl, a retargeted .csv, a BeyondMimic .npz
  motion export SRC --format F --out OUT
                                    write a motion for another tool: gmr | beyondmimic | pbhc | csv
  motion info FILE                  frames, fps, duration, root and joint ranges, validation
  motion process SRC --out OUT.npz  human motion (BVH, SMPL/AMASS, GVHMR) through the pipeline to the G1
  motion plot FILE --out FIG.png    joint curves, contacts, CoM / ZMP track
  motion zmp-filter SRC --out OUT   move a motion's CoM so its ZMP stays in the support
  motion feasibility FILE           where the robot cannot perform it as given (torque, ZMP per window)
  motion optimize SRC --out OUT.npz the dynamically feasible G1 motion nearest to SRC (trajectory
                                    optimisation, IPOPT) [--report R.json] [--window S]
  motion builtins                   regenerate assets/motions/*.npz from their keyframes
  motion refine MOTION --out OUT    track with the QP in MuJoCo, write what the robot did
  track MOTION --controller SPEC    roll out a controller, print metrics; SPEC: pd | qp[:BACKEND][,KEY=VALUE...]
                                    | teacher[:...] | onnx:PATH | rl:CKPT | residual:CKPT
  train MOTION [--residual | --teacher qp] [--envs N] (--minutes M | --steps S) [--out DIR] [--resume DIR]
                                    PBHC PPO (a residual over the QP, or DAgger from the QP first);
                                    checkpoints + progress.csv (--eval-every N: ELR and errors on the way)
  curves RUN... --out FIG.png       the periodic evaluations of several runs against samples
  rl export RUN --out FILE.pt       a slim checkpoint (no optimiser state) that rl: / residual: load
  rl export-onnx RUN --out F.onnx   the actor as ONNX, with F.json (observation layout)
  rl soup A.pt B.pt ... --out F.pt  the checkpoints' actor weights averaged (points of one run's PPO stage)
  bench [--quick] [--motions ...] [--controllers ...] [--workers N]
                                    controllers x motions x seeds -> results.json, metrics.csv/.md, summary.png
  ablate NAME [--train] [--motions ...] the paper's claims, one command each: sigma | contact-mask |
                                    sim2sim | filter (also `bench --preset NAME`)
  render MOTION --controller SPEC --out FILE.mp4 [--gif]
                                    headless video with a ghost of the reference
  perf [--qp] [--env] [--train ...] [--optimize]
                                    our world's step cost against a bare mj_step; the QP's step;
                                    env throughput; a training iteration split into its parts;
                                    trajectory-optimisation solve time per second of motion
"""


def _take_flag(argv: list[str], flag: str) -> tuple[list[str], str]:
    """``argv`` without its ``FLAG VALUE`` / ``FLAG=VALUE``, and VALUE."""
    out, value, i = [], "", 0
    while i < len(argv):
        if argv[i] == flag:
            value = argv[i + 1] if i + 1 < len(argv) else ""
            i += 2
            continue
        if argv[i].startswith(flag + "="):
            value = argv[i].split("=", 1)[1]
        else:
            out.append(argv[i])
        i += 1
    return out, value


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede importing mujoco
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    if "--robot" in argv or any(a.startswith("--robot=") for a in argv):
        argv, robot = _take_flag(argv, "--robot")
        from robot.config import ROBOTS, use_robot

        if robot not in ROBOTS:
            print(f"error: --robot {robot!r}: known robots are {', '.join(ROBOTS)}", file=sys.stderr)
            return 2
        use_robot(robot)  # before any model is built; worker processes inherit it
    command, rest = argv[0], argv[1:]
    try:
        return _dispatch(command, rest)
    except Exception as exc:
        if not _is_user_error(exc):
            raise
        print(f"kungfubot {command}: error: {exc}", file=sys.stderr)
        return 2


# what a user's input causes (a missing or malformed file, a bad spec): one line, not a traceback
USER_ERRORS = (
    ("motion.io", "MotionNotFoundError"),
    ("motion.format", "MotionValidationError"),
    ("rl.policy", "CheckpointError"),
    ("benchmarks.controllers", "ControllerSpecError"),
)


def _is_user_error(exc: Exception) -> bool:
    loaded = (getattr(sys.modules[module], name) for module, name in USER_ERRORS if module in sys.modules)
    return any(isinstance(exc, kind) for kind in loaded)


def _dispatch(command: str, rest: list[str]) -> int:
    if command == "motion" and rest[:1] == ["refine"]:
        from wbc.refine import main as refine_main  # needs the QP controller: above motion/

        return refine_main(rest[1:])
    if command == "motion":
        from motion.__main__ import main as motion_main

        return motion_main(rest)
    if command == "track":
        from benchmarks.track import main as track_main

        return track_main(rest)
    if command == "train":
        from rl.__main__ import train_main

        return train_main(rest)
    if command == "rl":
        from rl.__main__ import main as rl_main

        return rl_main(rest)
    if command == "curves":
        from rl.curves import main as curves_main

        return curves_main(rest)
    if command == "bench" and any(a == "--preset" or a.startswith("--preset=") for a in rest):
        rest, preset = _take_flag(rest, "--preset")  # `bench --preset NAME ...` is `ablate NAME ...`
        command, rest = "ablate", [preset, *rest]
    if command == "ablate":
        from benchmarks.ablate import main as ablate_main

        return ablate_main(rest)
    if command == "bench":
        from benchmarks.bench import main as bench_main

        return bench_main(rest)
    if command == "render":
        from benchmarks.render import main as render_main

        return render_main(rest)
    if command == "perf":
        from benchmarks.perf import main as perf_main

        return perf_main(rest)
    print(f"kungfubot: unknown command {command!r}\n\n{USAGE}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
