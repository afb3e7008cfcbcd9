"""``kungfubot perf --env --backend warp``: the MuJoCo Warp batch against bare ``mjw.step``.

Per world count, in one run on the same device: bare ``mujoco_warp.step`` of the batch's
own model and data (the decimation's substeps, constant controls), the batch's control
period (``WarpWorldBatch.run_period``: delay, noise, pushes and the substeps) without and,
on a CUDA device, with graph capture, the period plus the host read-out
(``step_position``), and the RL env (``rl.env.TrackingEnv`` with ``backend="warp"``: the
numpy env over the warp batch, random actions). Env steps/s are worlds x control steps
per second; the first call of each (kernel loading, graph capture) is not timed.
"""

from __future__ import annotations

import time

import numpy as np


def _timed(fn, steps: int, sync) -> float:
    fn()  # warm-up: kernel loading, graph capture
    sync()
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    sync()
    return time.perf_counter() - start


def measure_warp(
    world_counts: tuple[int, ...] = (2, 8, 32),
    steps: int = 50,
    device: str = "cpu",
    motion_name: str = "slow_squat",
) -> list[dict]:
    from motion.io import load_motion
    from rl.env import EnvConfig, TrackingEnv
    from sim.warp_batch import WarpWorldBatch, import_warp
    from sim.world import World

    wp, mjw = import_warp()
    motion = load_motion(motion_name)
    rows = []
    for n in world_counts:
        worlds = [World() for _ in range(n)]
        for world in worlds:
            world.reset(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0])
        batch = WarpWorldBatch(worlds, device=device, graph=False)
        row: dict = {"worlds": n, "device": device, "substeps": batch.substeps}
        sync = wp.synchronize_device if batch.device.is_cuda else (lambda *_: None)
        target = np.repeat(motion.dof_pos[:1], n, axis=0)
        batch._target.assign(target.astype(np.float32))

        def bare(batch=batch):
            with wp.ScopedDevice(batch.device):
                for _ in range(batch.substeps):
                    mjw.step(batch.model, batch.data)

        row["bare"] = n * steps / _timed(bare, steps, sync)
        row["period"] = n * steps / _timed(batch.run_period, steps, sync)
        if batch.device.is_cuda:
            graphed = WarpWorldBatch(worlds, device=device, graph=True)
            graphed._target.assign(target.astype(np.float32))
            row["period_graph"] = n * steps / _timed(graphed.run_period, steps, sync)
        row["step_position"] = (
            n * steps / _timed(lambda batch=batch, target=target: batch.step_position(target), steps, sync)
        )
        env = TrackingEnv(motion, EnvConfig(num_envs=n, backend="warp", device=device))
        env.reset()
        rng = np.random.default_rng(0)
        actions = rng.normal(scale=0.3, size=(steps + 1, n, env.cfg.num_dof))
        count = iter(range(steps + 1))

        def env_step(env=env, actions=actions, count=count):
            env.step(actions[next(count)])

        row["env"] = n * steps / _timed(env_step, steps, sync)
        rows.append(row)
    return rows


def print_warp(world_counts: tuple[int, ...], steps: int, device: str) -> None:
    rows = measure_warp(world_counts, steps, device)
    print(
        f"\nMuJoCo Warp on {device}, from slow_squat's first frame, {steps} control steps of"
        f" {rows[0]['substeps']} substeps [env steps/s] (ratio to bare mjw.step)"
    )
    columns = [("bare", "bare mjw.step"), ("period", "control period"), ("period_graph", "period, graph")]
    columns += [("step_position", "period + read-out"), ("env", "RL env (numpy)")]
    print(f"{'worlds':>7}" + "".join(f"{label:>20}" for _, label in columns))
    for row in rows:
        cells = []
        for key, _ in columns:
            if key not in row:
                cells.append(f"{'n/a (no CUDA)':>20}")
            else:
                cells.append(f"{row[key]:>11.0f} ({row[key] / row['bare']:.2f})")
        print(f"{row['worlds']:>7}" + "".join(f"{c:>20}" for c in cells))
