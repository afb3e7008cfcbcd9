"""``python -m benchmarks.clone_probe``: where a DAgger clone differs from its QP teacher.

Three measurements on teacher-executed states in the randomised world (docs/teacher.md):

* ``per-joint RUN MOTION``: the run's actor against the QP's labels, mean squared error
  per joint (action units^2) and as torque at the PD gains;
* ``history MOTION``: the running QP's label against a freshly reset QP's at the same
  state, every 10th step (does a label depend on the QP's own history?);
* ``regression MOTION``: a Table-8 actor fitted on such states with and without the
  pelvis's linear velocity as an input, held-out error on every fifth 50-step block.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from motion.io import load_motion
from rl.env import EnvConfig, TrackingEnv
from robot import rotations
from robot.config import load_robot_config
from sim.randomization import DomainRandomization


def teacher_states(motion: str, steps: int, actor_obs: str, envs: int, seed: int, noise: float = 0.0):
    """(obs, pelvis-frame linear velocity, labels) of ``steps`` teacher-executed steps of
    ``envs`` worlds; ``noise`` (action units) on the executed labels moves off their path."""
    env = TrackingEnv(
        load_motion(motion),
        EnvConfig(
            num_envs=envs,
            teacher=True,
            actor_obs=actor_obs,
            domain_randomization=DomainRandomization(),
            seed=seed,
        ),
    )
    rng = np.random.default_rng(0)  # the noise on the executed labels
    obs, _ = env.reset()
    observed, velocity, labels = [], [], []
    for _ in range(steps):
        label = env.teacher_actions()
        state = env.batch_state
        velocity.append(rotations.rotate_inverse(state.root_quat, state.root_lin_vel))
        observed.append(obs.copy())
        labels.append(label.copy())
        obs, *_ = env.step(label + rng.normal(0.0, noise, label.shape) if noise else label)
    return np.concatenate(observed), np.concatenate(velocity), np.concatenate(labels)


def per_joint(run: str, motion: str, steps: int) -> None:
    from rl.policy import read_checkpoint
    from rl.ppo import ActorCritic, PPOConfig
    from rl.spaces import num_actions

    ckpt = read_checkpoint(f"{run}/model.pt")
    config = ckpt["config"] if isinstance(ckpt["config"], dict) else json.loads(ckpt["config"])
    obs, _, labels = teacher_states(motion, steps, config["actor_obs"], 8, seed=5)
    model = ActorCritic(ckpt["obs_dim"], ckpt["critic_dim"], num_actions(), ckpt["num_terms"], PPOConfig())
    model.load_state_dict(ckpt["model"])
    with torch.no_grad():
        predicted = model.act_deterministic(torch.from_numpy(obs)).numpy()
    error2 = ((predicted - labels) ** 2).mean(axis=0)
    cfg = load_robot_config()
    print(f"{len(obs)} states; mean squared error {error2.mean():.4f} (action units^2)")
    for name, e, kp in sorted(zip(cfg.joint_names, error2, cfg.kp, strict=True), key=lambda r: -r[1]):
        print(f"{name:28s} {e:.4f}  torque RMS {kp * 0.25 * np.sqrt(e):6.2f} N m")


def history(motion: str, steps: int) -> None:
    from rl.teacher import action_for_command
    from wbc.config import qp_config
    from wbc.controller import QPController

    config = EnvConfig(
        num_envs=1,
        teacher=True,
        actor_obs="reference",
        rsi=False,
        domain_randomization=DomainRandomization(),
        seed=3,
    )
    env = TrackingEnv(load_motion(motion), config)
    env.reset()
    fresh, cfg, diffs = QPController(qp_config(backend="daqp")), env.cfg, []
    for t in range(steps):
        state, k = env.batch_state.state(0), int(env.frame[0])
        if t % 10 == 5:
            fresh.reset(env.ref, state, start_frame=k)
            command = fresh.act(state, k * env.dt)
            a_fresh = action_for_command(
                command, state.dof_pos, state.dof_vel, cfg.default_dof_pos, cfg.kp, cfg.kd, 0.25
            )
        label = env.teacher_actions()[0]
        if t % 10 == 5:
            diffs.append((label - a_fresh) ** 2)
        *_, done, _ = env.step(label[None])
        if done[0]:
            break
    print(f"{len(diffs)} states; running vs fresh QP label: mean squared difference {np.mean(diffs):.2e}")


def regression(motion: str, steps: int) -> None:
    from rl.ppo import RunningNorm, mlp

    obs, velocity, labels = teacher_states(motion, steps, "reference", 8, seed=7, noise=0.3)
    test = ((np.arange(len(obs)) // 8) // 50) % 5 == 4
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    target = torch.from_numpy(labels.astype(np.float32))
    for name, inputs in (
        ("obs", obs),
        ("obs + pelvis linear velocity", np.concatenate([obs, 2.0 * velocity], 1)),
    ):
        x = torch.from_numpy(inputs.astype(np.float32))
        norm = RunningNorm(x.shape[1])
        norm.update(x[~test])
        net = mlp([x.shape[1], 512, 256, 128, target.shape[1]])
        optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
        train = np.flatnonzero(~test)
        for _ in range(2000):
            idx = torch.from_numpy(rng.choice(train, 512))
            loss = ((net(norm(x[idx])) - target[idx]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        with torch.no_grad():
            fit = ((net(norm(x[~test])) - target[~test]) ** 2).mean().item()
            held_out = ((net(norm(x[test])) - target[test]) ** 2).mean().item()
        print(f"{name:30s} training {fit:.4f}  held-out {held_out:.4f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.clone_probe", description=__doc__.split("\n")[0]
    )
    sub = parser.add_subparsers(dest="probe", required=True)
    p = sub.add_parser("per-joint")
    p.add_argument("run", help="a kungfubot train --teacher qp output folder")
    p.add_argument("motion")
    p.add_argument("--steps", type=int, default=150)
    for name, steps in (("history", 400), ("regression", 1500)):
        p = sub.add_parser(name)
        p.add_argument("motion")
        p.add_argument("--steps", type=int, default=steps)
    args = parser.parse_args(argv)
    if args.probe == "per-joint":
        per_joint(args.run, args.motion, args.steps)
    elif args.probe == "history":
        history(args.motion, args.steps)
    else:
        regression(args.motion, args.steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
