"""``kungfubot perf --train``: one training iteration split into its parts, and the
samples/s of an old source tree (``--baseline-tree``) measured the same way."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import mujoco

from benchmarks.perf import standing_pose
from sim.command import Command
from sim.world import World


def measure_train(
    num_envs: int = 8,
    steps_per_env: int = 96,
    iterations: int = 6,
    warmup: int = 2,
    motion_name: str = "slow_squat",
    threads: int = 1,
    teacher: bool = False,
    workers: int = 1,
    critic_bf16: bool = False,
) -> dict:
    """One ``kungfubot train`` iteration split into its parts, microseconds per sample:
    physics (the worlds' ``mj_step``), env (the env's Python), inference (networks and
    buffers while collecting), teacher (QP labels, with ``teacher``), update (PPO, or the
    DAgger regression) and the rest (GAE, logging); and samples/s against raw physics on
    the same thread (bare ``mj_step``s of the same worlds). PBHC mode at Table 8 network
    sizes unless ``teacher``; ``critic_bf16``: the update's critic under bfloat16 autocast
    (``PPOConfig.critic_bf16``). The first ``warmup`` iterations are not counted."""
    import tempfile

    import torch

    from rl import train as T
    from rl.ppo import PPOConfig

    torch.set_num_threads(threads)
    config = T.TrainConfig(
        motion=motion_name, num_envs=num_envs, steps_per_env=steps_per_env, save_every=10**9,
        teacher="qp" if teacher else "", workers=workers,
        teacher_config=T.TeacherConfig(minutes=1e9), ppo=PPOConfig(critic_bf16=critic_bf16),
    )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        runner = T.Runner(config, Path(tmp))
        try:
            return _time_runner(runner, config, iterations, warmup, teacher, num_envs, steps_per_env)
        finally:
            runner.close()


def _raw_physics(num_envs: int, count: int = 200) -> float:
    """Bare ``mj_step``s of ``num_envs`` fresh worlds under a PD hold [control steps/s]."""
    from robot.config import load_robot_config

    cfg = load_robot_config()
    worlds = [World() for _ in range(num_envs)]
    hold = Command.position(cfg.default_dof_pos, cfg.kp, cfg.kd)
    for world in worlds:
        standing_pose(world)
        world.apply(hold)
    start = time.perf_counter()
    for _ in range(count):
        for world in worlds:
            mujoco.mj_step(world.model, world.data, world.substeps)
    return num_envs * count / (time.perf_counter() - start)


def _time_runner(runner, config, iterations, warmup, teacher, num_envs, steps_per_env) -> dict:
    from rl import train as T

    obs, critic = runner.env.reset()
    parts = dict.fromkeys(T.TIMING_PARTS, 0.0)
    wall = 0.0
    for it in range(warmup + iterations):
        runner.timing = dict.fromkeys(T.TIMING_PARTS, 0.0)
        start = time.perf_counter()
        if teacher:
            obs, critic, *_ = runner.collect_dagger(obs, critic)
            t1 = time.perf_counter()
            T.clone_step(runner.model, runner.clone_optimizer, runner.dagger, runner.rng,
                         config.teacher_config, runner.learner)  # fmt: skip
        else:
            obs, critic, batch, *_ = runner.collect(obs, critic)
            t1 = time.perf_counter()
            runner.ppo.update(batch)
        runner.timing["update"] = time.perf_counter() - t1
        if it >= warmup:
            wall += time.perf_counter() - start
            for key in parts:
                parts[key] += runner.timing[key]
    raw = _raw_physics(num_envs)
    samples = num_envs * steps_per_env * iterations
    if not teacher:  # the PPO update's arithmetic against the machine's matrix-multiply rate
        flops = update_flops_per_sample(runner.model, runner.ppo.config)
        update_s = parts["update"] / samples
        out_flops = {
            "update_flops_per_sample": flops,
            "update_gflops": flops / update_s / 1e9,
            "matmul_gflops": matmul_gflops(
                runner.model, num_envs * steps_per_env // runner.ppo.config.minibatches
            ),
        }
    else:
        out_flops = {}
    out = {f"{k}_us": 1e6 * v / samples for k, v in parts.items()}
    out["other_us"] = 1e6 * (wall - sum(parts.values())) / samples
    out["total_us"] = 1e6 * wall / samples
    out["samples_per_s"] = samples / wall
    out["raw_physics_steps_per_s"] = raw
    out["ratio_to_raw_physics"] = out["samples_per_s"] / raw
    out.update(out_flops)
    return out


def update_flops_per_sample(model, ppo_config) -> float:
    """Floating-point operations the PPO update spends on one sample: each epoch runs it
    forward (2 per weight: a multiply and an add) and backward (4 per weight: the input and
    the weight gradients) through the actor and the critic; activations, the loss and Adam
    are left out (they cost O(width), not O(width^2))."""
    import torch

    weights = sum(m.weight.numel() for m in model.modules() if isinstance(m, torch.nn.Linear))
    return 6.0 * weights * ppo_config.epochs


def matmul_gflops(model, batch: int, repeats: int = 20) -> float:
    """The rate [GFLOP/s] of this machine's matrix multiplies at the update's shapes (a
    mini-batch through each layer of the networks, forward), on the current torch threads:
    the ceiling the update could reach."""
    import torch

    layers = [m for m in model.modules() if isinstance(m, torch.nn.Linear)]
    inputs = [torch.randn(batch, m.in_features) for m in layers]
    with torch.no_grad():
        for m, x in zip(layers, inputs, strict=True):
            m(x)
        start = time.perf_counter()
        for _ in range(repeats):
            for m, x in zip(layers, inputs, strict=True):
                torch.mm(x, m.weight.t())
        seconds = time.perf_counter() - start
    flops = repeats * sum(2.0 * batch * m.weight.numel() for m in layers)
    return flops / seconds / 1e9


# Runs in a subprocess on another source tree (an old commit's worktree): only what every
# version of the runner had (Runner, env.reset, collect, ppo.update).
_BASELINE_SCRIPT = """
import sys, tempfile, time
from pathlib import Path
import torch
from rl.train import Runner, TrainConfig
torch.set_num_threads(int(sys.argv[3]))
n, steps = int(sys.argv[1]), int(sys.argv[2])
with tempfile.TemporaryDirectory() as tmp:
    runner = Runner(TrainConfig(motion="slow_squat", num_envs=n, steps_per_env=steps, save_every=10**9), Path(tmp))
    obs, critic = runner.env.reset()
    wall = 0.0
    for it in range(8):
        start = time.perf_counter()
        obs, critic, batch, *_ = runner.collect(obs, critic)
        runner.ppo.update(batch)
        if it >= 2:
            wall += time.perf_counter() - start
print(n * steps * 6 / wall)
"""


def measure_baseline_tree(
    tree: str | Path, num_envs: int = 8, steps_per_env: int = 96, threads: int = 1
) -> float:
    """Training samples/s of the source tree ``tree`` (PBHC mode, slow_squat), in a subprocess
    whose imports resolve to that tree."""
    return float(run_in_tree(tree, _BASELINE_SCRIPT, str(num_envs), str(steps_per_env), str(threads)))


def run_in_tree(tree: str | Path, script: str, *args: str) -> str:
    """The last line ``script`` prints, run in a subprocess whose imports resolve to the
    source tree ``tree`` (e.g. a worktree of an old commit)."""
    import os
    import subprocess

    env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
    out = subprocess.run(
        [sys.executable, "-c", script, *args],
        env=env,
        cwd=str(tree),
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip().splitlines()[-1]
