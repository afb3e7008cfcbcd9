"""The MuJoCo Warp batch (``sim.warp_batch``) against ``sim.batch.WorldBatch``, on warp's
CPU device. Needs the ``gpu`` extra; skipped without it. The first run on a machine
compiles mujoco_warp's kernels (tens of minutes on 2 cores; cached in ~/.cache/warp).

Tolerances: the warp model is float32, ours float64. A clip's feet rest on the floor to
~1e-9 m, below float32's resolution of the pelvis height (~6e-8 m), so a world started on a
frame of it may touch the floor one substep later on the device than on the host (and a
PD step from there differs by ~0.02 rad): the worlds here start 2 mm lower (``_squat``),
in contact on both. Over 20 control periods of 3
randomised worlds standing on a clip's first frame, qpos agrees to ~1e-6 (asserted 1e-5),
qvel to ~1e-4 rad/s (asserted 2e-3), the foot normal forces to ~0.1 N of ~170 N (asserted 1 N).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from sim import warp_batch
from sim.batch import WorldBatch
from sim.randomization import DomainRandomization
from sim.spec import Push
from sim.world import World, WorldConfig


def test_without_the_extra_the_error_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco_warp", None)  # import fails as if not installed
    with pytest.raises(ImportError, match=r'pip install -e "\.\[gpu\]"'):
        warp_batch.import_warp()


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--backend", "warp", "--residual"], "position control only"),
        (["--backend", "warp", "--workers", "2"], "no --workers"),
        (["--device", "cuda"], "needs --backend warp"),
    ],
)
def test_train_refuses_what_the_warp_backend_cannot_do(flags, message, capsys):
    from rl.__main__ import parse_command_line

    with pytest.raises(SystemExit):
        parse_command_line(["slow_squat", "--steps", "10", *flags])
    assert message in capsys.readouterr().err


mjw = pytest.importorskip("mujoco_warp", reason='the gpu extra is not installed (pip install -e ".[gpu]")')


def _squat():
    """slow_squat 2 mm lower: every frame's soles are in the floor (see the docstring)."""
    import dataclasses

    from motion.io import load_motion

    motion = load_motion("slow_squat")
    return dataclasses.replace(motion, root_pos=motion.root_pos - np.array([0.0, 0.0, 0.002]))


def _place_on_first_frame(world: World) -> None:
    motion = _squat()
    world.reset(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0])


def _standing_worlds(configs: list[WorldConfig]) -> list[World]:
    worlds = [World(world_config=wc) for wc in configs]
    for world in worlds:
        _place_on_first_frame(world)
    return worlds


def _pair(configs: list[WorldConfig]) -> tuple[WorldBatch, warp_batch.WarpWorldBatch]:
    return WorldBatch(_standing_worlds(configs)), warp_batch.WarpWorldBatch(
        _standing_worlds(configs), device="cpu"
    )


def _squat_targets(worlds: list[World], steps: int) -> np.ndarray:
    """(steps, N, J): the squat's joint angles as PD targets, the same for every world."""
    motion = _squat().resample(worlds[0].control_hz)
    frames = np.minimum(np.arange(1, steps + 1), motion.num_frames - 1)
    return np.repeat(motion.dof_pos[frames][:, None], len(worlds), axis=1)


def test_randomised_worlds_step_as_the_cpu_batch_does():
    rng = np.random.default_rng(3)
    dr = DomainRandomization(torque_perturbation=None)  # every other entry of PBHC's table
    configs = [dr.sample(rng, 10.0) for _ in range(3)]
    assert len({wc.control_delay for wc in configs}) > 1 and len({wc.friction_scale for wc in configs}) == 3
    cpu, gpu = _pair(configs)
    for target in _squat_targets(cpu.worlds, 20):
        a, b = cpu.step_position(target), gpu.step_position(target)
    np.testing.assert_allclose(b.time, a.time, atol=1e-5)
    np.testing.assert_allclose(gpu._qpos, cpu._qpos, atol=1e-5)
    np.testing.assert_allclose(gpu._qvel, cpu._qvel, atol=2e-3)
    np.testing.assert_allclose(b.body_pos, a.body_pos, atol=1e-5)
    np.testing.assert_allclose(b.foot_force, a.foot_force, atol=1.0)
    np.testing.assert_allclose(b.torque, a.torque, atol=0.05)
    np.testing.assert_array_equal(b.foot_contact, a.foot_contact)
    weight = np.array([w.mass * 9.81 for w in cpu.worlds])
    assert np.all(np.abs(a.foot_force.sum(axis=1) - weight) < 0.15 * weight)  # standing, not falling


def test_a_world_reset_with_new_physics_is_read_into_its_row():
    cpu, gpu = _pair([WorldConfig(), WorldConfig()])
    slippery = WorldConfig(
        friction_scale=0.3, kp_scale=1.1, link_mass_scale={"pelvis": 1.08}, control_delay=2
    )
    for batch in (cpu, gpu):
        batch.worlds[1].set_physical(slippery)
        _place_on_first_frame(batch.worlds[1])
        batch.read(1)
    friction = gpu.model.geom_friction.numpy()
    assert friction[1, 0, 0] == pytest.approx(0.3 * friction[0, 0, 0], rel=1e-6)
    mass = gpu.model.body_mass.numpy()
    pelvis = gpu.worlds[0].pelvis_id
    assert mass[1, pelvis] == pytest.approx(1.08 * mass[0, pelvis], rel=1e-6)
    for target in _squat_targets(cpu.worlds, 10):
        cpu.step_position(target), gpu.step_position(target)
    np.testing.assert_allclose(gpu._qpos, cpu._qpos, atol=1e-5)


def test_pushes_move_the_pelvis_as_on_the_cpu():
    push = Push(start=0.02, duration=0.1, force=(333.4, 0.0, 0.0))  # 0.1 s at 10 g: ~1 m/s on 33 kg
    cpu, gpu = _pair([WorldConfig(pushes=[push]), WorldConfig()])
    for target in _squat_targets(cpu.worlds, 8):
        a, b = cpu.step_position(target), gpu.step_position(target)
    assert a.root_lin_vel[0, 0] - a.root_lin_vel[1, 0] > 0.3  # the push acted (on the CPU)
    np.testing.assert_allclose(b.root_lin_vel, a.root_lin_vel, atol=2e-3)
    np.testing.assert_allclose(gpu._qpos, cpu._qpos, atol=1e-5)


def test_torque_noise_is_uniform_within_its_bound_and_redrawn_every_period():
    configs = [WorldConfig(torque_perturbation=0.05, seed=s) for s in range(4)]
    gpu = warp_batch.WarpWorldBatch(_standing_worlds(configs), device="cpu")
    bound = 0.05 * gpu.worlds[0].effort_limit
    draws = []
    for target in _squat_targets(gpu.worlds, 12):
        gpu.step_position(target)
        draws.append(gpu.data.qfrc_applied.numpy()[:, gpu.dof_idx] / bound)
    u = np.stack(draws)  # (periods, worlds, joints), U(-1, 1) if right
    assert np.abs(u).max() <= 1.0 + 1e-6
    assert abs(u.mean()) < 0.1  # 1104 draws: the mean's std is 0.017
    assert u.var() == pytest.approx(1.0 / 3.0, abs=0.05)
    assert np.abs(np.diff(u, axis=0)).min() > 0.0  # redrawn every period
    assert np.abs(u[:, 0] - u[:, 1]).min() > 0.0  # and per world


def test_the_randomised_fields_are_every_field_set_physical_changes():
    import dataclasses

    from mujoco_warp._src import types, warp_util

    batched = [
        f.name
        for f in dataclasses.fields(types.Model)
        if warp_util.is_array_spec(f.type) and getattr(f.type, "shape", ())[:1] == ("*",)
    ]
    nominal = World()
    world = World(world_config=DomainRandomization().sample(np.random.default_rng(0), 10.0))
    changed = {
        name
        for name in batched
        if hasattr(world.model, name)
        and not np.array_equal(getattr(world.model, name), getattr(nominal.model, name))
    }
    assert changed <= set(warp_batch.RANDOMISED_FIELDS) - {"actuator_gainprm", "actuator_biasprm"}
    assert {"body_mass", "geom_friction", "body_ipos"} <= changed


def test_the_tracking_env_on_warp_observes_and_rewards_as_on_mujoco():
    from rl.env import EnvConfig, TrackingEnv
    from sim.randomization import DomainRandomization

    def env(backend: str) -> TrackingEnv:
        dr = DomainRandomization(torque_perturbation=None)
        return TrackingEnv(_squat(), EnvConfig(num_envs=3, domain_randomization=dr, backend=backend, seed=5))

    cpu, gpu = env("mujoco"), env("warp")
    assert isinstance(gpu.batch, warp_batch.WarpWorldBatch)
    (obs_a, critic_a), (obs_b, critic_b) = cpu.reset(), gpu.reset()
    np.testing.assert_allclose(obs_b, obs_a, atol=1e-4)
    actions = np.random.default_rng(0).normal(scale=0.3, size=(12, 3, cpu.cfg.num_dof))
    for a in actions:
        obs_a, critic_a, rew_a, done_a, _ = cpu.step(a)
        obs_b, critic_b, rew_b, done_b, _ = gpu.step(a)
        np.testing.assert_array_equal(done_b, done_a)
        np.testing.assert_allclose(obs_b, obs_a, atol=5e-3)
        np.testing.assert_allclose(critic_b, critic_a, atol=5e-3)
        np.testing.assert_allclose(rew_b, rew_a, atol=5e-3, rtol=1e-3)
    assert np.abs(rew_a).sum() > 0


def test_a_tiny_warp_training_runs_end_to_end(tmp_path):
    import csv

    from rl.__main__ import parse_command_line
    from rl.torch_env import TorchTrackingEnv
    from rl.train import Runner

    argv = ["slow_squat", "--backend", "warp", "--device", "cpu", "--envs", "2", "--steps-per-env", "16"]
    config, _ = parse_command_line([*argv, "--eval-every", "2", "--steps", "64"])
    runner = Runner(config, tmp_path)
    assert isinstance(runner.env, TorchTrackingEnv)  # PBHC's PPO beside the worlds, on their device
    try:
        runner.train()
    finally:
        runner.close()
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    assert [int(r["total_steps"]) for r in rows] == [32, 64]
    assert all(np.isfinite(float(r["value_loss"])) for r in rows)
    assert rows[-1]["eval/elr"] != ""  # evaluated in the host MuJoCo, as every run
    assert (tmp_path / "model.pt").exists() and runner.env.physics.physics_seconds > 0


def test_dagger_on_the_host_then_ppo_on_the_warp_device(tmp_path):
    """The QP teacher's DAgger runs with the default backend; a copy of its folder resumed from
    ``handover.pt`` with ``--backend warp`` goes on with PPO on the torch env."""
    import shutil

    import torch

    from rl.__main__ import train_main

    tiny = "--envs 2 --steps-per-env 24 --teacher-samples 96 --eval-every 0 --rerate-top 0 --critic-warmup 1"
    run, branch = tmp_path / "dagger", tmp_path / "ppo_on_warp"
    argv = ["slow_squat", "--teacher", "qp", "--no-dr", *tiny.split(), "--seed", "3"]
    assert train_main([*argv, "--steps", "144", "--out", str(run)]) == 0
    shutil.copytree(run, branch)
    shutil.copy(branch / "handover.pt", branch / "model.pt")
    handover = torch.load(branch / "model.pt", weights_only=True)
    warp = ["--backend", "warp", "--device", "cpu", "--envs", "3"]
    assert train_main([*argv, *warp, "--steps", "240", "--resume", str(branch), "--reseed", "1"]) == 0
    after = torch.load(branch / "model.pt", weights_only=True)
    assert after["total_steps"] > handover["total_steps"] and after["phase"] == "ppo"
    assert any(
        not torch.equal(after["model"][k], handover["model"][k])
        for k in after["model"]
        if k.startswith("actor")
    )
    with pytest.raises(SystemExit):  # a teacher run cannot start on the warp backend
        train_main([*argv, *warp, "--steps", "48", "--out", str(tmp_path / "refused")])
