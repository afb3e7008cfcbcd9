"""The ``kungfubot`` console script: one entry that dispatches to each package's command."""

from __future__ import annotations

import sys

USAGE = """usage: kungfubot COMMAND ...

commands:
  motion import SRC --out OUT.npz   convert a PBHC .pkl / retargeted .csv / .npz to a RobotMotion
  motion info FILE                  frames, fps, duration, root and joint ranges, validation
  motion builtins                   regenerate assets/motions/*.npz from their keyframes
  motion refine MOTION --out OUT    track with the QP in MuJoCo, write what the robot did
  track MOTION --controller SPEC    roll out a controller (pd | onnx:PATH | qp[:BACKEND]), print metrics
  perf                              our world's step cost against a bare mj_step
"""


def main(argv: list[str] | None = None) -> int:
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
    if command == "perf":
        from benchmarks.perf import main as perf_main

        return perf_main(rest)
    print(f"kungfubot: unknown command {command!r}\n\n{USAGE}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
