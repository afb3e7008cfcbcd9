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
from pathlib import Path

import mujoco
import numpy as np

from benchmarks.perf_qp import measure_qp, print_qp  # noqa: F401  (measure_qp: older trees' baseline script)
from robot.config import load_robot_config
from sim.command import Command
from sim.world import World


def standing_pose(world: World) -> None:
    cfg = world.config
    world.reset(np.array([0.0, 0.0, 0.79]), np.array([1.0, 0, 0, 0]), cfg.default_dof_pos)


def measure(control_steps: int = 2000, repeats: int = 5) -> dict[str, float]:
    cfg = load_robot_config()
    world = World()
    command = Command.position(cfg.default_dof_pos.copy(), cfg.kp, cfg.kd)
    physics_steps = control_steps * world.substeps
    bare, ours = [], []
    for _ in range(repeats):
        standing_pose(world)
        world.data.ctrl[:] = 0.0
        start = time.perf_counter()
        for _ in range(physics_steps):
            mujoco.mj_step(world.model, world.data)
        bare.append((time.perf_counter() - start) / physics_steps)

        standing_pose(world)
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


def measure_retarget(frames: int = 300) -> dict:
    """Retargeting speed [frames/s] on the robot's own FK of a built-in motion (known answer)."""
    from motion.io import load_motion
    from motion.retarget import RetargetConfig, Retargeter

    motion = load_motion("front_kick").slice(0, frames)
    retargeter = Retargeter(RetargetConfig(skeleton=None, scale=1.0))
    joints = retargeter.robot_points(motion)
    start = time.perf_counter()
    result = retargeter.retarget(joints, motion.fps)
    wall = time.perf_counter() - start
    return {
        "frames": motion.num_frames,
        "frames_per_s": motion.num_frames / wall,
        "residual_mm": float(result.residual_mm.mean()),
    }


def measure_locked_retarget(motion_path: str, iteration_caps: tuple[int, ...] = (100, 10000)) -> dict:
    """Hard-foot-locked IK of a clip's own FK points with its contact mask as stance, once per
    cap on the locked step's iterations (``RetargetConfig.lock_max_iter``; 10000 is ProxQP's
    default). A PBHC clip's feet slide while its mask says stance, so locking them makes
    some frames unreachable: wall time per cap, and whether the results are identical."""
    from motion.io import load_motion
    from motion.retarget import RetargetConfig, Retargeter

    motion = load_motion(motion_path).resample(50.0)
    stance = (motion.contact_mask >= 0.5).astype(float)
    out: dict = {"frames": motion.num_frames}
    results = []
    for cap in iteration_caps:
        retargeter = Retargeter(
            RetargetConfig(skeleton=None, scale=1.0, hard_foot_lock=True, lock_max_iter=cap)
        )
        points = retargeter.robot_points(motion)
        start = time.perf_counter()
        results.append(retargeter.retarget(points, motion.fps, stance=stance).motion.dof_pos)
        out[f"cap_{cap}_s"] = time.perf_counter() - start
    out["identical"] = all(np.array_equal(results[0], r) for r in results[1:])
    return out


def measure_env(
    num_envs: int = 8, steps: int = 200, motion_name: str = "slow_squat", repeats: int = 1
) -> dict:
    """Throughput of the RL tracking env [env steps/s] against the raw physics of the same
    worlds in the same run: the env alone (random actions), the env plus actor inference,
    and the residual mode (the QP inside the env) with inference.

    Raw physics is ``num_envs`` x decimation bare ``mj_step``s per control step, from the
    env's own reset states under a PD hold of the default pose loaded once. The env runs also report
    their physics share: the fraction of their wall time spent inside the worlds' step
    calls (``WorldBatch.physics_seconds``), i.e. the ratio to the physics of exactly the
    states the env visited. Each figure is the median over ``repeats`` runs."""
    import torch

    from motion.io import load_motion
    from rl.env import EnvConfig, TrackingEnv
    from rl.ppo import ActorCritic, PPOConfig
    from rl.spaces import num_actions

    torch.set_num_threads(1)  # as in training: one process per core (2 threads under load: 17x slower)
    motion = load_motion(motion_name)
    rng = np.random.default_rng(0)
    out: dict[str, float] = {"num_envs": num_envs}

    def rate(env: TrackingEnv, actor: ActorCritic | None, count: int) -> tuple[float, float]:
        obs, _ = env.reset()
        env.batch.physics_seconds = 0.0
        start = time.perf_counter()
        for _ in range(count):
            if actor is None:
                actions = rng.normal(size=(num_envs, num_actions()))
            else:
                with torch.no_grad():
                    actions = actor.act_deterministic(torch.from_numpy(obs)).numpy()
            obs, *_ = env.step(actions)
        elapsed = time.perf_counter() - start
        return num_envs * count / elapsed, env.batch.physics_seconds / elapsed

    def raw(env: TrackingEnv) -> float:
        env.reset()
        hold = Command.position(env.cfg.default_dof_pos, env.cfg.kp, env.cfg.kd)
        for world in env.worlds:  # PD on the default pose, loaded once: the robots topple as in the env
            world.apply(hold)
        start = time.perf_counter()
        for _ in range(steps):
            for world in env.worlds:
                mujoco.mj_step(world.model, world.data, world.substeps)
        return num_envs * steps / (time.perf_counter() - start)

    env = TrackingEnv(motion, EnvConfig(num_envs=num_envs))
    model = ActorCritic(env.obs_dim, env.critic_dim, num_actions(), env.num_terms, PPOConfig())
    residual = TrackingEnv(motion, EnvConfig(num_envs=num_envs, residual=True))
    runs = []
    for _ in range(repeats):
        run = {"raw_physics_steps_per_s": raw(env)}
        run["env_steps_per_s"], run["env_physics_share"] = rate(env, None, steps)
        run["env_policy_steps_per_s"], run["env_policy_physics_share"] = rate(env, model, steps)
        run["residual_policy_steps_per_s"], run["residual_policy_physics_share"] = rate(
            residual, model, max(steps // 4, 10)
        )
        runs.append(run)
    out.update({key: float(np.median([run[key] for run in runs])) for key in runs[0]})
    raw = out["raw_physics_steps_per_s"]
    out.update(
        {
            k.replace("_steps_per_s", "_ratio"): out[k] / raw
            for k in list(out)
            if k.endswith("_per_s") and k != "raw_physics_steps_per_s"
        }
    )
    return out


def main(argv: list[str] | None = None) -> int:
    from benchmarks.perf_train import measure_baseline_tree, measure_train

    parser = argparse.ArgumentParser(prog="kungfubot perf", description=__doc__)
    parser.add_argument("--steps", type=int, default=2000, help="control steps per timing")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--qp",
        nargs="*",
        metavar="BACKEND",
        help="also time the QP controller with these backends (default: all installed)",
    )
    parser.add_argument(
        "--no-plan",
        action="store_true",
        help="with --qp: also time each backend without the ZMP-preview CoM plan",
    )
    parser.add_argument("--retarget", action="store_true", help="also time the retargeting IK")
    parser.add_argument(
        "--optimize",
        action="store_true",
        help="only time the trajectory optimisation (s of solve per s of motion)",
    )
    parser.add_argument("--env", action="store_true", help="also time the RL env against raw physics")
    parser.add_argument("--envs", type=int, default=8, help="worlds in the RL env timing")
    parser.add_argument(
        "--backend",
        choices=("mujoco", "warp"),
        default="mujoco",
        help="with --env: the physics timed (warp: MuJoCo Warp against bare mjw.step, per --worlds)",
    )
    parser.add_argument("--device", default="cpu", help="with --backend warp: the warp device (cpu, cuda)")
    parser.add_argument(
        "--worlds", type=int, nargs="+", default=[2, 8, 32], help="with --backend warp: the world counts"
    )
    parser.add_argument(
        "--train",
        nargs="*",
        metavar="ENVSxSTEPS",
        help="also split training iterations into physics / env / inference / teacher / update "
        "[us per sample] for each layout (default: 8x96 32x24)",
    )
    parser.add_argument("--teacher", action="store_true", help="with --train: the DAgger stage (QP labels)")
    parser.add_argument("--threads", type=int, default=1, help="with --train: torch threads")
    parser.add_argument("--workers", type=int, default=1, help="with --train: env worker processes")
    parser.add_argument(
        "--critic-bf16",
        action="store_true",
        help="with --train: time each layout also with the update's critic in bfloat16 (PPOConfig.critic_bf16), "
        "in the same run, and print the ratios",
    )
    parser.add_argument(
        "--baseline-tree",
        type=Path,
        help="with --train: also time this source tree's training (e.g. a worktree of an old commit) "
        "at 8x96, 1 thread, in the same run; with --qp: its QP step, in rounds alternating with ours",
    )
    parser.add_argument(
        "--qp-motion", default="front_kick", help="with --qp: the motion tracked (a name or a file)"
    )
    parser.add_argument("--qp-steps", type=int, default=150, help="with --qp: control steps per rollout")
    args = parser.parse_args(argv)
    if args.optimize:
        from benchmarks.perf_optimize import print_optimize

        print_optimize()
        return 0
    if args.train is not None:
        print(
            f"training iterations on slow_squat ({'DAgger from the QP' if args.teacher else 'PBHC PPO'},"
            f" {args.threads} torch thread(s), {args.workers} env process(es)), us per sample;"
            " samples/s and ratio to raw physics on one thread"
        )
        keys = ("physics", "env", "inference", "teacher", "update", "other", "total")
        print(
            f"{'layout':<8}"
            + "".join(f"{k:>10}" for k in keys)
            + f"{'samples/s':>11}{'raw phys':>10}{'ratio':>7}"
        )
        precisions = (False, True) if args.critic_bf16 and not args.teacher else (False,)
        runs = [(layout, bf16) for layout in args.train or ["8x96", "32x24"] for bf16 in precisions]
        float32 = None
        for layout, bf16 in runs:
            n, steps = (int(x) for x in layout.lower().split("x"))
            t = measure_train(
                n, steps, threads=args.threads, teacher=args.teacher, workers=args.workers, critic_bf16=bf16
            )
            label = f"{layout} bf16" if bf16 else layout
            print(
                f"{label:<8}" + "".join(f"{t[k + '_us']:>10.0f}" for k in keys)
                + f"{t['samples_per_s']:>11.0f}{t['raw_physics_steps_per_s']:>10.0f}{t['ratio_to_raw_physics']:>7.3f}"
            )  # fmt: skip
            last = t["samples_per_s"]
            if bf16:
                print(
                    f"{'':<8}critic in bf16: {t['samples_per_s'] / float32['samples_per_s']:.2f}x the float32 "
                    f"row's samples/s, its update {float32['update_us'] / t['update_us']:.2f}x as fast"
                )
            elif "update_gflops" in t:
                float32 = t
                print(
                    f"{'':<8}update: {t['update_flops_per_sample'] / 1e6:.1f} MFLOP a sample, run at "
                    f"{t['update_gflops']:.1f} GFLOP/s = {t['update_gflops'] / t['matmul_gflops']:.2f} of this "
                    f"machine's matmul rate at its shapes ({t['matmul_gflops']:.1f} GFLOP/s); at that rate the "
                    f"update alone would cost {t['update_flops_per_sample'] / t['matmul_gflops'] / 1e3:.0f} us a sample"
                )
        if args.baseline_tree is not None:
            base = measure_baseline_tree(args.baseline_tree)
            print(
                f"baseline {args.baseline_tree} (8x96, 1 thread, 1 process): {base:.0f} samples/s;"
                f" the last layout above runs {last / base:.2f}x that"
            )
        if not (args.env or args.qp is not None or args.retarget):
            return 0
    r = measure(args.steps, args.repeats)
    print(f"world: {r['physics_hz']} Hz physics, {r['control_hz']} Hz control, median of {args.repeats} runs")
    print(f"bare mj_step            {r['bare_mj_step_us']:8.2f} us")
    print(f"World.step per substep  {r['world_us_per_physics_step']:8.2f} us")
    print(f"ratio (ours / bare)     {r['ratio']:8.2f}")
    print(f"real-time factor (ours) {r['world_realtime_factor']:8.1f} x")
    if args.retarget:
        rt = measure_retarget()
        print(
            f"\nretargeting (front_kick, {rt['frames']} frames, robot FK targets): "
            f"{rt['frames_per_s']:.0f} frames/s, mean residual {rt['residual_mm']:.2f} mm"
        )
        clip = Path(__file__).resolve().parents[2] / "shared/data/pbhc_motions/Horse-stance_pose.pkl"
        if clip.exists():
            lk = measure_locked_retarget(str(clip))
            print(
                f"hard-locked IK of Horse-stance_pose ({lk['frames']} frames): locked step capped at 100"
                f" iterations {lk['cap_100_s']:.2f} s, at ProxQP's default 10000 {lk['cap_10000_s']:.2f} s"
                f" (ratio {lk['cap_10000_s'] / lk['cap_100_s']:.0f}x), results identical: {lk['identical']}"
            )
        else:
            print(f"hard-locked IK: skipped ({clip} not found)")
    if args.env and args.backend == "warp":
        from benchmarks.perf_warp import print_warp

        print_warp(tuple(args.worlds), max(args.steps // 40, 10), args.device)
    elif args.env:
        e = measure_env(args.envs, repeats=args.repeats)
        print(
            f"\nRL env on slow_squat, {e['num_envs']} worlds, one thread, median of {args.repeats} [env steps/s]"
            " (ratio to raw physics) [physics share of the run]"
        )
        print(f"raw physics (N x decimation mj_step) {e['raw_physics_steps_per_s']:8.0f}")
        for key, label in (
            ("env", "env, random actions"),
            ("env_policy", "env + actor inference"),
            ("residual_policy", "residual (QP in env) + actor"),
        ):
            print(
                f"{label:<37}{e[key + '_steps_per_s']:8.0f}  ({e[key + '_ratio']:.2f})"
                f"  [{e[key + '_physics_share']:.2f}]"
            )
    if args.qp is not None:
        print_qp(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
