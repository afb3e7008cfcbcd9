"""Learning-curve figures: one run's ``progress.csv`` (episode length, total reward, sigma per
term), and the periodic evaluations of several runs on the same axes (``plot_evaluations``)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def plot_progress(progress_csv: str | Path, out: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(Path(progress_csv).open()))
    steps = np.array([float(r["total_steps"]) for r in rows])
    length = np.array([float(r["episode_length"]) if r["episode_length"] else np.nan for r in rows])
    reward_keys = [k for k in rows[0] if k.startswith("reward/")]
    total = np.array(  # DAgger iterations (a --teacher run) have no rewards
        [sum(float(r[k]) for k in reward_keys) if r[reward_keys[0]] else np.nan for r in rows]
    )
    fig, axes = plt.subplots(1, 3, figsize=(16, 4))
    axes[0].plot(steps, length)
    axes[0].set_title("mean episode length [control steps]")
    axes[1].plot(steps, total)
    axes[1].set_title("mean reward per step (sum of terms)")
    for k in (k for k in rows[0] if k.startswith("sigma/")):
        axes[2].semilogy(steps, [float(r[k]) for r in rows], label=k.removeprefix("sigma/"))
    axes[2].set_title("adaptive sigma per term")
    axes[2].legend(fontsize=7)
    for ax in axes:
        ax.set_xlabel("environment steps")
    fig.suptitle(str(progress_csv))
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def evaluation_points(progress_csv: str | Path) -> dict[str, np.ndarray]:
    """The rows of a run that carry an evaluation: samples, ELR, E_mpbpe, E_g-mpbpe."""
    rows = [r for r in csv.DictReader(Path(progress_csv).open()) if r.get("eval/elr")]
    return {
        "samples": np.array([float(r["total_steps"]) for r in rows]),
        "elr": np.array([float(r["eval/elr"]) for r in rows]),
        "E_mpbpe_mm": np.array([float(r["eval/E_mpbpe_mm"]) for r in rows]),
        "E_g_mpbpe_mm": np.array([float(r["eval/E_g_mpbpe_mm"]) for r in rows]),
        "phase": np.array([r.get("phase", "ppo") for r in rows]),
    }


def plot_evaluations(
    runs: dict[str, str | Path], out: str | Path, references: dict[str, float] | None = None
):
    """ELR and E_mpbpe of each run's periodic evaluations against samples, on shared axes.

    ``runs``: label -> ``progress.csv``. ``references``: label -> an E_mpbpe [mm] drawn as a
    horizontal line (the QP, PBHC's released policy)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    for label, path in runs.items():
        points = evaluation_points(path)
        if not len(points["samples"]):
            continue
        line = axes[0].plot(points["samples"], points["elr"], ".-", label=label, alpha=0.8)[0]
        axes[1].plot(points["samples"], points["E_mpbpe_mm"], ".-", color=line.get_color(), alpha=0.8)
        cloned = points["phase"] == "dagger"
        if cloned.any() and not cloned.all():  # where PPO took over
            for ax in axes:
                ax.axvline(points["samples"][cloned][-1], color=line.get_color(), ls=":", lw=0.8)
    for label, value in (references or {}).items():
        axes[1].axhline(value, ls="--", lw=1, color="grey")
        axes[1].annotate(label, (0, value), fontsize=8, va="bottom", xycoords=("axes fraction", "data"))
    axes[0].set_title("ELR of the deterministic policy (evaluation seed)")
    axes[0].set_ylim(0, 1.05)
    axes[1].set_title("E_mpbpe [mm] (frames before a fall)")
    for ax in axes:
        ax.set_xlabel("environment steps (DAgger labels included)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    """``kungfubot curves RUN[=LABEL] ... --out FIG.png [--reference LABEL=MM ...]``: the
    periodic evaluations (``kungfubot train --eval-every N``) of several runs on shared axes."""
    import argparse

    parser = argparse.ArgumentParser(prog="kungfubot curves", description=main.__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="run folders (or progress.csv files), each optionally =LABEL")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument(
        "--reference", nargs="*", default=[], metavar="LABEL=MM", help="horizontal E_mpbpe lines (mm)"
    )
    args = parser.parse_args(argv)
    runs = {}
    for item in args.runs:
        path, _, label = item.partition("=")
        path = Path(path)
        csv_path = path / "progress.csv" if path.is_dir() else path
        if not csv_path.is_file():
            parser.error(f"no progress.csv at {csv_path}")
        with csv_path.open(errors="replace") as f:
            header = f.readline().strip().split(",")
        if "total_steps" not in header:
            parser.error(f"{csv_path}: not a kungfubot train progress.csv (no total_steps column)")
        runs[label or path.name] = csv_path
    if not any(len(evaluation_points(p)["samples"]) for p in runs.values()):
        parser.error("none of the runs has evaluations (trained without --eval-every): nothing to plot")
    references = {}
    for item in args.reference:
        label, _, value = item.rpartition("=")
        references[label] = float(value)
    out = plot_evaluations(runs, args.out, references)
    for label, path in runs.items():
        points = evaluation_points(path)
        if len(points["samples"]):
            best = int(np.lexsort((points["E_mpbpe_mm"], -points["elr"]))[0])
            print(
                f"{label}: {len(points['samples'])} evaluations, last ELR {points['elr'][-1]:.3f} "
                f"E_mpbpe {points['E_mpbpe_mm'][-1]:.1f} mm; best ELR {points['elr'][best]:.3f} "
                f"E_mpbpe {points['E_mpbpe_mm'][best]:.1f} mm at {points['samples'][best]:.0f} steps"
            )
            ppo = points["phase"] == "ppo"
            finished = ppo & (points["elr"] == 1.0)
            if ppo.any():
                line = f"  PPO stage: {int(finished.sum())} of {int(ppo.sum())} evaluations finished the clip"
                if finished.any():
                    line += f", the best at {points['E_mpbpe_mm'][finished].min():.1f} mm"
                print(line)
        else:
            print(f"{label}: no evaluations (trained without --eval-every)")
    print(f"wrote {out}")
    return 0
