"""A bad command never reaches MuJoCo: it ends the rollout with a counted, named error."""

import json
from dataclasses import replace

import numpy as np
import pytest

from motion.io import load_motion
from sim.command import Command, CommandError
from sim.rollout import rollout
from sim.world import World


class _BreaksAt:
    """A PD hold of the first frame that returns ``bad`` from control step ``step`` on."""

    name = "breaks"

    def __init__(self, step: int, bad: str):
        self.step, self.bad, self.calls = step, bad, 0

    def reset(self, motion, state):
        cfg = World().config
        self.hold = Command.position(motion.dof_pos[0], cfg.kp, cfg.kd)

    def act(self, state, t):
        self.calls += 1
        command = replace(self.hold, q=self.hold.q.copy(), kp=self.hold.kp.copy())
        if self.calls > self.step:
            if self.bad == "nan":
                command.q[3] = np.nan
            elif self.bad == "gain":
                command.kp[0] = -1.0
            else:
                command.q = command.q[:5]
        return command


@pytest.mark.parametrize(
    ("bad", "words"), [("nan", "non-finite"), ("gain", "negative gain"), ("shape", "shape")]
)
def test_a_bad_command_ends_the_rollout_before_the_simulator_steps(bad, words):
    motion = load_motion("slow_squat").slice(0, 40)
    world = World()
    traj = rollout(_BreaksAt(10, bad), motion, world=world)
    assert traj.error.startswith("control step 10 ") and words in traj.error
    assert traj.stats["bad_commands"] == 1 and not traj.fell
    assert traj.achieved.num_frames == 11  # frame 0 and the 10 good steps
    assert world.data.time == pytest.approx(10 * world.control_dt)  # MuJoCo never stepped the bad one
    assert np.isfinite(world.data.qpos).all()
    good = rollout(_BreaksAt(10**9, bad), motion)
    assert good.error == "" and good.stats["bad_commands"] == 0 and good.elr == 1.0


def test_a_bad_command_is_an_error_row_of_the_bench(monkeypatch):
    import benchmarks.controllers as controllers
    from benchmarks.bench import Job, run_job

    monkeypatch.setattr(controllers, "make_controller", lambda spec: _BreaksAt(5, "nan"))
    row = run_job(
        Job(controller="breaks", motion="slow_squat", seed=0, init_noise=0.0, dr=False, pushes=False)
    )
    assert row["error"].startswith("CommandError: control step 5 ") and row["stats"]["bad_commands"] == 1
    assert row["frames"] == 6


def test_a_policy_with_a_non_finite_observation_refuses_to_act():
    """A learned policy handed a state with a NaN joint velocity raises CommandError naming
    the observation, instead of sending the network's NaN on as a position target."""
    from pathlib import Path

    from rl.policy import PolicyController

    checkpoint = Path(__file__).resolve().parents[1] / "results" / "rl" / "teacher_human_squat" / "best.pt"
    policy = PolicyController(checkpoint)
    motion = load_motion("human_squat").resample(50)
    world = World()
    state = world.reset(motion.root_pos[0], motion.root_quat[0], motion.dof_pos[0])
    policy.reset(motion, state)
    assert np.isfinite(policy.act(state, 0.0).q).all()
    state.dof_vel[2] = np.nan
    with pytest.raises(CommandError, match="observation is non-finite"):
        policy.act(state, 0.02)


def test_a_binary_file_named_csv_is_one_clear_error(tmp_path):
    from motion.format import MotionValidationError
    from motion.io import load_motion as load

    path = tmp_path / "motion.csv"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(MotionValidationError, match=r"motion\.csv: not a text CSV file \(byte 128"):
        load(path)


def test_a_killed_training_resumes_from_its_last_checkpoint(tmp_path):
    """``kungfubot train`` killed with SIGKILL mid-run: the checkpoint on disk is whole (it
    is written to a temporary file and renamed), at most one checkpoint interval (20
    iterations) is lost, and ``--resume`` continues the counters, the optimiser, sigma, the
    curricula and the random streams, with progress.csv's rows continuing without a gap or
    a repeat."""
    import csv
    import os
    import signal
    import subprocess
    import sys
    import time

    import torch

    out = tmp_path / "run"
    command = [
        sys.executable,
        "-m",
        "rl",
        "train",
        "slow_squat",
        "--envs",
        "2",
        "--steps-per-env",
        "8",
        "--out",
        str(out),
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(
        [*command, "--steps", "10000000"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    log = out / "progress.csv"
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            rows = log.read_text().count("\n") - 1 if log.exists() else 0
            if rows >= 45 and (out / "model.pt").exists():
                break
            time.sleep(0.2)
        else:
            pytest.fail("the training wrote no checkpoint in 4 minutes")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    written = [int(r["iteration"]) for r in csv.DictReader(log.open())]
    ckpt = torch.load(out / "model.pt", weights_only=True)  # whole, never a partial file
    assert written[-1] - ckpt["iteration"] <= 20
    assert ckpt["rng"]["train"]["bit_generator"] == "PCG64"
    steps = int(ckpt["total_steps"])
    resumed = subprocess.run(
        [*command, "--resume", str(out), "--steps", str(steps + 32)],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"iteration {ckpt['iteration']}, {steps} steps" in resumed.stdout
    after = torch.load(out / "model.pt", weights_only=True)
    assert after["iteration"] == ckpt["iteration"] + 2 and after["total_steps"] == steps + 32
    assert not torch.equal(after["rng"]["torch"], ckpt["rng"]["torch"])  # the streams went on ...
    from rl.train import Runner, TrainConfig

    runner = Runner(
        TrainConfig(motion="slow_squat", num_envs=2, steps_per_env=8, max_steps=1), tmp_path / "probe"
    )
    runner.load(out / "model.pt")  # ... from where the checkpoint left them
    assert torch.equal(torch.get_rng_state(), after["rng"]["torch"])
    assert runner.env.rng.bit_generator.state == after["rng"]["env"]
    iterations = [int(r["iteration"]) for r in csv.DictReader(log.open())]
    assert iterations == list(range(1, after["iteration"] + 1))


class _DiesAtOnce:
    """A controller whose process dies at its first step (as a segfault or an OOM kill would)."""

    name = "dies"

    def reset(self, motion, state):
        pass

    def act(self, state, t):
        import os

        os._exit(13)


def test_a_bench_worker_that_dies_is_an_error_row_and_the_others_complete(tmp_path, monkeypatch):
    """With two worker processes, a controller that kills its process breaks the pool; its
    row says the worker died, the rows of the healthy controller complete, and
    results.json is whole."""
    import json
    import multiprocessing

    import benchmarks.controllers as controllers
    from benchmarks.bench import run_bench

    if multiprocessing.get_start_method() != "fork":
        pytest.skip("the monkeypatched controller reaches the workers only through fork")
    real = controllers.make_controller
    monkeypatch.setattr(
        controllers, "make_controller", lambda spec: _DiesAtOnce() if spec == "dies" else real(spec)
    )
    run_bench(["pd", "dies"], ["slow_squat"], seeds=2, out=tmp_path, workers=2, progress=False)
    rows = json.loads((tmp_path / "results.json").read_text())["rollouts"]
    assert [(r["controller"], r["seed"]) for r in rows] == [("pd", 0), ("pd", 1), ("dies", 0), ("dies", 1)]
    died = [r for r in rows if r["controller"] == "dies"]
    assert all(r["error"].startswith("WorkerDied") for r in died)
    healthy = [r for r in rows if r["controller"] == "pd"]
    assert all("error" not in r and r["frames"] > 1 for r in healthy)
    assert not (tmp_path / "results.json.partial").exists()


def test_push_recovery_table_counts_pushes_and_separates_a_kick_from_a_blow(tmp_path):
    """``bench --pushes``: with pushes every 1-1.5 s on slow_squat, a 0.05 m/s kick is
    recovered by the QP every time, a 3 m/s blow (the robot's 33 kg thrown at a walking
    pace: its capture point leaves the feet) is not; every push before the end is counted."""
    from benchmarks.bench import push_outcomes, run_bench
    from sim.spec import Push

    tables = {}
    for velocity in (0.05, 3.0):
        out = tmp_path / f"v{velocity}"
        run_bench(
            ["qp"], ["slow_squat"], 1, out, pushes=True, progress=False,
            push_velocity=velocity, push_interval=(1.0, 1.5),
        )  # fmt: skip
        rows = json.loads((out / "results.json").read_text())["rollouts"]
        tables[velocity] = rows[0]
        assert (out / "push_recovery.md").is_file()
    gentle, hard = tables[0.05], tables[3.0]
    assert len(gentle["pushes"]) >= 3 and all(p["survived"] for p in gentle["pushes"])
    assert gentle["elr"] == 1.0
    assert hard["fell"] and not all(p["survived"] for p in hard["pushes"])
    # the rule itself: a fall counts against the last push before it
    pushes = [
        Push(1.0, 0.1, (1.0, 0.0, 0.0)),
        Push(2.5, 0.1, (1.0, 0.0, 0.0)),
        Push(9.0, 0.1, (1.0, 0.0, 0.0)),
    ]
    assert [p["survived"] for p in push_outcomes(pushes, fell=True, end_s=3.5)] == [True, False]
    assert [p["survived"] for p in push_outcomes(pushes, fell=True, end_s=2.0)] == [False]
    assert push_outcomes(pushes, fell=True, end_s=0.5) == []  # fell before any push
    assert [p["survived"] for p in push_outcomes(pushes, fell=False, end_s=9.5)] == [True, True, True]


def test_a_resumed_training_keeps_its_best_evaluation():
    """Resuming reads the best evaluation back from ``progress.csv``: best.pt is replaced
    only by a better one (ELR first, then the lower E_mpbpe), not by the first after the
    resume."""
    from rl.evaluation import best_evaluation

    lines = [
        "iteration,phase,eval/elr,eval/E_mpbpe_mm\n",
        "10,dagger,0.5,40.0\n",
        "11,dagger,,\n",
        "20,ppo,1.0,31.0\n",
        "30,ppo,1.0,29.5\n",
        "40,ppo,0.9,20.0\n",
    ]
    assert best_evaluation(lines) == (1.0, 1.0, -29.5)
    assert best_evaluation(lines[:3]) == (0.5, 0.5, -40.0)
    assert best_evaluation(lines[:1]) is None
    # with randomised-world evaluations, the one that holds there too wins; an average's
    # (eval_ema/) evaluations compete with the actor's
    lines = [
        "iteration,phase,eval/elr,eval/E_mpbpe_mm,eval/elr_dr,eval_ema/elr,eval_ema/E_mpbpe_mm,eval_ema/elr_dr\n",
        "10,ppo,1.0,20.0,0.6,,,\n",
        "20,ppo,1.0,30.0,1.0,,,\n",
        "30,ppo,1.0,31.0,0.5,1.0,25.0,1.0\n",
    ]
    assert best_evaluation(lines) == (1.0, 1.0, -25.0)
    assert best_evaluation(lines[:3]) == (1.0, 1.0, -30.0)
    # a nominal evaluation that fell never went to the randomised worlds: it counts as
    # holding nothing there, below one that was measured there at 0.4
    lines = [
        "iteration,phase,eval/elr,eval/E_mpbpe_mm,eval/elr_dr\n",
        "10,ppo,0.9,20.0,\n",
        "20,ppo,1.0,30.0,0.4\n",
    ]
    assert best_evaluation(lines) == (0.4, 1.0, -30.0)
