"""``kungfubot perf --env --backend warp``: the MuJoCo Warp worlds against bare ``mjw.step``.

Per world count, in one run on the same device: bare ``mujoco_warp.step`` of the batch's
own model and data (the decimation's substeps, constant controls), the control period
(``WarpPhysics.run_period``: delay, noise, pushes and the substeps) without and, on a CUDA
device, with graph capture, the torch env (``rl.torch_env.TorchTrackingEnv``: read-out,
PBHC's rewards, resets and observations on the device; random actions) and the numpy env
over the same worlds (``rl.env.TrackingEnv`` with ``backend="warp"``: one host ``World``
per world, so only up to ``--worlds`` 64). Env steps/s are worlds x control steps per
second; the first call of each (kernel loading, graph capture) is not timed.
"""

from __future__ import annotations

import time

import numpy as np

NUMPY_ENV_MAX_WORLDS = 64  # the numpy env compiles a host World per world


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
    import torch

    from motion.io import load_motion
    from rl.env import EnvConfig, TrackingEnv
    from rl.torch_env import TorchTrackingEnv
    from sim.warp_batch import WarpPhysics, import_warp
    from sim.world import World

    wp, mjw = import_warp()
    motion = load_motion(motion_name)
    host = World()
    host.reset(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0])
    rows = []
    for n in world_counts:
        env = TorchTrackingEnv(motion, EnvConfig(num_envs=n, backend="warp", device=device))
        env.reset()
        cuda = env.physics.device

        def sync(device=cuda):
            if device.is_cuda:
                wp.synchronize_device(device)

        row: dict = {"worlds": n, "device": device, "substeps": env.physics.substeps}

        def copy_of_env(graph: bool, env=env, n=n) -> WarpPhysics:
            """Worlds as the env's after its reset (states, physical rows, gains), held by PD
            on the default pose."""
            physics = WarpPhysics(host, n, device, graph=graph)
            views, source = physics.torch_views(), env.views
            for name, view in views.items():
                view[:] = source[name]
            views["target"][:] = env.default_dof_pos
            return physics

        plain = copy_of_env(graph=False)

        def bare(physics=plain):
            with wp.ScopedDevice(physics.device):
                for _ in range(physics.substeps):
                    mjw.step(physics.model, physics.data)

        row["bare"] = n * steps / _timed(bare, steps, sync)
        row["period"] = n * steps / _timed(copy_of_env(graph=False).run_period, steps, sync)
        if cuda.is_cuda:
            graphed = copy_of_env(graph=True)
            graphed.run_period()  # the warm-up period outside the capture
            row["period_graph"] = n * steps / _timed(graphed.run_period, steps, sync)
        actions = torch.randn((steps + 1, n, env.cfg.num_dof), device=env.device) * 0.3
        count = iter(range(steps + 1))

        def torch_step(env=env, actions=actions, count=count):
            env.step(actions[next(count)])

        row["torch_env"] = n * steps / _timed(torch_step, steps, sync)
        if n <= NUMPY_ENV_MAX_WORLDS:
            numpy_env = TrackingEnv(motion, EnvConfig(num_envs=n, backend="warp", device=device))
            numpy_env.reset()
            host_actions = np.random.default_rng(0).normal(scale=0.3, size=(steps + 1, n, env.cfg.num_dof))
            host_count = iter(range(steps + 1))

            def numpy_step(env=numpy_env, actions=host_actions, count=host_count):
                env.step(actions[next(count)])

            row["numpy_env"] = n * steps / _timed(numpy_step, steps, sync)
        rows.append(row)
    return rows


def print_warp(world_counts: tuple[int, ...], steps: int, device: str) -> None:
    rows = measure_warp(world_counts, steps, device)
    print(
        f"\nMuJoCo Warp on {device}, slow_squat, {steps} control steps of"
        f" {rows[0]['substeps']} substeps [env steps/s] (ratio to bare mjw.step)"
    )
    columns = [("bare", "bare mjw.step"), ("period", "control period"), ("period_graph", "period, graph")]
    columns += [("torch_env", "torch env"), ("numpy_env", "numpy env")]
    print(f"{'worlds':>7}" + "".join(f"{label:>20}" for _, label in columns))
    for row in rows:
        cells = []
        for key, _ in columns:
            if key in row:
                cells.append(f"{row[key]:>11.0f} ({row[key] / row['bare']:.2f})")
            else:
                cells.append("n/a (no CUDA)" if key == "period_graph" else f"n/a (> {NUMPY_ENV_MAX_WORLDS})")
        print(f"{row['worlds']:>7}" + "".join(f"{c:>20}" for c in cells))
