"""``kungfubot train MOTION [--residual] [--envs N] [--minutes M | --steps S] [--out DIR] [--resume DIR]``.

The runner owns the loop: collect ``steps_per_env`` transitions from every env, one PPO
update (the adaptive sigma and the curricula move inside the env, see rl.rewards), a row of
``progress.csv`` (the same scalars in ``tensorboard/``) and a ``model.pt`` every ``save_every``
iterations (loaded with ``torch.load(weights_only=True)``; ``--resume DIR`` carries on from it).
``finished.json`` marks a run whose budget was spent.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from rl import checkpoint
from rl import rewards as R
from rl.env import EnvConfig, TrackingEnv
from rl.evaluation import Evaluation
from rl.ppo import PPO, ActorCritic, PPOConfig, annealed_kl
from rl.rollouts import dagger_rollouts, ppo_rollouts
from rl.sampling import START_COLUMNS, AdaptiveSamplingConfig, start_distribution_row
from rl.spaces import num_actions
from rl.teacher import DaggerDataset, TeacherConfig, clone_step


@dataclass
class TrainConfig:
    motion: str = "slow_squat"
    num_envs: int = 8
    steps_per_env: int = 96
    # transitions per env per PPO update once a teacher's DAgger stage has handed over (0: as
    # steps_per_env). DAgger's iterations keep steps_per_env: its regression steps are per
    # iteration. One batch's policy gradient at 1,536 samples is ~99 % noise on Horse-stance_pose
    # (benchmarks.ppo_noise, docs/teacher.md): a longer batch buys a cleaner update
    ppo_steps_per_env: int = 0
    max_steps: int | None = None
    minutes: float | None = None
    save_every: int = 20
    residual: bool = False
    dr: bool = False
    pushes: bool = False  # with dr: PBHC's random pushes (0.1 m/s every 5-10 s)
    body_pos_frame: str = "world"  # rl.rewards.BODY_POS_FRAMES
    sigma: str = "adaptive"  # rl.rewards.SIGMA_SETTINGS: adaptive (PBHC) or a fixed setting (ablation)
    reward_off: tuple[str, ...] = ()  # reward terms weighted 0 (an ablation, e.g. contact_mask)
    penalty_alpha_max: float = 1.0  # ceiling of the penalty curriculum (PBHC: 1.0)
    actor_obs: str = "pbhc"  # rl.spaces.ACTOR_OBS
    teacher: str = ""  # "qp": DAgger from the QP, then PPO (rl.teacher)
    teacher_motion: str = ""  # the motion the teacher's QP tracks ("": MOTION itself; rl.env.EnvConfig)
    eval_every: int = 0  # iterations between evaluations (0: none); eval/* columns of progress.csv
    eval_seeds: int = 3  # rollouts per evaluation (noise seeds; as many randomised worlds with eval_dr)
    eval_dr: bool | None = None  # evaluations also in randomised worlds (eval/elr_dr); None: as dr
    # per-iteration decay of an actor weight average, evaluated beside the actor (eval_ema/*; 0: off)
    actor_ema: float = 0.0
    # the best evaluations kept (top/) and re-rated at the end of the budget on rerate_seeds
    # fresh seeds and as many randomised worlds; best.pt is the one that does best there (0: off)
    rerate_top: int = 5
    rerate_seeds: int = 10
    # also re-rate the kept PPO-stage candidates' actor weights averaged (top/soup.pt); best.pt
    # may be that average (best_soup)
    rerate_soup: bool = True
    # the soup's members: the soup_top best evaluations, kept in top/ beside the re-rated ones
    # (0: the rerate_top re-rated ones)
    soup_top: int = 0
    # with rerate_soup: best.pt is the soup unless it rates below every member on the re-rating
    # (docs/teacher.md: out of sample it tracked as close or closer than the member chosen on
    # eight of eight runs); off: the soup competes with its members on the re-rating's score
    best_soup: bool = True
    # with a teacher: best.pt (and top/) only from evaluations after the hand-over to PPO. A reward
    # ablation needs it: the DAgger clone never met the reward, so it cannot stand for a variant
    best_from_ppo: bool = False
    # > 0: when at most rollback_share of the last rollback_window PPO-stage evaluations
    # finished the clip (nominal ELR 1), the actor, critic and optimiser go back to the best
    # kept PPO-stage candidate that did (top/); the curricula, sigma and counters go on
    # (rl.evaluation.Evaluation.roll_back). Off: PBHC, rsl_rl
    rollback_window: int = 0
    rollback_share: float = 0.05
    # BeyondMimic's adaptive sampling of episode starts (rl.sampling); off: PBHC's uniform RSI
    adaptive_sampling: bool = False
    # > 0: PPO's KL target falls geometrically from ppo.desired_kl to this over the budget from
    # the fraction kl_anneal_from on (rl.ppo.annealed_kl; of the wall time of this call with
    # minutes, else of max_steps); 0: ppo.desired_kl throughout (PBHC, rsl_rl)
    desired_kl_final: float = 0.0
    kl_anneal_from: float = 0.5
    workers: int = 1  # env processes (rl.vec_env); 1: the env runs in the training process
    backend: str = "mujoco"  # rl.env.BACKENDS: the worlds' physics (warp: MuJoCo Warp on ``device``)
    device: str = "cpu"  # with backend warp: the warp device ("cpu", "cuda", "cuda:1")
    seed: int = 0
    ppo: PPOConfig = field(default_factory=PPOConfig)
    teacher_config: TeacherConfig = field(default_factory=TeacherConfig)

    @property
    def ppo_rollout_steps(self) -> int:
        """Transitions per env in one PPO iteration (``ppo_steps_per_env``, else ``steps_per_env``)."""
        return self.ppo_steps_per_env or self.steps_per_env


TIMING_PARTS = ("physics", "env", "inference", "teacher", "update")
PPO_STATS = (
    "policy_loss",
    "value_loss",
    "entropy",
    "kl",
    "lr_mean",
    "bc_loss",
    "anchor_loss",
)  # progress.csv


class Runner:
    def __init__(self, config: TrainConfig, out: Path):
        from motion.io import load_motion
        from sim.randomization import DomainRandomization

        if config.teacher not in ("", "qp"):
            raise ValueError(f"teacher must be 'qp' or empty, not {config.teacher!r}")
        self.config, self.out = config, out
        torch.manual_seed(config.seed)
        self.motion = motion = load_motion(config.motion)
        env_config = EnvConfig(
            num_envs=config.num_envs,
            residual=config.residual,
            domain_randomization=DomainRandomization(pushes=config.pushes) if config.dr else None,
            body_pos_frame=config.body_pos_frame,
            sigma=config.sigma,
            reward_off=tuple(config.reward_off),
            penalty_alpha_max=config.penalty_alpha_max,
            actor_obs=config.actor_obs,
            # on the warp backend the PPO stage runs without the host QPs (resumed past the hand-over)
            teacher=config.teacher == "qp" and config.backend != "warp",
            teacher_motion=config.teacher_motion,
            adaptive_sampling=AdaptiveSamplingConfig() if config.adaptive_sampling else None,
            backend=config.backend,
            device=config.device,
            seed=config.seed,
        )
        if config.workers > 1:
            from rl.vec_env import ParallelTrackingEnv

            self.env = ParallelTrackingEnv(config.motion, env_config, config.workers)
        elif config.backend == "warp":
            from rl.torch_env import TorchTrackingEnv

            self.env = TorchTrackingEnv(motion, env_config)
        else:
            self.env = TrackingEnv(motion, env_config)
        env = self.env
        self.model = ActorCritic(env.obs_dim, env.critic_dim, num_actions(), env.num_terms, config.ppo)
        self.model.to(getattr(env, "device", "cpu"))  # the torch env's device: PPO beside its worlds
        self.ppo = PPO(self.model, config.ppo)
        self.iteration, self.total_steps = 0, 0
        # "dagger" (cloning the teacher), "warmup" (PPO moving only the critic), "ppo"
        self.phase = "dagger" if config.teacher else "ppo"
        self.phase_iterations = 0
        self.rng = np.random.default_rng(config.seed + 1)
        self.dagger = None
        if config.teacher:
            tc = config.teacher_config
            self.dagger = DaggerDataset(env.obs_dim, num_actions(), tc.capacity)
            # the regression moves a learner copy; the model's actor is its Polyak average
            self.learner = copy.deepcopy(self.model.actor) if tc.average > 0 else None
            learner = self.learner if self.learner is not None else self.model.actor
            self.clone_optimizer = torch.optim.Adam(learner.parameters(), lr=tc.lr)
        self.evaluation = Evaluation(self)
        # the iteration's wall time by part (physics, env Python, inference, teacher QP labels,
        # update); benchmarks.perf --train prints it per sample
        self.timing = dict.fromkeys(TIMING_PARTS, 0.0)
        self.best: tuple | None = None  # rl.evaluation.evaluation_score of the best evaluation so far
        self.ema_actor: torch.nn.Module | None = None  # the actor_ema average (PPO phase only)
        out.mkdir(parents=True, exist_ok=True)

    @property
    def kickstarting(self) -> bool:
        """PPO after DAgger with the teacher still labelling (``TeacherConfig.bc_coef`` > 0):
        the actor loss adds ``bc_coef`` times the squared distance of its mean to the labels."""
        return bool(self.config.teacher) and self.phase != "dagger" and self.config.teacher_config.bc_coef > 0

    @property
    def frozen_obs_norm(self) -> bool:
        """A cloned actor's input statistics stay as it learned them: PPO's noisier rollouts
        would otherwise move them and with them the cloned policy (ELR 1.0 -> 0.5 within
        ten critic-only iterations on Horse-stance_pose, docs/teacher.md)."""
        return bool(self.config.teacher) and self.phase != "dagger"

    def _anchor_sampler(self):
        """PPO's anchor to DAgger's aggregate (``TeacherConfig.anchor_coef``); None without
        one (no teacher, or a resumed run, whose aggregate was not saved)."""
        if self.dagger is None or self.dagger.size == 0 or self.config.teacher_config.anchor_coef <= 0:
            return None
        return lambda n: self.dagger.sample(self.rng, n)

    # ------------------------------------------------------------------ checkpoints
    def save(self) -> Path:
        """``model.pt`` in the run folder (``rl.checkpoint``)."""
        return checkpoint.save(self)

    def load(self, path: Path) -> None:
        """Continue from a checkpoint (``rl.checkpoint``)."""
        checkpoint.load(self, path)

    def close(self) -> None:
        """Stop the env's worker processes (a no-op for the in-process env)."""
        close = getattr(self.env, "close", None)
        if close is not None:
            close()

    # ------------------------------------------------------------------ loop
    def collect(self, obs: np.ndarray, critic: np.ndarray):
        """One PPO iteration's rollouts (``rl.rollouts.ppo_rollouts``)."""
        return ppo_rollouts(self, obs, critic)

    def collect_dagger(self, obs: np.ndarray, critic: np.ndarray):
        """One DAgger iteration's rollouts (``rl.rollouts.dagger_rollouts``)."""
        return dagger_rollouts(self, obs, critic)

    def _handover(self) -> None:
        """DAgger -> PPO: the exploration std set, the critic warmed up before the actor moves."""
        tc = self.config.teacher_config
        with torch.no_grad():
            self.model.log_std.fill_(float(np.log(tc.ppo_std)))
        self.ppo.lr = tc.ppo_lr
        self.env.set_labelling(tc.bc_coef > 0)
        self.ppo.config = dataclasses.replace(self.ppo.config, min_lr=tc.ppo_min_lr)
        self.phase, self.phase_iterations = ("warmup" if tc.critic_warmup > 0 else "ppo"), 0

    def _budget_fraction(self, now: float, start: float, deadline: float | None) -> float:
        """How much of this call's budget is spent: of the wall time up to where the loop stops
        for the re-rating (``--minutes``), else of ``max_steps``."""
        if deadline is None:
            return self.total_steps / self.config.max_steps
        end = deadline - self.evaluation.rerate_reserve()
        return (now - start) / max(1e-9, end - start)

    def train(self, progress: bool = True) -> Path:
        c = self.config
        (self.out / "finished.json").unlink(missing_ok=True)  # until this budget is spent
        log_path = self.out / "progress.csv"
        new_log = not log_path.exists()
        log = log_path.open("a", newline="")
        columns = [
            "iteration",
            "total_steps",
            "wall_s",
            "steps_per_s",
            "episode_length",
            "lr",
            "desired_kl",
            "alpha",
            "theta",
        ]
        columns += [f"reward/{k}" for k in R.TERM_NAMES] + [f"sigma/{k}" for k in R.TRACKING_TERMS]
        columns += list(PPO_STATS)
        columns += ["phase", "labels", "teacher_share", "clone_loss", "average_episode_length"]
        columns += list(START_COLUMNS)
        columns += self.evaluation.columns()
        if not new_log:  # a resumed run keeps the columns its log began with
            with log_path.open() as existing:
                columns = next(csv.reader(existing))
        writer = csv.DictWriter(log, fieldnames=columns, extrasaction="ignore")
        board = SummaryWriter(str(self.out / "tensorboard"))  # same scalars as the CSV, by step
        if new_log:
            writer.writeheader()
        obs, critic = self.env.reset()
        start = time.perf_counter()
        deadline = start + 60.0 * c.minutes if c.minutes else None
        tc = c.teacher_config
        dagger_deadline = start + 60.0 * tc.minutes
        bar = tqdm(
            total=c.max_steps, initial=self.total_steps, disable=not progress, unit="step", desc="train"
        )
        while True:
            if c.max_steps is not None and self.total_steps >= c.max_steps:
                break
            if deadline is not None and time.perf_counter() >= deadline - self.evaluation.rerate_reserve():
                break
            t0 = time.perf_counter()
            self.timing = dict.fromkeys(TIMING_PARTS, 0.0)
            row: dict = {"phase": self.phase}
            if self.phase == "dagger":
                obs, critic, lengths, errors, share = self.collect_dagger(obs, critic)
                t1 = time.perf_counter()
                clone_loss = clone_step(
                    self.model, self.clone_optimizer, self.dagger, self.rng, tc, self.learner
                )
                row.update(labels=self.dagger.total, teacher_share=round(share, 4), clone_loss=clone_loss)
                stats = None
            else:
                obs, critic, batch, lengths, errors = self.collect(obs, critic)
                t1 = time.perf_counter()
                if c.desired_kl_final > 0:
                    fraction = self._budget_fraction(t1, start, deadline)
                    target = annealed_kl(c.ppo.desired_kl, c.desired_kl_final, fraction, c.kl_anneal_from)
                    self.ppo.config = dataclasses.replace(self.ppo.config, desired_kl=target)
                stats = self.ppo.update(
                    batch,
                    actor=self.phase == "ppo",
                    bc_coef=tc.bc_coef if self.kickstarting else 0.0,
                    anchor=self._anchor_sampler(),
                    anchor_coef=tc.anchor_coef,
                )
                if self.phase == "ppo":
                    self.evaluation.update_average()
            self.timing["update"] = time.perf_counter() - t1
            steps = c.num_envs * (c.steps_per_env if self.phase == "dagger" else c.ppo_rollout_steps)
            self.iteration += 1
            self.phase_iterations += 1
            self.total_steps += steps
            bar.update(steps)
            bar.set_postfix(phase=self.phase, refresh=False)
            row.update(
                {
                    "iteration": self.iteration,
                    "total_steps": self.total_steps,
                    "wall_s": round(time.perf_counter() - start, 2),
                    "steps_per_s": round(steps / (time.perf_counter() - t0), 1),
                    "episode_length": float(np.mean(lengths)) if lengths else "",
                    "alpha": self.env.curricula.alpha,
                    "theta": self.env.curricula.theta,
                    "average_episode_length": round(self.env.curricula.average_length, 2),
                    **start_distribution_row(self.env.start_probabilities),
                }
            )
            if stats is not None:
                row["lr"] = stats["lr"]
                row["desired_kl"] = self.ppo.config.desired_kl
                row.update({k: stats[k] for k in PPO_STATS})
                mean_rewards = batch["rewards"].mean(0).cpu().numpy() / self.env.dt
                row.update({f"reward/{k}": float(v) for k, v in zip(R.TERM_NAMES, mean_rewards, strict=True)})
            row.update({f"sigma/{k}": self.env.sigma.sigma[k] for k in R.TRACKING_TERMS})
            if c.eval_every and self.iteration % c.eval_every == 0:
                self.evaluation.evaluate_and_select(row)
            writer.writerow(row)
            log.flush()
            for key, value in row.items():
                if key not in ("iteration", "total_steps", "phase", "best") and value != "":
                    board.add_scalar(key, float(value), self.total_steps)
            if self.iteration % c.save_every == 0:
                self.save()
            if self.phase == "dagger":
                budget = tc.max_samples is not None and self.dagger.total >= tc.max_samples
                if budget or time.perf_counter() >= dagger_deadline:
                    self._handover()
                    obs, critic = self.env.reset()  # PPO's rollouts start from fresh episodes
                    # the clone as PPO gets it: `--resume` of a copy with `--reseed` branches it
                    checkpoint.save(self, self.out / "handover.pt")
            elif self.phase == "warmup" and self.phase_iterations >= tc.critic_warmup:
                self.phase, self.phase_iterations = "ppo", 0
        bar.close()
        log.close()
        board.close()
        path = self.save()
        chosen = self.evaluation.rerate()
        if chosen is not None and progress:
            print(
                f"best.pt: iteration {chosen['iteration']} ({chosen['source']}), the best of "
                f"{len(self.evaluation.top)} kept evaluations re-rated ({self.out / 'rerate.csv'})"
            )
        done = {"iteration": self.iteration, "total_steps": self.total_steps}
        if c.rollback_window > 0:
            done["rollbacks"] = self.evaluation.rollbacks
        (self.out / "finished.json").write_text(json.dumps(done))  # the budget was spent, not killed
        return path
