"""A bad command never reaches MuJoCo: it ends the rollout with a counted, named error."""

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
