"""``kungfubot perf``: cost of one physics step of our world against a bare ``mj_step``.

Both are timed in the same process on the same compiled model: the bare loop calls
``mj_step`` with constant controls; the world loop goes through ``World.step`` (PD torque
recomputed every substep, state read-out every control step). The printed ratio is what
later issues hold their environments to.
"""

from __future__ import annotations

import argparse
import sys
import time

import mujoco
import numpy as np

from motion.config import load_robot_config
from sim.command import Command
from sim.world import World


def _standing(world: World) -> None:
    cfg = world.config
    world.reset(np.array([0.0, 0.0, 0.79]), np.array([1.0, 0, 0, 0]), cfg.default_dof_pos)


def measure(control_steps: int = 2000, repeats: int = 5) -> dict[str, float]:
    cfg = load_robot_config()
    world = World()
    command = Command.position(cfg.default_dof_pos.copy(), cfg.kp, cfg.kd)
    physics_steps = control_steps * world.substeps
    bare, ours = [], []
    for _ in range(repeats):
        _standing(world)
        world.data.ctrl[:] = 0.0
        start = time.perf_counter()
        for _ in range(physics_steps):
            mujoco.mj_step(world.model, world.data)
        bare.append((time.perf_counter() - start) / physics_steps)

        _standing(world)
        start = time.perf_counter()
        for _ in range(control_steps):
            world.step(command)
        ours.append((time.perf_counter() - start) / physics_steps)
    bare_us, ours_us = 1e6 * float(np.median(bare)), 1e6 * float(np.median(ours))
    return {
        "bare_mj_step_us": bare_us,
        "world_us_per_physics_step": ours_us,
        "ratio": ours_us / bare_us,
        "world_realtime_factor": world.model.opt.timestep / (ours_us * 1e-6),
        "physics_hz": world.physics_hz,
        "control_hz": world.control_hz,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kungfubot perf", description=__doc__)
    parser.add_argument("--steps", type=int, default=2000, help="control steps per timing")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    r = measure(args.steps, args.repeats)
    print(f"world: {r['physics_hz']} Hz physics, {r['control_hz']} Hz control, median of {args.repeats} runs")
    print(f"bare mj_step            {r['bare_mj_step_us']:8.2f} us")
    print(f"World.step per substep  {r['world_us_per_physics_step']:8.2f} us")
    print(f"ratio (ours / bare)     {r['ratio']:8.2f}")
    print(f"real-time factor (ours) {r['world_realtime_factor']:8.1f} x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
