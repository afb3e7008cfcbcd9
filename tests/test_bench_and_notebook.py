"""kungfubot bench --quick (all four outputs, error rows), the analysis notebook, render."""

import csv
import json
import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from benchmarks.bench import main as bench_main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def quick_bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    assert bench_main(["--quick", "--out", str(out)]) == 0
    return out


def test_quick_bench_writes_all_outputs(quick_bench):
    for name in ("results.json", "metrics.csv", "metrics.md", "summary.png"):
        assert (quick_bench / name).stat().st_size > 0, name
    rows = list(csv.DictReader((quick_bench / "metrics.csv").open()))
    by_controller = {r["controller"]: r for r in rows}
    assert set(by_controller) == {"pd", "qp"}
    assert float(by_controller["qp"]["elr_mean"]) == 1.0
    assert float(by_controller["qp"]["E_mpbpe_mm_mean"]) < float(by_controller["pd"]["E_mpbpe_mm_mean"])
    md = (quick_bench / "metrics.md").read_text()
    assert "| easy | slow_squat | qp | **1.000**" in md  # best ELR in bold


def test_bad_inputs_become_error_rows(tmp_path):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a zip file")
    out = tmp_path / "bench"
    args = [
        "--quick",
        "--motions",
        "slow_squat",
        str(bad),
        "--controllers",
        "pd",
        "magic",
        "onnx:missing.onnx",
    ]
    assert bench_main([*args, "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())["rollouts"]
    assert len(results) == 6  # 3 controllers x 2 motions, nothing dropped
    ok = [r for r in results if "error" not in r]
    assert [(r["controller"], Path(r["motion"]).name) for r in ok] == [("pd", "slow_squat")]
    errors = {(r["controller"], Path(r["motion"]).name): r["error"] for r in results if "error" in r}
    assert "unknown controller" in errors[("magic", "slow_squat")]
    assert "missing.onnx" in errors[("onnx:missing.onnx", "slow_squat")]
    assert "broken.npz" in errors[("pd", "broken.npz")]
    md = (out / "metrics.md").read_text()
    assert "Errors:" in md and "magic" in md and "broken" in md


def test_analysis_notebook_runs_top_to_bottom(quick_bench, tmp_path, monkeypatch):
    figures = tmp_path / "figures"
    monkeypatch.setenv("KUNGFUBOT_BENCH", str(quick_bench))
    monkeypatch.setenv("KUNGFUBOT_FIGURES", str(figures))
    notebook = nbformat.read(ROOT / "notebooks" / "analysis.ipynb", as_version=4)
    NotebookClient(
        notebook,
        timeout=300,
        kernel_name="python3",
        resources={"metadata": {"path": str(ROOT / "notebooks")}},
    ).execute()
    for name in ("bars_per_metric.png", "tracking_curve.png", "elr_distribution.png"):
        assert (figures / name).stat().st_size > 0, name


def test_render_writes_a_playable_mp4(tmp_path):
    from benchmarks.render import NO_GL_EXIT
    from benchmarks.render import main as render_main

    os.environ.setdefault("MUJOCO_GL", "egl")
    out = tmp_path / "squat.mp4"
    rc = render_main(
        [
            "slow_squat",
            "--controller",
            "qp",
            "--out",
            str(out),
            "--seconds",
            "0.6",
            "--width",
            "160",
            "--height",
            "120",
        ]
    )
    if rc == NO_GL_EXIT:
        pytest.skip("no OpenGL context on this machine")
    assert rc == 0
    import imageio.v2 as imageio

    reader = imageio.get_reader(out)
    frames = reader.count_frames()
    assert frames >= 10
    assert reader.get_data(frames - 1).shape == (120, 160, 3)


def test_score_frames_scores_a_prefix_of_the_whole_clip_rollout():
    """PD replay of slow_squat falls within the clip, but not in its first 10 frames: scored
    on those frames alone it has ELR 1.0 and metrics over exactly 10 frames."""
    from benchmarks.bench import Job, run_job

    full = run_job(Job("pd", "slow_squat", 0, 0.02, False, False))
    prefix = run_job(Job("pd", "slow_squat", 0, 0.02, False, False, score_frames=10))
    assert full["elr"] < 0.5 and full["fell"]
    assert prefix["elr"] == 1.0 and not prefix["fell"]
    assert prefix["frames"] == prefix["reference_frames"] == 10
    assert prefix["metrics"]["E_mpbpe_mm"] < full["metrics"]["E_mpbpe_mm"]


def test_track_scores_against_another_reference():
    """``score_against``: the rollout tracks one motion and is scored against another of
    the same duration (the original of an optimised clip). Against itself the numbers are
    the plain ones; against a copy lifted 5 cm, the global body error is 5 cm give or take
    the plain error (triangle inequality) and the root-relative one does not move."""
    from dataclasses import replace

    import numpy as np

    from benchmarks.track import track
    from motion.io import load_motion

    motion = load_motion("slow_squat").slice(0, 40)
    plain = track(motion, "pd", seeds=1)["mean"]
    itself = track(motion, "pd", seeds=1, score_against=motion)["mean"]
    lifted = replace(motion, root_pos=motion.root_pos + np.array([0.0, 0.0, 0.05]))
    against = track(motion, "pd", seeds=1, score_against=lifted)
    assert itself == plain
    assert abs(against["mean"]["E_g_mpbpe_mm"] - 50.0) <= plain["E_g_mpbpe_mm"] + 1e-6
    assert against["mean"]["E_g_mpbpe_mm"] > plain["E_g_mpbpe_mm"] + 20.0
    assert against["mean"]["E_mpbpe_mm"] == pytest.approx(plain["E_mpbpe_mm"], abs=1e-6)
    assert against["scored_against"] == lifted.name


def test_bench_scores_against_another_reference_and_says_so(tmp_path):
    """The bench's ``--score-against``: the same rollout as ``track``'s, the table names the
    motion scored against, and one that does not last as long is an error row."""
    from dataclasses import replace

    import numpy as np

    from benchmarks.bench import run_bench
    from benchmarks.report import markdown_table
    from benchmarks.track import track
    from motion.io import load_motion, save_motion

    motion = load_motion("slow_squat").slice(0, 40)
    tracked, lifted, short = tmp_path / "tracked.npz", tmp_path / "lifted.npz", tmp_path / "short.npz"
    save_motion(motion, tracked)
    save_motion(replace(motion, root_pos=motion.root_pos + np.array([0.0, 0.0, 0.05])), lifted)
    save_motion(motion.slice(0, 20), short)
    table = run_bench(
        ["pd"], [str(tracked)], 1, tmp_path / "bench", score_against=[str(lifted)], progress=False
    )
    expected = track(motion, "pd", seeds=1, init_dof_noise=0.02, score_against=load_motion(lifted))["mean"]
    assert table[0]["E_g_mpbpe_mm_mean"] == pytest.approx(expected["E_g_mpbpe_mm"], rel=1e-9)
    assert table[0]["E_g_mpbpe_mm_mean"] > 30.0  # it is the lifted copy the robot was compared with
    assert "tracked (scored against lifted)" in markdown_table(table)
    bad = run_bench(["pd"], [str(tracked)], 1, tmp_path / "bad", score_against=[str(short)], progress=False)
    assert "lasts" in bad[0]["error"]
