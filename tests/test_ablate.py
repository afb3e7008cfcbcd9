"""The paper-claim presets (``kungfubot ablate``): the variants, the switches they train
with, the robot-side Eq. 1 filter, and each preset end to end at a tiny budget."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from benchmarks.ablate_presets import PRESETS
from benchmarks.ablate_runs import config_differences, variant_config
from rl import rewards as R

TINY = "--envs 2 --steps-per-env 24 --teacher-samples 96 --eval-every 0 --rerate-top 0 --critic-warmup 1"


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_variants_differ_only_in_what_the_ablation_names(name):
    preset = PRESETS[name]
    budget = ["--minutes", "60"]
    base = variant_config("human_squat", preset.variants[0], 3, budget)
    seen = set()
    for variant in preset.variants[1:]:
        differences = config_differences(base, variant_config("human_squat", variant, 3, budget))
        assert differences, f"{variant.name} trains exactly as {preset.variants[0].name}"
        assert set(differences) <= set(preset.fields), differences
        value = json.dumps([variant_config("human_squat", variant, 3, budget)[f] for f in preset.fields])
        assert value not in seen  # no two variants alike
        seen.add(value)


def test_fixed_sigma_settings_hold_while_adaptive_sigma_follows_the_error():
    errors = {name: 1e-6 for name in R.TRACKING_TERMS}  # far below every sigma
    for name in ("coarse", "medium", "upper", "lower"):
        sigma = R.sigma_setting(name)
        before = dict(sigma.sigma)
        for _ in range(50):
            sigma.update(errors)
        assert sigma.sigma == before and sigma.fixed
    adaptive = R.sigma_setting("adaptive")
    for _ in range(50):
        adaptive.update(errors)
    assert all(adaptive.sigma[n] < s for n, (_, s) in R.TRACKING_TERMS.items())
    lower, upper = R.sigma_setting("lower").sigma, R.sigma_setting("upper").sigma
    assert all(lower[n] <= R.sigma_setting("medium").sigma[n] <= upper[n] for n in R.TRACKING_TERMS)
    assert R.sigma_setting("coarse").sigma == {n: s for n, (_, s) in R.TRACKING_TERMS.items()}


def test_a_switched_off_reward_term_is_zero_and_the_others_unchanged():
    from motion.io import load_motion
    from rl.env import EnvConfig, TrackingEnv

    motion = load_motion("front_kick")
    rewards = []
    for off in ((), ("contact_mask",)):
        env = TrackingEnv(motion, EnvConfig(num_envs=3, reward_off=off, seed=4))
        env.reset()
        actions = np.random.default_rng(0).uniform(-1, 1, (3, 23))
        rewards.append(np.concatenate([env.step(actions)[2] for _ in range(5)]))
    column = R.TERM_NAMES.index("contact_mask")
    assert np.all(rewards[0][:, column] > 0) and np.all(rewards[1][:, column] == 0)
    others = np.arange(len(R.TERM_NAMES)) != column
    np.testing.assert_array_equal(rewards[0][:, others], rewards[1][:, others])
    with pytest.raises(ValueError, match="unknown reward terms"):
        R.term_scale(("contact",))


def _standing(frames: int = 60):
    from motion.io import load_motion

    return load_motion("slow_squat").slice(0, frames)


def test_robot_eq1_is_the_com_to_mean_sole_corner_distance_of_the_feet_down():
    import pinocchio as pin

    from motion.filter import robot_stability_filter
    from robot.model import default_robot
    from robot.support import sole_points, world_corners

    robot = default_robot()
    motion = _standing()
    mask = motion.contact_mask.copy()
    mask[20:30] = [1.0, 0.0]  # only the left foot down: the CoP moves under it
    report = robot_stability_filter(replace(motion, contact_mask=mask))
    corners = sole_points(robot)
    data = robot.model.createData()
    for t in (5, 25):
        q = robot.configuration(motion.root_pos[t], motion.root_quat[t], motion.dof_pos[t])
        com = pin.centerOfMass(robot.model, data, q)
        pos, rot = robot.body_poses(
            motion.root_pos[t], motion.root_quat[t], motion.dof_pos[t], tuple(corners)
        )
        feet = [world_corners(corners[f], pos[i], rot[i]) for i, f in enumerate(corners) if mask[t, i] >= 0.5]
        points = np.concatenate(feet)
        # the standing clip's soles are flat: every corner of a foot down presses fully
        assert np.ptp(points[:, 2]) < 1e-3
        assert report.delta_d[t] == pytest.approx(
            np.linalg.norm(com[:2] - points[:, :2].mean(axis=0)), abs=1e-6
        )
    assert report.delta_d[25] > report.delta_d[5] + 0.05  # the CoM is far from the one foot's centre


def test_robot_eq1_rejects_flight_and_ignores_where_the_clip_puts_its_floor():
    from motion.filter import FilterConfig, robot_stability_filter

    motion = _standing(160)
    base = robot_stability_filter(motion)
    assert base.accepted and base.stable.all()
    sunk = replace(motion, root_pos=motion.root_pos - [0.0, 0.0, 0.06])  # raw clips sink their feet
    assert np.allclose(robot_stability_filter(sunk).delta_d, base.delta_d)
    mask = motion.contact_mask.copy()
    mask[20:125] = 0.0  # 105 frames (2.1 s at 50 fps) with no foot down: no CoP
    flight = robot_stability_filter(replace(motion, contact_mask=mask), FilterConfig(eps_n=60))
    # eps_N 60 frames at 30 fps (2 s) is 100 frames at the clip's 50 fps
    assert not flight.accepted and flight.longest_unstable_run == 105 and "105 consecutive" in flight.reason
    assert "eps_N = 100 frames at 50 fps" in flight.reason
    assert robot_stability_filter(replace(motion, contact_mask=mask), FilterConfig(eps_n=64)).accepted  # 107
    mask[:3] = 0.0
    mask[20:125] = 1.0
    assert "first frame" in robot_stability_filter(replace(motion, contact_mask=mask)).reason


def test_filter_preset_tracks_an_accepted_and_a_rejected_clip(tmp_path):
    from benchmarks.ablate import main

    motion = _standing(120)
    mask = motion.contact_mask.copy()
    mask[:2] = 0.0  # Eq. 1 rejects it: no foot down in its first frame
    rejected = tmp_path / "no_first_contact.npz"
    replace(motion, contact_mask=mask, name="no_first_contact").save(rejected)
    out = tmp_path / "filter"
    assert main(["filter", "--motions", "slow_squat", str(rejected), "--seeds", "1", "--out", str(out)]) == 0
    rows = {r["motion"]: r for r in json.loads((out / "results.json").read_text())["rows"]}
    assert rows["slow_squat"]["accepted"] and not rows["no_first_contact"]["accepted"]
    assert rows["slow_squat"]["best_elr"] == 1.0  # the QP finishes the slow squat
    assert "rejected (first frame unstable" in (out / "table.md").read_text()
    assert (out / "fig6.png").stat().st_size > 10_000


def test_sim2sim_preset_trains_both_variants_and_scores_them_in_both_worlds(tmp_path, capsys):
    from benchmarks.ablate import main

    runs, out = tmp_path / "runs", tmp_path / "out"
    common = ["--motions", "slow_squat", "--runs", str(runs), "--steps", "240", "--train-args", TINY]
    from benchmarks.cli import main as kungfubot

    assert (
        kungfubot(["bench", "--preset=sim2sim", *common, "--out", str(out)]) == 3
    )  # nothing trained: the commands
    printed = capsys.readouterr().out
    assert "2 of 2 runs are missing" in printed and "--no-dr" in printed
    assert main(["sim2sim", *common, "--train", "--jobs", "2", "--seeds", "1", "--out", str(out)]) == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert sorted((r["variant"], r["world"]) for r in rows) == [
        ("dr", "dr+pushes"), ("dr", "nominal"), ("nodr", "dr+pushes"), ("nodr", "nominal"),
    ]  # fmt: skip
    assert all(0.0 < r["elr_mean"] <= 1.0 for r in rows)
    assert (out / "ablation.png").is_file() and "trained without DR" in (out / "table.md").read_text()
    # a run that differs in more than the ablation's field is refused
    other = tmp_path / "other_seed"
    from rl.__main__ import train_main

    argv = ["slow_squat", "--teacher", "qp", "--no-dr", "--steps", "240", *TINY.split(), "--seed", "9"]
    assert train_main([*argv, "--out", str(other)]) == 0
    refused = main(
        ["sim2sim", *common, "--use", f"nodr={other}", "--seeds", "1", "--out", str(tmp_path / "x")]
    )
    assert refused == 4 and "differs from" in (tmp_path / "x" / "table.md").read_text()


def test_a_reward_ablation_never_scores_the_qps_clone(tmp_path):
    """``--best-from-ppo`` (the ablation recipe's) logs the DAgger evaluations but chooses best.pt
    after the hand-over; a run whose policy is the clone is refused by the report."""
    import csv

    from benchmarks.ablate_runs import check_runs, policy_phase
    from rl.__main__ import train_main

    tiny = TINY.replace("--eval-every 0", "--eval-every 1 --eval-seeds 1").split()
    argv = ["slow_squat", "--teacher", "qp", "--no-dr", *tiny, "--seed", "4"]
    chosen_late = tmp_path / "late"
    assert train_main([*argv, "--steps", "240", "--best-from-ppo", "--out", str(chosen_late)]) == 0
    with (chosen_late / "progress.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["phase"] for r in rows if r["eval/elr"]][:2] == ["dagger", "dagger"]  # measured ...
    assert all(r["best"] == "" for r in rows if r["phase"] != "ppo")  # ... never chosen
    assert (chosen_late / "best.pt").is_file() and policy_phase(chosen_late)[1] == "ppo"
    clone = tmp_path / "clone"  # the budget ends inside DAgger: its only policy is the clone
    assert train_main([*argv, "--steps", "96", "--out", str(clone)]) == 0
    assert policy_phase(clone)[1] == "dagger"
    preset = PRESETS["contact-mask"]
    expected = {v.name: variant_config("slow_squat", v, 4, ["--steps", "240"]) for v in preset.variants}
    problems = check_runs(preset, {"with": chosen_late, "without": clone}, expected)
    assert any("saved in the dagger phase" in p and str(clone) in p for p in problems), problems
    assert not any(str(chosen_late / "best.pt") in p and "phase" in p for p in problems)
