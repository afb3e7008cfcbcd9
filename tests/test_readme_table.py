"""The README's headline table, and the earlier students' table of ``docs/teacher.md``,
are what the bench prints (slow: ``pytest -m slow``).

Each row below is tracked on 3 seeds exactly as the bench commands above those tables do,
and its ELR and E_mpbpe must equal the printed figures to their digits. A change that moves
a controller's numbers must regenerate the table, not leave it stale.
"""

from pathlib import Path

import pytest

from benchmarks.track import track
from motion.io import load_motion

README = Path(__file__).resolve().parents[1] / "README.md"
TABLES = (README, README.parent / "docs" / "teacher.md")
RESULTS = Path(__file__).resolve().parents[1] / "results" / "rl"

# (motion, README controller cell prefix, controller spec)
ROWS = [
    ("Horse-stance_pose", "`qp`", "qp"),
    (
        "Horse-stance_pose",
        "**taught by the QP** (`teacher_horse_stance/best.pt`",
        "rl:{results}/teacher_horse_stance/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, randomised world**",
        "rl:{results}/teacher_horse_stance_dr/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, randomised world, root-frame rewards**",
        "rl:{results}/teacher_horse_stance_dr_root/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, root-frame rewards, 60 min**",
        "rl:{results}/teacher_horse_stance_root60/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, root-frame rewards, 60 min, seed 3**",
        "rl:{results}/teacher_horse_stance_root60_seed3/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, root-frame rewards, 60 min, 16 worlds a batch**",
        "rl:{results}/teacher_horse_stance_envs16_seed5/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, the recipe**",
        "rl:{results}/teacher_horse_stance_rootxy_seed5/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, the recipe, seed 6**",
        "rl:{results}/teacher_horse_stance_rootxy_seed6/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, the recipe, seed 7**",
        "rl:{results}/teacher_horse_stance_rootxy_seed7/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, the recipe, the machine to itself**",
        "rl:{results}/teacher_horse_stance_lone_seed5/best.pt",
    ),
    (
        "Horse-stance_pose",
        "**taught by the QP, the recipe, its soup as `best.pt`, seed 10**",
        "rl:{results}/teacher_horse_stance_soup10_seed10/best.pt",
    ),
    ("Hooks_punch", "`qp`", "qp"),
    (
        "Hooks_punch",
        "**taught by the QP, the recipe**",
        "rl:{results}/teacher_hooks_rootxy_seed1/best.pt",
    ),
    (
        "Hooks_punch",
        "**taught by the QP, the recipe with `--alpha-max 0.1`**",
        "rl:{results}/teacher_hooks_alpha01_seed1/best.pt",
    ),
    (
        "Hooks_punch",
        "**taught by the QP, the recipe, the machine to itself**",
        "rl:{results}/teacher_hooks_lone_seed1/best.pt",
    ),
    (
        "Hooks_punch",
        "**taught by the QP, the recipe, its soup as `best.pt`, seed 2**",
        "rl:{results}/teacher_hooks_soup10_seed2/best.pt",
    ),
    ("Hooks_punch", "`teacher`", "teacher"),
    (
        "Hooks_punch",
        "**taught by the QP, mixed-frame rewards**",
        "rl:{results}/teacher_hooks_mixed40/best.pt",
    ),
    (
        "Hooks_punch",
        "**taught by the QP, mixed-frame rewards, 60 min**",
        "rl:{results}/teacher_hooks_mixed60/best.pt",
    ),
    ("human_squat", "`qp`", "qp"),
    ("Charleston_dance", "`qp`", "qp"),
    (
        "human_squat",
        "**taught by the QP** (`teacher_human_squat/best.pt`",
        "rl:{results}/teacher_human_squat/best.pt",
    ),
    (
        "human_squat",
        "**taught by the QP, randomised world** (`teacher_human_squat_dr/best.pt`",
        "rl:{results}/teacher_human_squat_dr/best.pt",
    ),
    (
        "human_squat",
        "**taught by the QP, the recipe**",
        "rl:{results}/teacher_human_squat_recipe_seed1/best.pt",
    ),
    (
        "Charleston_dance",
        "**taught by the QP, the recipe**",
        "rl:{results}/teacher_charleston_recipe_seed1/best.pt",
    ),
]


def readme_row(motion: str, controller: str) -> tuple[float, float]:
    """ELR and E_mpbpe of the row in the README's table (or, for an earlier student, in
    ``docs/teacher.md``'s)."""
    for line in (line for table in TABLES for line in table.read_text().splitlines()):
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 7 and cells[0] == motion and cells[1].startswith(controller):
            elr = float(cells[3].strip("*"))
            mpbpe = float(cells[5].strip("*").split("±")[0])
            return elr, mpbpe
    raise AssertionError(f"neither table has a row {motion} / {controller}")


def _digits(value: float, text: float) -> bool:
    """``value`` printed with the tables' precision (3 significant digits) gives ``text``."""
    return float(f"{value:.3g}") == pytest.approx(text, abs=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("motion", "controller", "spec"),
    ROWS,
    ids=[f"{m}-{s.split('/')[-2] if '/' in s else s}" for m, _, s in ROWS],
)
def test_readme_headline_rows_are_what_the_bench_prints(shared_data, motion, controller, spec):
    source = motion if motion == "human_squat" else shared_data / "pbhc_motions" / f"{motion}.pkl"
    result = track(load_motion(source), spec.format(results=RESULTS), seeds=3, init_dof_noise=0.02)["mean"]
    elr, mpbpe = readme_row(motion, controller)
    assert _digits(result["elr"], elr) and _digits(result["E_mpbpe_mm"], mpbpe), (
        result["elr"],
        result["E_mpbpe_mm"],
    )
