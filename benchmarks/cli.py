"""The ``kungfubot`` console script: one entry that dispatches to each package's command."""

from __future__ import annotations

import os
import sys

USAGE = """usage: kungfubot COMMAND ...

commands:
  motion import SRC --out OUT.npz   convert a PBHC .pkl / retargeted .csv / .npz to a RobotMotion
  motion info FILE                  frames, fps, duration, root and joint ranges, validation
  motion feasibility FILE           where the robot cannot perform it as given (torque, ZMP per window)
  motion builtins                   regenerate assets/motions/*.npz from their keyframes
  motion refine MOTION --out OUT    track with the QP in MuJoCo, write what the robot did
  track MOTION --controller SPEC    roll out a controller (pd | onnx:PATH | qp[:BACKEND][,KEY=VALUE...]), print metrics
  train MOTION [--residual | --teacher qp] [--envs N] (--minutes M | --steps S) [--out DIR] [--resume DIR]
                                    PBHC PPO (a residual over the QP, or DAgger from the QP first);
                                    checkpoints + progress.csv (--eval-every N: ELR and errors on the way)
  curves RUN... --out FIG.png       the periodic evaluations of several runs against samples
  bench [--quick] [--motions ...] [--controllers ...] [--workers N]
                                    controllers x motions x seeds -> results.json, metrics.csv/.md, summary.png
  render MOTION --controller SPEC --out FILE.mp4 [--gif]
                                    headless video with a ghost of the reference
  perf [--qp]                       our world's step cost against a bare mj_step (and the QP's step)
"""


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede importing mujoco
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    command, rest = argv[0], argv[1:]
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
        from rl.train import main as train_main

        return train_main(rest)
    if command == "curves":
        from rl.curves import main as curves_main

        return curves_main(rest)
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
