"""The bench's tables and figure from its rows: per controller x motion means and stds
(``aggregate``), ``metrics.csv``, ``metrics.md`` (the paper's Table 1 layout), ``summary.png``
and the push-recovery table."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from sim.randomization import DomainRandomization

METRICS = ("elr", "E_g_mpbpe_mm", "E_mpbpe_mm", "E_mpjpe_mrad", "E_mpjve", "E_mpbve", "E_mpbae", "E_contact")
HEADERS = {
    "elr": "ELR ↑",
    "E_g_mpbpe_mm": "E_g-mpbpe ↓ (mm)",
    "E_mpbpe_mm": "E_mpbpe ↓ (mm)",
    "E_mpjpe_mrad": "E_mpjpe ↓ (1e-3 rad)",
    "E_mpjve": "E_mpjve ↓ (1e-3 rad/step)",
    "E_mpbve": "E_mpbve ↓ (mm/step)",
    "E_mpbae": "E_mpbae ↓ (mm/step²)",
    "E_contact": "E_contact ↓",
}
TIERS = ("easy", "medium", "hard", "unknown")
PUSH = DomainRandomization(pushes=True)  # PBHC's push settings (sim.randomization)


def push_table(rows: list[dict]) -> list[dict]:
    """Per controller x motion: pushes received, pushes survived, survival rate."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if "pushes" in r:
            groups.setdefault((r["controller"], r["motion"]), []).append(r)
    table = []
    for (controller, motion), runs in groups.items():
        outcomes = [p for r in runs for p in r["pushes"]]
        survived = sum(p["survived"] for p in outcomes)
        table.append(
            {
                "controller": controller,
                "motion": motion,
                "rollouts": len(runs),
                "fell_before_a_push": sum(r["fell"] and not r["pushes"] for r in runs),
                "pushes": len(outcomes),
                "survived": survived,
                "survival": survived / len(outcomes) if outcomes else float("nan"),
                "elr_mean": float(np.mean([r["elr"] for r in runs])),
            }
        )
    return table


def push_markdown(table: list[dict], velocity: float, interval: tuple[float, float]) -> str:
    lines = [
        f"Pushes: {velocity:g} m/s velocity kicks to the pelvis (a {PUSH.push_duration:g} s force, random direction) "
        f"every {interval[0]:g}-{interval[1]:g} s (the first after one interval); survived: still up at the next push "
        "or the clip's end. A rollout that falls before its first push counts no push.",
        "",
        "| motion | controller | rollouts | fell before a push | pushes | survived | survival | ELR |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in sorted(table, key=lambda e: (Path(e["motion"]).stem, e["controller"])):
        controller = e["controller"] if len(e["controller"]) < 48 else "…" + e["controller"][-45:]
        lines.append(
            f"| {Path(e['motion']).stem} | {controller} | {e['rollouts']} | {e['fell_before_a_push']} "
            f"| {e['pushes']} | {e['survived']} "
            f"| {e['survival']:.2f} | {e['elr_mean']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def aggregate(rows: list[dict]) -> list[dict]:
    """One entry per controller x motion: mean and std of every metric, or the error."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["controller"], r["motion"]), []).append(r)
    table = []
    for (controller, motion), runs in groups.items():
        ok = [r for r in runs if "error" not in r]
        entry = {"controller": controller, "motion": motion, "tier": runs[0]["tier"], "seeds": len(runs)}
        if runs[0].get("scored_against"):
            entry["scored_against"] = runs[0]["scored_against"]
        if not ok:
            entry["error"] = runs[0]["error"]
        else:
            entry["fell"] = sum(r["fell"] for r in ok)
            for key in METRICS:
                values = np.array([r["elr"] if key == "elr" else r["metrics"][key] for r in ok], dtype=float)
                entry[f"{key}_mean"] = float(np.mean(values))
                entry[f"{key}_std"] = float(np.std(values))
            errors = [r for r in runs if "error" in r]
            if errors:
                entry["error"] = f"{len(errors)} of {len(runs)} seeds failed: {errors[0]['error']}"
        table.append(entry)
    tier_rank = {t: i for i, t in enumerate(TIERS)}
    table.sort(key=lambda e: (tier_rank.get(e["tier"], 9), Path(e["motion"]).stem, e["controller"]))
    return table


def write_csv(table: list[dict], path: Path) -> None:
    columns = ["tier", "motion", "controller", "seeds", "fell"]
    columns += [f"{k}_{s}" for k in METRICS for s in ("mean", "std")] + ["error"]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for entry in table:
            writer.writerow({c: entry.get(c, "") for c in columns})


def _best(entries: list[dict], key: str) -> float | None:
    values = [e[f"{key}_mean"] for e in entries if f"{key}_mean" in e and np.isfinite(e[f"{key}_mean"])]
    if not values:
        return None
    return max(values) if key == "elr" else min(values)


def markdown_table(table: list[dict], title: str = "") -> str:
    lines = [f"### {title}", ""] if title else []
    lines.append("| tier | motion | controller | " + " | ".join(HEADERS[k] for k in METRICS) + " |")
    lines.append("|---|---|---|" + "---|" * len(METRICS))
    for tier in TIERS:
        entries = [e for e in table if e["tier"] == tier]
        for motion in dict.fromkeys(e["motion"] for e in entries):
            group = [e for e in entries if e["motion"] == motion]
            best = {k: _best(group, k) for k in METRICS}
            for e in group:
                cells = []
                for k in METRICS:
                    if f"{k}_mean" not in e:
                        cells.append("error" if k == "elr" else "")
                        continue
                    text = (
                        f"{e[f'{k}_mean']:.3g} ± {e[f'{k}_std']:.2g}"
                        if k != "elr"
                        else f"{e[f'{k}_mean']:.3f}"
                    )
                    cells.append(f"**{text}**" if len(group) > 1 and e[f"{k}_mean"] == best[k] else text)
                name = Path(motion).stem
                if e.get("scored_against"):
                    name += f" (scored against {Path(e['scored_against']).stem})"
                controller = e["controller"] if len(e["controller"]) < 40 else "…" + e["controller"][-37:]
                lines.append(f"| {tier} | {name} | {controller} | " + " | ".join(cells) + " |")
    errors = [e for e in table if "error" in e]
    if errors:
        lines += ["", "Errors:", ""]
        lines += [f"- `{e['controller']}` on `{Path(e['motion']).stem}`: {e['error']}" for e in errors]
    return "\n".join(lines) + "\n"


def summary_plot(table: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    controllers = list(dict.fromkeys(e["controller"] for e in table))
    motions = list(dict.fromkeys(e["motion"] for e in table))
    fig, axes = plt.subplots(2, 4, figsize=(18, 7.5))
    width = 0.8 / max(len(controllers), 1)
    x = np.arange(len(motions))
    for ax, key in zip(axes.ravel(), METRICS, strict=True):
        for i, controller in enumerate(controllers):
            means, stds = [], []
            for motion in motions:
                e = next((e for e in table if e["controller"] == controller and e["motion"] == motion), {})
                means.append(e.get(f"{key}_mean", np.nan))
                stds.append(e.get(f"{key}_std", 0.0))
            label = controller if len(controller) < 30 else "…" + controller[-27:]
            ax.bar(
                x + (i - (len(controllers) - 1) / 2) * width, means, width, yerr=stds, label=label, capsize=2
            )
        ax.set_title(HEADERS[key])
        ax.set_xticks(x, [Path(m).stem[:14] for m in motions], rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(
        "kungfubot bench: mean ± std over seeds (bodies: 24 metric bodies; only frames before a fall)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
