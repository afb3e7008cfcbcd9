"""``kungfubot ablate NAME`` (also ``kungfubot bench --preset NAME``): the paper's claims as
one command each.

* ``sigma`` (Table 12): adaptive sigma against four fixed settings (``--sigma``);
* ``contact-mask`` (Table 13): with and without the contact-mask reward (``--reward-off``);
* ``sim2sim`` (Table 2's question, in simulation): trained with and without domain
  randomisation, each scored in the nominal world and under DR plus pushes;
* ``filter`` (Fig. 6): every motion through the Eq. 1 filter, then tracked
  (``benchmarks.ablate_filter``).

A trained preset trains one policy per variant and motion with the same recipe, seed and
budget; the variants differ only in the flags the ablation names, and the report checks
that in the configs the runs recorded. Runs live in ``--runs DIR`` (``MOTION_VARIANT_seedS``);
``--use VARIANT=RUN`` takes an existing run instead. What is missing is printed as its
training command, or trained with ``--train``. Outputs in ``--out``: ``table.md``,
``results.json``, ``ablation.png`` and each bench's own folder.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.ablate_presets import PRESETS, RECIPE, Preset
from benchmarks.ablate_runs import (
    check_runs,
    policy_file,
    recorded_config,
    run_folder,
    train_command,
    variant_config,
)


def evaluate(
    preset: Preset, motion: str, runs: dict[str, Path], seeds: int, workers: int, out: Path
) -> list[dict]:
    """The bench of every variant's policy on ``motion``, in each of the preset's worlds."""
    from benchmarks.bench import run_bench

    rows = []
    controllers = {f"rl:{policy_file(run)}": name for name, run in runs.items()}
    for world in preset.worlds:
        perturbed = world == "dr+pushes"
        folder = out / f"{Path(motion).stem}_{world.replace('+', '_')}"
        table = run_bench(
            list(controllers), [motion], seeds, folder, workers=workers, dr=perturbed, pushes=perturbed,
            command=f"kungfubot ablate {preset.name} (bench of {motion}, {world})", progress=False,
        )  # fmt: skip
        for entry in table:
            rows.append(
                {"motion": motion, "variant": controllers[entry["controller"]], "world": world, **entry}
            )
    return rows


def markdown(preset: Preset, rows: list[dict], seeds: int, command: str, notes: list[str]) -> str:
    from benchmarks.report import HEADERS

    labels = {v.name: v.label for v in preset.variants}
    head = [
        "motion",
        "variant",
        *(["world"] if len(preset.worlds) > 1 else []),
        *(HEADERS[m] for m in preset.metrics),
    ]
    lines = [f"# {preset.title}", "", f"Produced by `{command}`; {seeds} seeds per cell, mean +- std.", ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [Path(r["motion"]).stem, r["variant"]]
        cells += [r["world"]] if len(preset.worlds) > 1 else []
        for m in preset.metrics:
            cells.append(
                r.get("error", "error")
                if f"{m}_mean" not in r
                else f"{r[f'{m}_mean']:.3f} ± {r[f'{m}_std']:.3f}"
                if m in ("elr", "E_contact")
                else f"{r[f'{m}_mean']:.1f} ± {r[f'{m}_std']:.1f}"
            )
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Variants (each `kungfubot train` with the recipe "
        + f"`{shlex.join(RECIPE)}`, the same budget and seed, and):",
        "",
    ]
    lines += [
        f"- **{v.name}**: {labels[v.name]} (`{shlex.join(v.flags) or 'no flag'}`)" for v in preset.variants
    ]
    lines += ["", f"The paper: {preset.paper}.", ""]
    lines += [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def plot(preset: Preset, rows: list[dict], path: Path) -> None:
    """One panel per metric: the variants' bars side by side per motion (and world)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from benchmarks.report import HEADERS

    groups = list(dict.fromkeys((Path(r["motion"]).stem, r["world"]) for r in rows))
    names = [v.name for v in preset.variants]
    fig, axes = plt.subplots(1, len(preset.metrics), figsize=(3.6 * len(preset.metrics), 3.4), squeeze=False)
    width = 0.8 / len(names)
    for ax, metric in zip(axes[0], preset.metrics, strict=True):
        for i, name in enumerate(names):
            means, stds = [], []
            for motion, world in groups:
                hit = [
                    r
                    for r in rows
                    if (Path(r["motion"]).stem, r["world"]) == (motion, world) and r["variant"] == name
                ]
                means.append(hit[0].get(f"{metric}_mean", np.nan) if hit else np.nan)
                stds.append(hit[0].get(f"{metric}_std", 0.0) if hit else 0.0)
            ax.bar(np.arange(len(groups)) + i * width, means, width, yerr=stds, label=name)
        ax.set_xticks(np.arange(len(groups)) + 0.4 - width / 2)
        ax.set_xticklabels([m if len(preset.worlds) == 1 else f"{m}\n{w}" for m, w in groups], fontsize=7)
        ax.set_title(HEADERS[metric], fontsize=9)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(preset.title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def train_all(commands: list[list[str]], jobs: int) -> int:
    """Each ``kungfubot train`` command; ``jobs`` > 1 runs that many side by side, each in
    its own process (one torch thread each), its output in ``OUT.log`` beside its folder."""
    from rl.__main__ import train_main

    if jobs <= 1:
        for argv in commands:
            print(f"training: kungfubot train {shlex.join(argv)}", flush=True)
            if train_main(argv) != 0:
                return 1
        return 0
    pending, running, failed = list(commands), [], 0
    while pending or running:
        while pending and len(running) < jobs:
            argv = pending.pop(0)
            out = Path(argv[argv.index("--out") + 1])
            out.parent.mkdir(parents=True, exist_ok=True)
            log = out.with_name(out.name + ".log").open("w")
            print(f"training (log {log.name}): kungfubot train {shlex.join(argv)}", flush=True)
            one_core = {
                k: os.environ.get(k, "1")
                for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
            }
            running.append((subprocess.Popen([sys.executable, "-m", "benchmarks", "train", *argv], stdout=log,
                                             stderr=subprocess.STDOUT, env={**os.environ, **one_core}), log))  # fmt: skip
        for process, log in list(running):
            if process.poll() is not None:
                log.close()
                running.remove((process, log))
                failed += process.returncode != 0
        if running:
            time.sleep(1.0)
    return 1 if failed else 0


def run_preset(preset: Preset, args: argparse.Namespace, command: str) -> int:
    budget = ["--minutes", str(args.minutes)] if args.steps is None else ["--steps", str(args.steps)]
    budget += shlex.split(args.train_args)
    if any("=" not in item for item in args.use):
        print("error: --use takes VARIANT=RUN", file=sys.stderr)
        return 2
    used = dict(item.split("=", 1) for item in args.use)
    unknown = set(used) - {v.name for v in preset.variants}
    if unknown:
        print(f"error: --use: {sorted(unknown)} are not variants of {preset.name}", file=sys.stderr)
        return 2
    motions = args.motions or list(preset.motions)
    if args.use and len(motions) > 1:
        print("error: --use names one run per variant: give one motion (--motions M)", file=sys.stderr)
        return 2
    plan = {m: {v.name: Path(used[v.name]) if v.name in used else run_folder(args.runs, m, v.name, args.seed)
                for v in preset.variants} for m in motions}  # fmt: skip
    missing = [(m, v) for m in motions for v in preset.variants if not policy_file(plan[m][v.name]).is_file()]
    if args.train and missing:
        commands = [train_command(m, v, args.seed, budget, plan[m][v.name]) for m, v in missing]
        if train_all(commands, args.jobs) != 0:
            return 1
    if missing and not args.train:
        print(f"{len(missing)} of {len(motions) * len(preset.variants)} runs are missing; train them with "
              f"--train, or run:")  # fmt: skip
        for motion, variant in missing:
            print(
                "  kungfubot train "
                + shlex.join(train_command(motion, variant, args.seed, budget, plan[motion][variant.name]))
            )
        return 3
    problems = [
        f"{plan[m][v.name]} has no finished.json: its training did not end (killed?); resume it "
        f"(kungfubot train ... --resume {plan[m][v.name]}) or delete it"
        for m in motions for v in preset.variants if v.name not in used and not (plan[m][v.name] / "finished.json").is_file()
    ]  # fmt: skip
    for motion in motions:
        expected = {v.name: variant_config(motion, v, args.seed, budget) for v in preset.variants}
        problems += check_runs(preset, plan[motion], expected)
    if problems:  # nothing is scored: the table would credit one setting with another's result
        args.out.mkdir(parents=True, exist_ok=True)
        text = f"# {preset.title}: not scored\n\n" + "".join(f"- {p}\n" for p in problems)
        (args.out / "table.md").write_text(text)
        print(text, file=sys.stderr)
        return 4
    rows, notes = [], []
    for motion in motions:
        rows += evaluate(preset, motion, plan[motion], args.seeds, args.workers, args.out)
    for motion in motions:
        for name, run in plan[motion].items():
            notes.append(f"{Path(motion).stem} / {name}: `{policy_file(run)}`")
    args.out.mkdir(parents=True, exist_ok=True)
    text = markdown(preset, rows, args.seeds, command, notes)
    (args.out / "table.md").write_text(text)
    (args.out / "results.json").write_text(
        json.dumps(
            {
                "command": command,
                "preset": preset.name,
                "runs": {m: {k: str(v) for k, v in p.items()} for m, p in plan.items()},
                "rows": rows,
            },
            indent=1,
            default=str,
        )  # fmt: skip
    )
    plot(preset, rows, args.out / "ablation.png")
    print(text)
    print(f"wrote {args.out}/table.md, results.json, ablation.png")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = "kungfubot ablate " + shlex.join(argv)
    parser = argparse.ArgumentParser(prog="kungfubot ablate", description=__doc__.split("\n\n")[0])
    parser.add_argument("preset", choices=[*PRESETS, "filter", "sigma-values"])
    parser.add_argument("--motions", nargs="+", help="motions (default: the preset's)")
    parser.add_argument("--out", type=Path, help="output folder (default: runs/ablations/PRESET)")
    parser.add_argument("--seeds", type=int, default=3, help="bench rollouts per policy and world")
    parser.add_argument("--workers", type=int, default=1, help="bench processes")
    parser.add_argument("--runs", type=Path, default=Path("runs/ablations"), help="where variant runs live")
    parser.add_argument(
        "--use", nargs="+", default=[], metavar="VARIANT=RUN", help="an existing run for a variant"
    )
    parser.add_argument("--train", action="store_true", help="train the missing runs first")
    parser.add_argument(
        "--jobs", type=int, default=1, help="with --train: trainings side by side (one per core)"
    )
    parser.add_argument("--minutes", type=float, default=60.0, help="training budget per variant")
    parser.add_argument("--steps", type=int, help="or a budget in env steps per variant")
    parser.add_argument("--seed", type=int, default=0, help="the training seed of every variant")
    parser.add_argument(
        "--train-args", default="", help="more `kungfubot train` flags, the same for every variant"
    )
    parser.add_argument("--controllers", nargs="+", default=["qp"], help="filter: the controllers that track")
    parser.add_argument("paths", nargs="*", help="sigma-values: run folders whose final sigmas to summarise")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds {args.seeds}: at least 1")
    args.out = args.out or Path("runs/ablations") / args.preset
    if args.preset == "filter":
        from benchmarks.ablate_filter import run_filter

        return run_filter(args, command)
    if args.preset == "sigma-values":
        print(sigma_values([Path(p) for p in args.paths]))
        return 0
    return run_preset(PRESETS[args.preset], args, command)


def sigma_values(runs: list[Path]) -> str:
    """The fixed settings of ``assets/sigma.toml`` from runs: per tracking term, the 10th, 50th
    and 90th percentile of the sigma each run's adaptive sigma had reached at its end."""
    import csv

    from rl.rewards import TRACKING_TERMS

    finals = []
    for run in runs:
        if policy_file(run).is_file() and recorded_config(run).get("sigma", "adaptive") != "adaptive":
            continue  # a fixed-sigma run says nothing about where adaptive sigma goes
        log = run / "progress.csv"
        rows = list(csv.DictReader(log.open())) if log.is_file() else []
        if rows and rows[-1].get(f"sigma/{next(iter(TRACKING_TERMS))}"):
            finals.append({t: float(rows[-1][f"sigma/{t}"]) for t in TRACKING_TERMS})
    if not finals:
        raise SystemExit("sigma-values: no run folder with a progress.csv holding sigma/* columns")
    out = [f"# from {len(finals)} runs"]
    for name, q in (("lower", 10), ("medium", 50), ("upper", 90)):
        out += ["", f"[{name}]"]
        out += [f"{t} = {float(f'{np.percentile([f[t] for f in finals], q):.3g}')}" for t in TRACKING_TERMS]
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
