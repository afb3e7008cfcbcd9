"""The runs behind ``kungfubot ablate``: where each variant's run lives, the command that
trains it, and the checks that a table compares what it says it compares (the recorded
configs differ only in the ablation's fields; no variant is the QP's clone)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from benchmarks.ablate_presets import RECIPE, SELECTION_FIELDS, Preset, Variant


def run_folder(runs: Path, motion: str, variant: str, seed: int) -> Path:
    return runs / f"{Path(motion).stem}_{variant}_seed{seed}"


def train_command(motion: str, variant: Variant, seed: int, budget: list[str], out: Path) -> list[str]:
    """The ``kungfubot train`` arguments of one variant (without the program name)."""
    return [motion, *RECIPE, *budget, *variant.flags, "--seed", str(seed), "--out", str(out)]


def _as_recorded(config) -> dict:
    """A TrainConfig as a checkpoint records it (JSON, tuples as lists)."""
    return json.loads(json.dumps(asdict(config), default=str))


def variant_config(motion: str, variant: Variant, seed: int, budget: list[str]) -> dict:
    """The TrainConfig a variant's command builds, as a dict."""
    from rl.__main__ import parse_command_line

    config, _ = parse_command_line(train_command(motion, variant, seed, budget, Path("unused")))
    return _as_recorded(config)


def config_differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted names of the fields where two recorded configs differ."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += config_differences(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append(f"{prefix}{key}")
    return out


def recorded_config(run: Path) -> dict:
    """The TrainConfig a run recorded; fields it predates read as today's defaults."""
    from rl.policy import read_checkpoint
    from rl.train import TrainConfig

    def merged(default: dict, recorded: dict) -> dict:
        out = dict(default)
        for key, value in recorded.items():
            out[key] = (
                merged(default[key], value)
                if isinstance(value, dict) and isinstance(default.get(key), dict)
                else value
            )
        return out

    return merged(_as_recorded(TrainConfig()), json.loads(read_checkpoint(policy_file(run))["config"]))


def policy_file(run: Path) -> Path:
    """A run's ``best.pt`` (the re-rated evaluation), else its last ``model.pt``."""
    for name in ("best.pt", "model.pt"):
        if (run / name).is_file():
            return run / name
    return run / "best.pt"


def policy_phase(run: Path) -> tuple[int, str | None]:
    """The iteration of a run's policy (``policy_file``) and the training phase it was saved
    in ("dagger", "warmup", "ppo"): from the checkpoint, else (a slim export) from the
    ``progress.csv`` row of that iteration beside it; None where neither says."""
    from rl.policy import read_checkpoint

    ckpt = read_checkpoint(policy_file(run))
    iteration = int(ckpt.get("iteration", -1))
    if "phase" in ckpt:
        return iteration, str(ckpt["phase"])
    row = progress_row(run, iteration)
    return iteration, (row["phase"] or None) if row else None


def progress_row(run: Path, iteration: int) -> dict[str, str] | None:
    """The ``progress.csv`` row a run logged for ``iteration``; None without one."""
    import csv

    log = run / "progress.csv"
    if not log.is_file():
        return None
    with log.open(newline="") as f:
        for row in csv.DictReader(f):
            if row.get("iteration") == str(iteration):
                return row
    return None


def check_runs(preset: Preset, runs: dict[str, Path], expected: dict[str, dict]) -> list[str]:
    """Problems with the runs of one motion: one run standing for two variants; a run whose
    recorded value of the ablation's fields is not its variant's (``expected``: the config
    each variant's command builds); fields outside the preset's where a run's recorded config
    differs from the first variant's (``motion`` and the budget included; not how the run
    chose its policy, ``SELECTION_FIELDS``); a policy saved before PPO's first actor update
    (the QP's clone stands for no variant)."""
    problems, base_name = [], preset.variants[0].name
    paths = [run.resolve() for run in runs.values()]
    if len(set(paths)) < len(paths):
        problems.append(f"one run stands for two variants: {', '.join(f'{k}={v}' for k, v in runs.items())}")
    recorded = {name: recorded_config(run) for name, run in runs.items()}
    for name, run in runs.items():
        for field in preset.fields:
            want, got = expected[name][field], recorded[name].get(field)
            if json.dumps(want) != json.dumps(got):
                problems.append(f"{run} trained with {field} = {got!r}; the variant {name} asks {want!r}")
        iteration, phase = policy_phase(run)
        if phase not in (None, "ppo"):
            problems.append(
                f"{policy_file(run)} is iteration {iteration}, saved in the {phase} phase: the QP's clone, "
                f"before PPO met the variant's rewards; train with --best-from-ppo (the ablation's recipe)"
            )
        if name != base_name:
            extra = [
                f
                for f in config_differences(recorded[base_name], recorded[name])
                if f not in preset.fields and f not in SELECTION_FIELDS
            ]
            if extra:
                problems.append(f"{run} differs from {runs[base_name]} in {', '.join(extra)}, not only in "
                                f"{', '.join(preset.fields)}")  # fmt: skip
    return problems
