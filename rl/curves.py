"""Learning-curve figure from a ``progress.csv`` (episode length, total reward, sigma per term)."""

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
    total = np.array([sum(float(r[k]) for k in reward_keys) for r in rows])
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
