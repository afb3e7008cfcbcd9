"""A training's periodic evaluation (``kungfubot train --eval-every N``) and its checkpoint
selection (``best.pt``).

Every N iterations the deterministic actor tracks the whole clip from its first frame in
the nominal world, once per seed ``EVAL_SEED + i`` (``eval_seeds`` of them; the bench's
0.02 rad joint noise, seeds no bench run uses) and, with ``eval_dr`` and where all of
those finished, in the randomised worlds the bench draws for the same seeds. One rollout
picked the luckiest of ~150 evaluations: a best.pt that finished its evaluation in the
nominal and two randomised worlds finished 0.79 and 0.59 of Horse-stance_pose on the
bench's three seeds (docs/teacher.md). With ``actor_ema`` an average of the actor's weights, moved
after every PPO update, is evaluated beside it; best.pt takes whichever scores better
(``evaluation_score``).

With ``rerate_top`` K the K best evaluations' checkpoints are kept (``top/``) and, at the
end of the budget, re-rated on ``rerate_seeds`` further noise seeds and as many randomised
worlds (seeds ``RERATE_SEED + i``, again none of the bench's); best.pt becomes the one that
scores best there, and ``rerate.csv`` lists every candidate's figures. With ``rerate_soup``
the average of the kept PPO-stage candidates' actor weights is one more candidate
(``top/soup.pt``, ``write_soup``); ``soup_top`` K' keeps the K' best for it (the re-rating
still rates the ``rerate_top`` best members), and ``best_soup`` makes it best.pt unless it rates
below every member there.

With ``rollback_window`` W a run that has lost what it had goes back to it: where at most
``rollback_share`` of the last W PPO-stage evaluations finished the clip and a kept
PPO-stage candidate did, the actor, critic, action std and optimiser state are that
candidate's again (``roll_back``), while the curricula, sigma, random streams and counters
go on. The window is not saved: a resumed run starts it afresh. On Horse-stance_pose most
runs lose the clip's first step for 5-30 minutes at a time (PPO finds a shuffle that scores
better locally, docs/teacher.md); the kept candidates are from before, and the minutes
after are spent away from them.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from rl import checkpoint

if TYPE_CHECKING:
    from rl.train import Runner

EVAL_SEED = 1000  # the periodic evaluation's noise seed: none of the bench's seeds 0..N-1
RERATE_SEED = 2000  # the final re-rating's seeds: none of the bench's, none of the evaluation's
METRICS = ("elr", "E_mpbpe_mm", "E_g_mpbpe_mm", "elr_dr", "E_mpbpe_dr_mm")  # per prefix, in progress.csv


def evaluation_score(
    row: dict, prefix: str = "eval/", randomised: bool = False
) -> tuple[float, float, float]:
    """How evaluations rank for best.pt: the lower of the nominal and the randomised worlds'
    mean ELR, then the nominal ELR, then the lower nominal E_mpbpe. In a run that evaluates
    in randomised worlds, an evaluation that did not get there (a nominal rollout fell)
    counts as holding nothing there: it never outranks one that finished every nominal
    rollout and was then measured. Without randomised evaluations the nominal ELR leads."""
    elr = float(row[f"{prefix}elr"])
    elr_dr = row.get(f"{prefix}elr_dr")
    if elr_dr not in (None, ""):
        robust = min(elr, float(elr_dr))
    else:
        robust = 0.0 if randomised else elr
    return (robust, elr, -float(row[f"{prefix}E_mpbpe_mm"]))


def soup_members(loaded: list[tuple[dict, dict]]) -> list[tuple[dict, dict]]:
    """Of (index entry, checkpoint) pairs, best first, those a soup averages: the PPO-stage
    ones whose observation normaliser equals the best of them's (a taught actor's is frozen
    from the hand-over on: the DAgger stage's candidates differ)."""
    members = [(e, c) for e, c in loaded if str(c.get("phase", "ppo")) == "ppo"]
    if not members:
        return []
    first = members[0][1]["model"]
    norm_keys = [k for k in first if k.startswith("obs_norm.")]
    return [(e, c) for e, c in members if all(torch.equal(c["model"][k], first[k]) for k in norm_keys)]


def kept_soup_members(run: str | Path, k: int) -> list[tuple[Path, dict]]:
    """``python -m rl soup RUN --top K``: the checkpoints of a run's K best kept evaluations
    (``top/index.json``, best first) that a soup averages (``soup_members``), as (file,
    loaded checkpoint) pairs."""
    from rl.policy import CheckpointError, read_checkpoint

    index = Path(run) / "top" / "index.json"
    if not index.is_file():
        raise CheckpointError(
            f"{index}: no such file (a run trained with --rerate-top keeps its best evaluations there)"
        )
    entries = json.loads(index.read_text())[:k]
    loaded = [(e, read_checkpoint(index.parent / e["file"])) for e in entries]
    return [(index.parent / e["file"], c) for e, c in soup_members(loaded)]


def best_evaluation(lines: list[str]) -> tuple[float, float, float] | None:
    """The best ``evaluation_score`` of a progress log's evaluation rows (header first),
    over the actor's and the weight average's (``eval_ema/``) evaluations; the run counts
    as evaluating in randomised worlds where any row has a randomised ELR."""
    rows = list(csv.DictReader(lines))
    randomised = any(row.get(f"{p}elr_dr") for row in rows for p in ("eval/", "eval_ema/"))
    best = None
    for row in rows:
        for prefix in ("eval/", "eval_ema/"):
            if row.get(f"{prefix}elr"):
                score = evaluation_score(row, prefix, randomised)
                best = score if best is None or score > best else best
    return best


class Evaluation:
    """The runner's evaluations, its weight average, its top evaluations and its best.pt."""

    def __init__(self, runner: Runner):
        self.runner = runner
        self._nominal_world = None
        self.longest_rollout = 0.0  # wall time of the longest evaluation rollout so far [s]
        # the kept candidates, best first: score, iteration, source, file and the METRICS
        self.top: list[dict] = []
        self.finished: list[bool] = []  # the PPO-stage evaluations since the last rollback
        self.rollbacks = 0

    @property
    def randomised(self) -> bool:
        config = self.runner.config
        return config.dr if config.eval_dr is None else config.eval_dr

    def columns(self) -> list[str]:
        prefixes = ["eval/"] + (["eval_ema/"] if self.runner.config.actor_ema > 0 else [])
        rollback = ["rollback"] if self.runner.config.rollback_window > 0 else []
        return [f"{prefix}{k}" for prefix in prefixes for k in METRICS] + ["best"] + rollback

    def evaluate(self, prefix: str = "eval/") -> dict[str, float]:
        """The model's deterministic actor on the clip from ``eval_seeds`` noise seeds in the
        nominal world: mean ELR and the bench's position errors; with ``randomised``, and
        only where every nominal rollout finished the clip, the mean ELR and E_mpbpe in as
        many randomised worlds (fresh ones, so every evaluation meets the same torque noise)."""
        from rl.policy import PolicyController

        runner = self.runner
        model = runner.model
        if next(model.parameters()).device.type != "cpu":  # PPO on a device (--backend warp)
            model = copy.deepcopy(model).cpu()  # the host rollouts feed one observation at a time
        controller = PolicyController.from_model(
            model, asdict(runner.config), checkpoint.base_qp_record(runner)
        )
        seeds = range(EVAL_SEED, EVAL_SEED + max(runner.config.eval_seeds, 1))
        row = self.measure(controller, seeds, prefix, randomised_always=False)
        runner.model.train()
        return row

    def measure(self, controller, seeds: range, prefix: str, randomised_always: bool) -> dict[str, float]:
        """``controller`` from every noise seed in the nominal world and, with ``randomised``
        (where every nominal rollout finished, or always), in the world the bench draws for
        that seed: mean ELR and errors as ``{prefix}`` columns."""
        from motion.metrics import tracking_metrics
        from sim.randomization import DomainRandomization
        from sim.rollout import rollout
        from sim.world import World

        motion = self.runner.motion
        if self._nominal_world is None:
            self._nominal_world = World()

        def track(seed: int, world: World) -> tuple[float, dict]:
            start = time.perf_counter()
            traj = rollout(controller, motion, seed=seed, world=world, init_dof_noise=0.02)
            self.longest_rollout = max(self.longest_rollout, time.perf_counter() - start)
            return traj.elr, tracking_metrics(traj.achieved, traj.reference).as_dict()

        nominal = [track(seed, self._nominal_world) for seed in seeds]
        row = {
            f"{prefix}elr": float(np.mean([elr for elr, _ in nominal])),
            **{
                f"{prefix}{k}": float(np.mean([m[k] for _, m in nominal]))
                for k in ("E_mpbpe_mm", "E_g_mpbpe_mm")
            },
        }
        if self.randomised and (randomised_always or row[f"{prefix}elr"] == 1.0):
            randomised = []
            for seed in seeds:
                rng = np.random.default_rng(10_000 + seed)  # as benchmarks.bench draws a seed's world
                world = World(world_config=DomainRandomization().sample(rng, motion.duration))
                randomised.append(track(seed, world))
            row[f"{prefix}elr_dr"] = float(np.mean([elr for elr, _ in randomised]))
            row[f"{prefix}E_mpbpe_dr_mm"] = float(np.mean([m["E_mpbpe_mm"] for _, m in randomised]))
        return row

    @contextlib.contextmanager
    def actor_weights(self, actor: torch.nn.Module):
        """The model's actor temporarily carrying ``actor``'s weights."""
        model = self.runner.model
        kept = copy.deepcopy(model.actor.state_dict())
        model.actor.load_state_dict(actor.state_dict())
        try:
            yield
        finally:
            model.actor.load_state_dict(kept)

    def update_average(self) -> None:
        """After a PPO update: the average moves by ``1 - actor_ema`` towards the actor
        (it starts as the first PPO update's actor)."""
        runner = self.runner
        decay = runner.config.actor_ema
        if decay <= 0:
            return
        if runner.ema_actor is None:
            runner.ema_actor = copy.deepcopy(runner.model.actor).requires_grad_(False)
            return
        with torch.no_grad():
            for average, weight in zip(
                runner.ema_actor.parameters(), runner.model.actor.parameters(), strict=True
            ):
                average.lerp_(weight, 1.0 - decay)

    def evaluate_and_select(self, row: dict) -> None:
        """The periodic evaluation(s) into ``row``; best.pt replaced where one scores better
        than every evaluation before it (``row["best"]`` says whose weights it took). With
        ``best_from_ppo`` the evaluations before PPO's first actor update are only logged."""
        runner = self.runner
        row.update(self.evaluate())
        if runner.config.best_from_ppo and runner.phase != "ppo":
            return  # the clone (DAgger, or the critic's warm-up) is measured, never chosen
        candidates = [("actor", evaluation_score(row, "eval/", self.randomised), None)]
        if runner.ema_actor is not None:
            with self.actor_weights(runner.ema_actor):
                row.update(self.evaluate("eval_ema/"))
            candidates.append(("ema", evaluation_score(row, "eval_ema/", self.randomised), runner.ema_actor))
        source, score, actor = max(candidates, key=lambda c: c[1])
        self.keep(score, source, actor, row)
        if runner.best is None or score > runner.best:
            runner.best = score
            row["best"] = source
            if actor is None:
                checkpoint.save(runner, runner.out / "best.pt")
            else:
                with self.actor_weights(actor):
                    checkpoint.save(runner, runner.out / "best.pt")
        if runner.phase == "ppo" and runner.config.rollback_window > 0:
            self.finished.append(float(row["eval/elr"]) >= 1.0)
            restored = self.roll_back()
            if restored is not None:
                row["rollback"] = restored

    def roll_back(self) -> int | None:
        """Where at most ``rollback_share`` of the last ``rollback_window`` PPO-stage
        evaluations finished the clip: the model and optimiser of the best kept PPO-stage
        candidate that finished it, loaded in place; its iteration, or None (no rollback)."""
        from rl.policy import read_checkpoint

        runner, window = self.runner, self.runner.config.rollback_window
        recent = self.finished[-window:]
        if len(recent) < window or sum(recent) > runner.config.rollback_share * window:
            return None
        for entry in self.top:  # best first
            if float(entry.get("elr") or 0.0) < 1.0:
                continue
            ckpt = read_checkpoint(self.top_folder / entry["file"])
            if str(ckpt.get("phase")) != "ppo":
                continue
            checkpoint.restore_weights(runner, ckpt)
            if runner.ema_actor is not None:  # the average starts again from the restored actor
                runner.ema_actor.load_state_dict(ckpt.get("actor_ema", runner.model.actor.state_dict()))
            self.finished.clear()
            self.rollbacks += 1
            return int(entry["iteration"])
        return None

    # ------------------------------------------------------------------ the final re-rating
    @property
    def top_folder(self) -> Path:
        return self.runner.out / "top"

    def keep(self, score: tuple, source: str, actor: torch.nn.Module | None, row: dict) -> None:
        """An evaluation's checkpoint into ``top/`` where it is among the ``kept`` best
        so far (ties: the earlier stays ahead); the one it pushes out is deleted."""
        runner, k = self.runner, self.kept
        if k <= 0 or (len(self.top) >= k and score <= tuple(self.top[-1]["score"])):
            return
        self.top_folder.mkdir(exist_ok=True)
        name = f"iteration_{runner.iteration:06d}.pt"
        with self.actor_weights(actor) if actor is not None else contextlib.nullcontext():
            checkpoint.save(runner, self.top_folder / name)
        prefix = "eval/" if source == "actor" else "eval_ema/"
        figures = {k: row.get(f"{prefix}{k}", "") for k in METRICS}
        entry = {
            "score": list(score),
            "iteration": runner.iteration,
            "source": source,
            "file": name,
            **figures,
        }
        self.top.append(entry)
        self.top.sort(key=lambda e: tuple(e["score"]), reverse=True)  # stable: ties keep their order
        for dropped in self.top[k:]:
            (self.top_folder / dropped["file"]).unlink(missing_ok=True)
        self.top = self.top[:k]
        (self.top_folder / "index.json").write_text(json.dumps(self.top, indent=1))

    def load_top(self) -> None:
        """A resumed run's kept candidates (those up to the checkpoint's iteration)."""
        index = self.top_folder / "index.json"
        if not index.exists():
            return
        entries = json.loads(index.read_text())
        self.top = [
            e
            for e in entries
            if e["iteration"] <= self.runner.iteration and (self.top_folder / e["file"]).exists()
        ]

    def rerate_reserve(self) -> float:
        """Seconds to keep free at the end of a ``--minutes`` budget for the re-rating: its
        rollouts at the longest evaluation rollout's wall time so far (the candidates finish
        the clip; most evaluation rollouts fall early)."""
        c = self.runner.config
        if c.rerate_top <= 0 or not c.eval_every:
            return 0.0
        per_candidate = max(c.rerate_seeds, 1) * (2 if self.randomised else 1)
        return (c.rerate_top + int(c.rerate_soup)) * per_candidate * self.longest_rollout

    @property
    def soup_size(self) -> int:
        """How many of the best evaluations the soup draws on (``soup_top``; 0: ``rerate_top``)."""
        c = self.runner.config
        return c.soup_top if c.rerate_soup and c.soup_top > 0 else c.rerate_top

    @property
    def kept(self) -> int:
        """Checkpoints kept in ``top/``: the re-rating's and the soup's."""
        c = self.runner.config
        return max(c.rerate_top, self.soup_size) if c.rerate_top > 0 else 0

    def write_soup(self) -> dict | None:
        """``top/soup.pt``: the kept PPO-stage candidates' actor weights averaged (a "model
        soup"), with the rest of the checkpoint from the best of them; its entry for the
        re-rating, or None below two such candidates. One PPO update here is ~99 % noise
        (``benchmarks.ppo_noise``): the kept points of the run are the policy plus noise,
        and their average keeps what they share. Only candidates whose observation
        normaliser equals the best one's are averaged (a taught actor's is frozen from the
        hand-over on: the DAgger stage's candidates differ and are left out)."""
        from rl.policy import average_actors, read_checkpoint

        pool = self.top[: self.soup_size]
        members = soup_members([(entry, read_checkpoint(self.top_folder / entry["file"])) for entry in pool])
        if len(members) < 2:
            return None
        soup = average_actors([(e["file"], c) for e, c in members])
        torch.save(soup, self.top_folder / "soup.pt")
        best = members[0][0]
        return {
            "iteration": best["iteration"],
            "source": "soup of " + " ".join(str(e["iteration"]) for e, _ in members),
            "file": "soup.pt",
            **dict.fromkeys(METRICS, ""),
        }

    def rerate(self) -> dict | None:
        """Every kept candidate from ``rerate_seeds`` fresh noise seeds, in the nominal and
        (with ``randomised``) always also the randomised worlds; best.pt becomes the one with
        the best ``evaluation_score`` there (ties: the periodic order), ``rerate.csv`` lists
        them all. None where nothing was kept."""
        from rl.policy import PolicyController

        runner = self.runner
        if not self.top:
            return None
        seeds = range(RERATE_SEED, RERATE_SEED + max(runner.config.rerate_seeds, 1))
        candidates = list(self.top[: runner.config.rerate_top])
        if runner.config.rerate_soup:
            soup = self.write_soup()
            if soup is not None:
                candidates.append(soup)
        rated = []
        for entry in candidates:
            controller = PolicyController(self.top_folder / entry["file"])
            row = self.measure(controller, seeds, "rerate/", randomised_always=True)
            rated.append((evaluation_score(row, "rerate/", self.randomised), entry, row))
        _, chosen, _ = max(rated, key=lambda r: r[0])
        if runner.config.best_soup and rated[-1][1]["file"] == "soup.pt":  # the soup is rated last
            # the best of several noisy members is rated optimistically on the same seeds (the
            # winner's curse); the soup is one candidate, and out of sample it tracked closer
            # than the member chosen (docs/teacher.md). Only a soup that rates below every
            # member (an average across basins that falls) is passed over.
            if rated[-1][0] >= min(score for score, _, _ in rated[:-1]):
                chosen = rated[-1][1]
        shutil.copyfile(self.top_folder / chosen["file"], runner.out / "best.pt")
        columns = ["iteration", "source", *(f"eval/{k}" for k in METRICS), *(f"rerate/{k}" for k in METRICS)]
        with (runner.out / "rerate.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=[*columns, "chosen"], extrasaction="ignore")
            writer.writeheader()
            for _, entry, row in rated:
                periodic = {f"eval/{k}": entry[k] for k in METRICS}
                writer.writerow({**entry, **periodic, **row, "chosen": "yes" if entry is chosen else ""})
        return chosen
