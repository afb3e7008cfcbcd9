"""The commands users run: kungfubot motion import / info, track --json, perf."""

import json
import subprocess
import sys

import numpy as np
import pytest

from benchmarks.cli import main
from motion.format import RobotMotion


def test_motion_import_and_info(shared_data, tmp_path, capsys):
    out = tmp_path / "horse.npz"
    assert (
        main(
            [
                "motion",
                "import",
                str(shared_data / "pbhc_motions" / "Horse-stance_pose.pkl"),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    motion = RobotMotion.load(out)
    assert motion.num_frames == 210 and motion.fps == 30.0
    assert main(["motion", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "210 frames @ 30 fps" in text and "valid: yes" in text
    prefix = tmp_path / "prefix.npz"
    assert (
        main(["motion", "import", str(out), "--fps", "50", "--frames", "10:140", "--out", str(prefix)]) == 0
    )
    cut, full = RobotMotion.load(prefix), motion.resample(50.0)
    assert cut.num_frames == 130 and cut.fps == 50.0
    np.testing.assert_allclose(cut.dof_pos, full.dof_pos[10:140])
    # half speed: twice as long at the same rate, every other frame the original's, and
    # joint speeds halved
    slow = tmp_path / "slow.npz"
    assert main(["motion", "import", str(out), "--speed", "0.5", "--out", str(slow)]) == 0
    half = RobotMotion.load(slow)
    assert half.fps == 30.0 and half.num_frames == 2 * motion.num_frames - 1
    np.testing.assert_allclose(half.dof_pos[::2], motion.dof_pos, atol=1e-9)
    assert np.abs(half.dof_vel).mean() == pytest.approx(0.5 * np.abs(motion.dof_vel).mean(), rel=0.05)
    assert main(["motion", "import", str(out), "--speed", "0", "--out", str(slow)]) == 1
    assert "--speed must be positive" in capsys.readouterr().err


def test_motion_info_reports_invalid_file(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    assert main(["motion", "info", str(bad)]) == 1
    assert "bad.npz" in capsys.readouterr().err


def test_track_builtin_writes_the_json_contract(tmp_path):
    out = tmp_path / "r.json"
    assert (
        main(["track", "slow_squat", "--controller", "pd", "--seeds", "2", "--json", str(out), "--quiet"])
        == 0
    )
    result = json.loads(out.read_text())
    assert result["motion"] == "slow_squat" and result["controller"] == "pd"
    assert len(result["rollouts"]) == 2
    keys = {"E_g_mpbpe_mm", "E_mpbpe_mm", "E_mpjpe_mrad", "E_mpjve", "E_mpbve", "E_mpbae", "E_contact"}
    for r in result["rollouts"]:
        assert {"seed", "fell", "elr", "metrics"} <= set(r)
        assert set(r["metrics"]) == keys
    assert keys <= set(result["mean"]) and keys <= set(result["std"])


def test_unknown_controller_is_a_clear_error():
    from benchmarks.controllers import ControllerSpecError, make_controller

    with pytest.raises(ControllerSpecError, match="known: onnx, pd, qp, residual, rl"):
        make_controller("magic")
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        make_controller("onnx:missing.onnx")


def test_qp_spec_takes_a_backend_and_config_overrides():
    from benchmarks.controllers import ControllerSpecError, make_controller

    qp = make_controller("qp:daqp,anchor_time=0.1,com_mpc=0")
    c = qp.config
    assert (c.solver.backend, c.balance.anchor_time) == ("daqp", 0.1) and c.plan.com_mpc is False
    assert make_controller("qp:com_mpc=on").config.plan.com_mpc is True
    with pytest.raises(ControllerSpecError, match="'com_mpc' is a bool"):
        make_controller("qp:com_mpc=ture")
    assert make_controller("qp:mpc_com_weight=300").config.solver.backend == "proxqp"
    with pytest.raises(ControllerSpecError, match="unknown QPConfig field 'no_such_field'"):
        make_controller("qp:no_such_field=1")
    with pytest.raises(ControllerSpecError, match="one backend"):
        make_controller("qp:daqp,osqp")


def test_console_script_runs_perf():
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks", "perf", "--steps", "50", "--repeats", "1"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "ratio (ours / bare)" in done.stdout


def test_help_lists_every_command_and_each_listed_command_exists():
    import re

    from benchmarks.cli import USAGE, main
    from motion.__main__ import build_parser

    motion_commands = build_parser()._subparsers._group_actions[0].choices
    listed = set(re.findall(r"^  (motion [\w-]+|rl [\w-]+|[\w-]+)", USAGE, flags=re.M))
    assert {f"motion {name}" for name in motion_commands} | {"motion refine"} <= listed
    assert {
        "track",
        "train",
        "curves",
        "bench",
        "render",
        "perf",
        "rl export",
        "rl export-onnx",
        "rl soup",
    } <= listed
    for command in sorted(listed):
        with pytest.raises(SystemExit) as done:  # argparse's --help exits 0
            main([*command.split(), "--help"])
        assert done.value.code == 0, command


def test_qp_probe_swing_table_marks_the_swings_the_schedule_skips(shared_data):
    """``qp_probe --swings`` lists every single-support swing of the reference and marks the
    ones the QP's schedule keeps down: Horse-stance_pose's second step (its ZMP ~0.65 m
    outside the standing foot) is skipped, its first (~0.19 m) is taken."""
    from benchmarks.qp_probe import _swing_table
    from motion.io import load_motion
    from wbc.config import qp_config

    table = _swing_table(load_motion(shared_data / "pbhc_motions" / "Horse-stance_pose.pkl"), qp_config())
    header, _, *rows = table.splitlines()
    assert header.endswith("2 single-support swings, 1 skipped")
    assert [row.split()[-1] == "yes" for row in rows] == [False, True]
    never = _swing_table(
        load_motion(shared_data / "pbhc_motions" / "Horse-stance_pose.pkl"),
        qp_config(skip_swing_zmp=0.0, skip_swing_share=0.0),
    )
    assert never.splitlines()[0].endswith("2 single-support swings, 0 skipped")


def test_a_users_bad_input_is_one_line_naming_the_file_not_a_traceback(tmp_path, capsys):
    """What a user's input causes -- a missing motion, an unreadable checkpoint, a file that is
    not a training log -- ends the command with exit status 2 and one line naming the file; a
    programming error still raises."""
    from benchmarks.cli import main

    missing = tmp_path / "missing.pkl"
    assert main(["train", str(missing), "--minutes", "1", "--out", str(tmp_path / "run")]) == 2
    error = capsys.readouterr().err
    assert error.startswith("kungfubot train: error:") and "missing.pkl: no such motion file" in error
    assert "Traceback" not in error and not (tmp_path / "run").exists()
    notes = tmp_path / "notes.pt"
    notes.write_text("not a checkpoint")
    assert (
        main(["render", "human_squat", "--controller", f"rl:{notes}", "--out", str(tmp_path / "r.mp4")]) == 2
    )
    assert "notes.pt: not a readable checkpoint" in capsys.readouterr().err
    with pytest.raises(SystemExit) as done:
        main(["curves", str(notes), "--out", str(tmp_path / "c.png")])
    assert done.value.code == 2 and "not a kungfubot train progress.csv" in capsys.readouterr().err
    with pytest.raises(SystemExit) as done:
        main(["rl", "soup", str(notes), str(notes), "--out", str(tmp_path / "s.pt")])
    assert done.value.code == 2 and "notes.pt" in capsys.readouterr().err
    from benchmarks.cli import _is_user_error
    from rl.policy import CheckpointError

    assert _is_user_error(CheckpointError("x")) and not _is_user_error(RuntimeError("a bug"))
    for bad, says in (
        (["--envs", "0"], "--envs 0: at least 1"),
        (["--minutes", "-1"], "--minutes -1.0: must be positive"),
    ):
        with pytest.raises(SystemExit) as done:
            main(["train", "human_squat", "--minutes", "1", *bad, "--out", str(tmp_path / "run")])
        assert done.value.code == 2 and says in capsys.readouterr().err
    for command in (["bench", "--motions", "slow_squat"], ["track", "slow_squat"]):
        with pytest.raises(SystemExit) as done:  # not an empty table of NaNs
            main([*command, "--seeds", "0"])
        assert done.value.code == 2 and "--seeds 0: at least 1" in capsys.readouterr().err
