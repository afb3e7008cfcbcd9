"""``python -m benchmarks.warp_sizing [CLIPS...]``: the contact and constraint counts a world
reaches, to size MuJoCo Warp's per-world pools (``sim.warp_batch.DEFAULT_NCONMAX``,
``DEFAULT_NJMAX``). PD replay of each clip on the host MuJoCo, continued through its falls
(a robot on the floor touches it with the most bodies); the peak ``ncon`` and ``nefc`` over
every physics substep. Default clips: the PBHC files in ``../shared/data/pbhc_motions``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mujoco

from motion.io import load_motion
from sim.pd import PDReplay
from sim.world import World

DEFAULT_DIR = Path(__file__).resolve().parents[2] / "shared/data/pbhc_motions"


def peaks(path: str, world: World) -> dict:
    motion = load_motion(path).resample(world.control_hz)
    controller = PDReplay()
    state = world.reset(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0])
    controller.reset(motion, state)
    ncon = nefc = 0
    fell = None
    for k in range(motion.num_frames - 1):
        world.apply(controller.act(state, k * world.control_dt))
        for _ in range(world.substeps):
            mujoco.mj_step(world.model, world.data)
            ncon, nefc = max(ncon, world.data.ncon), max(nefc, world.data.nefc)
        state = world.state()
        if fell is None and world.has_fallen(state):
            fell = k
    return {"frames": motion.num_frames, "fell_at": fell, "ncon": ncon, "nefc": nefc}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.warp_sizing", description=__doc__)
    parser.add_argument("clips", nargs="*", help="motion files or names (default: the PBHC clips)")
    args = parser.parse_args(argv)
    clips = args.clips or sorted(str(p) for p in DEFAULT_DIR.glob("*.pkl"))
    if not clips:
        parser.error(f"no clips given and none in {DEFAULT_DIR}")
    world = World()
    print(f"{'clip':<28}{'frames':>8}{'falls at':>10}{'max ncon':>10}{'max nefc':>10}")
    for clip in clips:
        p = peaks(clip, world)
        fell = "-" if p["fell_at"] is None else str(p["fell_at"])
        print(f"{Path(clip).stem:<28}{p['frames']:>8}{fell:>10}{p['ncon']:>10}{p['nefc']:>10}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
