"""``python -m benchmarks.qp_commands --out FILE.npz`` / ``--compare A.npz B.npz``: every QP
command on seven clip and configuration cases, to show a refactor changes no bit.

The cases cover the default controller on three PBHC clips (the ZMP plan, centring,
skipped swings), the projection path with the stance-leg hold, stepping scale, anchoring
and hand tasks, a schedule without the kinematic test or skips, daqp, and anchoring
without the backup solver. Each control step's q, dq, kp, kd, tau, corner forces and force
levels, and the final counters, are recorded; ``--compare`` says IDENTICAL or where the
first difference is. Record on the old tree (``PYTHONPATH=OLD_TREE``), then on the new.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

PBHC = Path(__file__).resolve().parents[2] / "shared" / "data" / "pbhc_motions"
CASES = [
    ("horse", "Horse-stance_pose.pkl", {}),
    ("hooks", "Hooks_punch.pkl", {}),
    ("charleston", "Charleston_dance.pkl", {}),
    ("side_rules", "Side_kick.pkl", dict(com_mpc=False, stance_leg_hold=True, stepping_com_scale=5.0,
                                         anchor_time=0.1, hand_weight=10.0, liftoff_capture_point=False)),
    ("hooks_projection", "Hooks_punch.pkl", dict(com_mpc=False, kinematic_schedule=False, skip_swing_zmp=0.0,
                                                 skip_swing_share=0.0)),
    ("squat_daqp", "slow_squat", dict(backend="daqp")),
    ("horse_anchor", "Horse-stance_pose.pkl", dict(anchor_time=0.1, backup_backend="")),
]  # fmt: skip


class _Recorder:
    def __init__(self, inner):
        self.inner, self.name, self.log = inner, inner.name, []

    def reset(self, *args, **kwargs):
        return self.inner.reset(*args, **kwargs)

    def act(self, state, t):
        command = self.inner.act(state, t)
        parts = [
            command.q,
            command.dq,
            command.kp,
            command.kd,
            command.tau,
            self.inner.last_forces,
            self.inner.last_levels,
        ]
        self.log.append(np.concatenate([np.ravel(np.asarray(p, float)) for p in parts]))
        return command


def record(out: Path, data: Path = PBHC) -> None:
    from motion.io import load_motion
    from sim.rollout import rollout
    from wbc.config import qp_config
    from wbc.controller import QPController

    arrays = {}
    for name, source, fields in CASES:
        motion = load_motion(source if source == "slow_squat" else data / source)
        motion = motion.slice(0, min(motion.num_frames, 300 if motion.fps <= 50 else 600))
        recorder = _Recorder(QPController(qp_config(**fields)))
        traj = rollout(recorder, motion, seed=3, init_dof_noise=0.02)
        stats = recorder.inner.stats
        arrays[name] = np.array(recorder.log)
        arrays[f"{name}_stats"] = np.array([stats[k] for k in sorted(stats)], float)
        print(f"{name}: {len(recorder.log)} steps, fell {traj.fell}")
    np.savez(out, **arrays)
    print(f"wrote {out}")


def compare(a: Path, b: Path) -> bool:
    first, second = np.load(a), np.load(b)
    same = True
    for key in first.files:
        x, y = first[key], second[key] if key in second.files else None
        if y is None or x.shape != y.shape:
            print(f"{key}: shapes {x.shape} and {None if y is None else y.shape}")
            same = False
        elif not np.array_equal(x, y):
            where = np.argwhere(x != y)[0]
            print(
                f"{key}: differs, first at step {where[0]} entry {where[1]} (max {np.abs(x - y).max():.3g})"
            )
            same = False
    print("IDENTICAL" if same else "DIFFERENT")
    return same


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.qp_commands", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--out", type=Path, help="record the commands here")
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"))
    parser.add_argument("--data", type=Path, default=PBHC, help="the PBHC motions folder")
    args = parser.parse_args(argv)
    if args.out:
        record(args.out, args.data)
    if args.compare:
        return 0 if compare(*args.compare) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
