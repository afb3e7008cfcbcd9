"""``python -m rl train ...`` (= ``kungfubot train``), ``python -m rl export RUN --out FILE.pt``
``python -m rl export-onnx RUN --out FILE.onnx`` (FILE.json gets the observation layout) and
``python -m rl soup A.pt B.pt ... --out FILE.pt`` (the actors' weights averaged)."""

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

import torch

from rl import rewards as R
from rl.env import BACKENDS
from rl.spaces import ACTOR_OBS
from rl.train import Runner, TrainConfig
from robot.config_flags import ConfigFlags

# what `--teacher qp` implies, flag by flag, unless the command line gives the flag itself
# (the recipe of the committed teacher runs, docs/teacher.md; without --teacher the
# defaults are PBHC's, TrainConfig's own)
TEACHER_RECIPE = {"--envs": 16, "--eval-every": 5, "--teacher-minutes": 12.0, "--body-frame": "root-xy"}


def parse_command_line(argv: list[str] | None = None) -> tuple[TrainConfig, argparse.Namespace]:
    """``kungfubot train``'s flags as a ``TrainConfig`` (and the parsed arguments); every
    default is ``TrainConfig``'s."""
    parser = argparse.ArgumentParser(
        prog="kungfubot train",
        description="Train a tracking policy in MuJoCo with PBHC's PPO: from scratch, as a residual over "
        "the QP (--residual), or from the QP as a teacher (--teacher qp: DAgger, then PPO).",
    )
    parser.add_argument("motion")
    flags = ConfigFlags(parser, TrainConfig())
    flags.add("--residual", "residual", help="learn a residual on top of the QP controller")
    flags.add("--envs", "num_envs")
    flags.add("--steps-per-env", "steps_per_env", help="transitions per env per PPO update")
    flags.add(
        "--ppo-steps-per-env",
        "ppo_steps_per_env",
        help="transitions per env per PPO update (0: --steps-per-env); with --teacher, DAgger's iterations "
        "keep --steps-per-env (its regression steps are per iteration)",
    )
    flags.add("--minutes", "minutes")
    flags.add("--steps", "max_steps")
    parser.add_argument("--out", type=Path, default=Path("runs/train"))
    parser.add_argument("--resume", type=Path, help="a previous --out folder to continue")
    parser.add_argument(
        "--reseed",
        type=int,
        help="with --resume: new random streams from this seed (a copy of a run folder with its "
        "handover.pt as model.pt, resumed with another seed, is a second PPO branch of the same clone)",
    )
    parser.add_argument(
        "--dr",
        action=argparse.BooleanOptionalAction,
        help="domain randomisation, resampled at every episode start (default: on with --teacher, "
        "off otherwise; docs/teacher.md)",
    )
    flags.add("--pushes", "pushes", help="with --dr: random pushes of 0.1 m/s every 5-10 s")
    flags.add(
        "--body-frame",
        "body_pos_frame",
        choices=R.BODY_POS_FRAMES,
        help="frame of the body-position rewards: PBHC's world frame, relative to the root (as E_mpbpe), or "
        "mixed (the body relative to the root, the feet in the world), or root-xy (relative to the root over the "
        "floor, heights in the world)",
    )
    flags.add(
        "--sigma",
        "sigma",
        choices=R.SIGMA_SETTINGS,
        help="tracking factors: PBHC's adaptive sigma, or one of the fixed settings of the ablation "
        "(coarse: PBHC's initial sigmas; medium, upper, lower: assets/sigma.toml)",
    )
    flags.add(
        "--reward-off",
        "reward_off",
        nargs="+",
        choices=R.TERM_NAMES,
        metavar="TERM",
        help="reward terms weighted 0 (an ablation, e.g. contact_mask)",
    )
    flags.add(
        "--alpha-max",
        "penalty_alpha_max",
        help="ceiling of PBHC's penalty curriculum alpha (it starts at 0.1 and rises while episodes are long; "
        "0.1 holds the penalties at their initial scale)",
    )
    flags.add(
        "--teacher",
        "teacher",
        choices=["qp"],
        help="DAgger from the QP controller first (--teacher-minutes), then PBHC's PPO from the clone",
    )
    parser.add_argument(
        "--actor-obs",
        choices=ACTOR_OBS,
        help="actor observation: PBHC's proprioception + phase, or with the reference added "
        "(default: reference with --teacher, pbhc otherwise)",
    )
    flags.add(
        "--teacher-motion",
        "teacher_motion",
        help="the motion the QP teacher tracks (e.g. `motion optimize`'s version of MOTION); "
        "the policy is still observed and rewarded against MOTION",
    )
    flags.add("--teacher-minutes", "teacher_config.minutes", help="wall time of DAgger")
    flags.add("--teacher-samples", "teacher_config.max_samples", help="or a label budget for DAgger")
    flags.add(
        "--mix-samples",
        "teacher_config.mix_samples",
        help="labels over which the teacher's share falls 1 -> 0",
    )
    flags.add(
        "--min-share",
        "teacher_config.min_share",
        help="the teacher's share of DAgger's actions after --mix-samples",
    )
    flags.add("--critic-warmup", "teacher_config.critic_warmup", help="critic-only PPO iterations")
    flags.add("--ppo-std", "teacher_config.ppo_std", help="action std when PPO takes over")
    flags.add(
        "--std-lr",
        "ppo.std_lr",
        help="the action std's own learning rate (0: it moves with the KL-adaptive rate, as rsl_rl)",
    )
    flags.add(
        "--ppo-epochs",
        "ppo.epochs",
        help="passes over each batch per PPO update (PBHC, rsl_rl: 5); the update is compute-bound "
        "here, so fewer passes buy more samples an hour (docs/teacher.md)",
    )
    flags.add("--ppo-minibatches", "ppo.minibatches", help="mini-batches per pass (PBHC, rsl_rl: 4)")
    flags.add(
        "--gae-lambda",
        "ppo.lam",
        help="GAE's lambda (PBHC, rsl_rl: 0.95); lower trades variance for the critic's bias "
        "(python -m benchmarks.ppo_noise measures the gradient's signal share, docs/teacher.md)",
    )
    flags.add(
        "--desired-kl",
        "ppo.desired_kl",
        help="the KL from the collecting policy that the adaptive learning rate holds each update to "
        "(PBHC, rsl_rl: 0.01)",
    )
    flags.add(
        "--desired-kl-final",
        "desired_kl_final",
        help="the KL target falls geometrically from --desired-kl to this over the budget's end, from "
        "--kl-anneal-from on (0: --desired-kl throughout); a smaller step late lowers the spread of "
        "PPO's mostly-noise updates (docs/teacher.md)",
    )
    flags.add(
        "--kl-anneal-from",
        "kl_anneal_from",
        help="the fraction of the budget (wall time with --minutes, else --steps) where the KL target "
        "starts to fall",
    )
    flags.add(
        "--critic-lr",
        "ppo.critic_lr",
        help="the critic's own learning rate (0: it moves with the KL-adaptive rate, as rsl_rl)",
    )
    flags.add(
        "--critic-bf16",
        "ppo.critic_bf16",
        help="the PPO update's critic passes in bfloat16 (autocast; weights, Adam and loss in float32): "
        "faster on CPUs with AVX512-BF16 (docs/performance.md)",
    )
    flags.add(
        "--bc-coef",
        "teacher_config.bc_coef",
        help="after DAgger, keep the QP labelling and add this times the squared distance to its labels "
        "to PPO's actor loss (kickstarting; 0: plain PPO)",
    )
    flags.add(
        "--anchor-coef",
        "teacher_config.anchor_coef",
        help="after DAgger, add this times the squared distance to the labels of DAgger's aggregate (as "
        "DAgger left it; no new labels) to PPO's actor loss (0: plain PPO)",
    )
    flags.add("--explore-std", "teacher_config.explore_std", help="noise on DAgger's executed actions (DART)")
    flags.add("--eval-every", "eval_every", help="iterations between evaluations (0: none)")
    flags.add(
        "--eval-seeds", "eval_seeds", help="rollouts per evaluation (noise seeds), nominal and randomised"
    )
    parser.add_argument(
        "--eval-dr",
        action=argparse.BooleanOptionalAction,
        help="evaluations that finish every nominal rollout also run in randomised worlds; best.pt must "
        "hold there too (default: as --dr)",
    )
    flags.add(
        "--actor-ema",
        "actor_ema",
        help="decay per PPO iteration of an average of the actor's weights, evaluated beside the actor; "
        "best.pt takes whichever scores better (0: off)",
    )
    flags.add(
        "--rerate-top",
        "rerate_top",
        help="evaluations whose checkpoints are kept (top/) and re-rated at the end of the budget; "
        "best.pt is the one that does best there (0: best.pt is the best periodic evaluation)",
    )
    flags.add(
        "--rerate-seeds",
        "rerate_seeds",
        help="noise seeds (and as many randomised worlds) of the final re-rating, none of the bench's",
    )
    flags.add(
        "--rerate-soup",
        "rerate_soup",
        help="also re-rate the average of the kept PPO-stage candidates' actor weights (top/soup.pt); "
        "best.pt may be that average (on by default; --no-rerate-soup: members only)",
    )
    flags.add(
        "--soup-top",
        "soup_top",
        help="with --rerate-soup: the soup averages the best K evaluations' PPO-stage actors, kept in top/ "
        "(0: the --rerate-top re-rated ones; the re-rating still rates --rerate-top members)",
    )
    flags.add(
        "--best-soup",
        "best_soup",
        help="with --rerate-soup: best.pt is the soup unless it rates below every member at the re-rating "
        "(on by default; --no-best-soup: the soup competes with its members there)",
    )
    flags.add(
        "--best-from-ppo",
        "best_from_ppo",
        help="with --teacher: best.pt only from evaluations after the hand-over to PPO (reward ablations: "
        "the DAgger clone never met the reward)",
    )
    flags.add(
        "--rollback-window",
        "rollback_window",
        help="PPO-stage evaluations watched for a lost clip: where at most --rollback-share of the last N "
        "finished it, the model and optimiser go back to the best kept candidate that did (top/); the "
        "curricula go on (0: off)",
    )
    flags.add(
        "--rollback-share",
        "rollback_share",
        help="with --rollback-window: the largest share of finished evaluations in the window that still "
        "rolls back",
    )
    flags.add(
        "--adaptive-sampling",
        "adaptive_sampling",
        help="BeyondMimic's adaptive sampling: episodes start more often in the seconds of the clip where "
        "they fail (off: PBHC's uniform reference state initialisation)",
    )
    flags.add("--workers", "workers", help="env worker processes (the QP labels run in them too)")
    flags.add(
        "--backend",
        "backend",
        choices=BACKENDS,
        help="the worlds' physics: MuJoCo on the host, or MuJoCo Warp on --device (the gpu extra; "
        "position control: not with --residual)",
    )
    flags.add("--device", "device", help="with --backend warp: the warp device (cpu, cuda, cuda:1)")
    flags.add("--seed", "seed")
    parser.add_argument(
        "--threads",
        type=int,
        help="torch threads (default: 1, one training per core; with --workers, every core: the "
        "update runs while the workers wait)",
    )
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if args.teacher:  # the recipe as the defaults: a flag given, in any spelling argparse takes, wins
        parser.set_defaults(
            **{flag.lstrip("-").replace("-", "_"): value for flag, value in TEACHER_RECIPE.items()}
        )
        args = parser.parse_args(argv)
    if args.reseed is not None and args.resume is None:
        parser.error("--reseed needs --resume (it gives a resumed run new random streams)")
    if args.minutes is None and args.steps is None:
        parser.error("give --minutes or --steps")
    if args.teacher and args.residual:
        parser.error("--teacher trains a plain policy; it cannot be combined with --residual")
    if args.backend == "warp" and args.residual:
        parser.error("--backend warp runs position control only; a residual steps the QP's commands")
    if args.backend == "warp" and args.teacher and args.resume is None:
        parser.error(
            "--backend warp runs PBHC's PPO on the device and the QP teacher runs on the host: run DAgger "
            "with the default backend, then --resume a copy of the run folder with its handover.pt as "
            "model.pt and --backend warp (docs/performance.md)"
        )
    if args.backend == "warp" and (args.workers or 1) > 1:
        parser.error("--backend warp batches every world on one device; it takes no --workers")
    if args.backend != "warp" and args.device not in (None, "cpu"):
        parser.error(f"--device {args.device} needs --backend warp")
    built = flags.build(args)
    for flag, value, least in (
        ("--envs", built.num_envs, 1),
        ("--steps-per-env", built.steps_per_env, 1),
        ("--ppo-steps-per-env", built.ppo_steps_per_env, 0),
        ("--workers", built.workers, 1),
        ("--eval-every", built.eval_every, 0),
        ("--eval-seeds", built.eval_seeds, 1),
        ("--rerate-top", built.rerate_top, 0),
        ("--rerate-seeds", built.rerate_seeds, 1),
        ("--soup-top", built.soup_top, 0),
        ("--rollback-window", built.rollback_window, 0),
        ("--threads", args.threads, 1),
    ):
        if value is not None and value < least:
            parser.error(f"{flag} {value}: at least {least}")
    if not 0.0 <= built.kl_anneal_from < 1.0:
        parser.error(f"--kl-anneal-from {built.kl_anneal_from}: a fraction of the budget in [0, 1)")
    if not 0.0 <= built.rollback_share < 1.0:
        parser.error(f"--rollback-share {built.rollback_share}: a fraction in [0, 1)")
    if built.desired_kl_final < 0:
        parser.error(f"--desired-kl-final {built.desired_kl_final}: at least 0 (0: off)")
    for flag, value in (("--minutes", built.minutes), ("--steps", built.max_steps)):
        if value is not None and not value > 0:
            parser.error(f"{flag} {value}: must be positive")
    config = replace(
        built,
        motion=args.motion,
        reward_off=tuple(built.reward_off),
        dr=bool(args.teacher) if args.dr is None else args.dr,
        eval_dr=args.eval_dr,
        actor_obs=args.actor_obs or ("reference" if args.teacher else "pbhc"),
        ppo=replace(built.ppo, zero_action_init=args.residual),  # a residual starts as the QP itself
    )
    return config, args


def train_main(argv: list[str] | None = None) -> int:
    """``kungfubot train``."""
    config, args = parse_command_line(argv)
    torch.set_num_threads(args.threads or (1 if args.workers <= 1 else os.cpu_count() or 1))
    out = args.resume or args.out
    runner = Runner(config, out)
    if args.resume:
        runner.load(args.resume / "model.pt")
        print(f"resumed {args.resume}: iteration {runner.iteration}, {runner.total_steps} steps")
        if args.reseed is not None:
            from rl.checkpoint import reseed

            reseed(runner, args.reseed)
            print(f"reseeded: random streams of seed {args.reseed}")
    with (out / "command.txt").open("a") as f:  # every command that contributed to this run
        f.write("kungfubot train " + " ".join(argv if argv is not None else sys.argv[1:]) + "\n")
    try:
        path = runner.train()
    finally:
        runner.close()
    print(
        f"wrote {path} ({runner.total_steps} steps, {runner.iteration} iterations), curve {out / 'progress.csv'}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["export"], ["export-onnx"]):
        from rl.policy import CheckpointError, export_onnx, export_policy

        export = export_onnx if argv[0] == "export-onnx" else export_policy
        parser = argparse.ArgumentParser(prog=f"python -m rl {argv[0]}")
        parser.add_argument("run", help="a kungfubot train output folder or model.pt")
        parser.add_argument("--out", required=True, help="the exported file")
        args = parser.parse_args(argv[1:])
        try:
            print(f"wrote {export(args.run, args.out)}")
        except (CheckpointError, FileNotFoundError) as error:
            parser.exit(2, f"python -m rl {argv[0]}: error: {error}\n")
        return 0
    if argv[:1] == ["soup"]:
        from rl.policy import CheckpointError, save_soup, soup_policy

        parser = argparse.ArgumentParser(
            prog="python -m rl soup",
            description="A model soup: the checkpoints' actor weights averaged (they must share the "
            "observation normaliser: points of one run's PPO stage), the first one's critic and records kept.",
        )
        parser.add_argument("checkpoints", nargs="+", help="checkpoints (or run folders: their model.pt)")
        parser.add_argument(
            "--top",
            type=int,
            help="with one run folder: its K best kept evaluations (top/index.json) that share the best "
            "one's observation normaliser",
        )
        parser.add_argument("--out", required=True, help="the soup, a slim checkpoint that rl: loads")
        args = parser.parse_args(argv[1:])
        if args.top is not None and (len(args.checkpoints) != 1 or args.top < 2):
            parser.error("--top K takes one run folder and K >= 2")
        try:
            if args.top is None:
                print(f"wrote {soup_policy(args.checkpoints, args.out)}")
            else:
                from rl.evaluation import kept_soup_members

                members = kept_soup_members(args.checkpoints[0], args.top)
                print("members: " + " ".join(path.name for path, _ in members))
                print(f"wrote {save_soup([(str(path), c) for path, c in members], args.out)}")
        except (CheckpointError, FileNotFoundError) as error:
            parser.exit(2, f"python -m rl soup: error: {error}\n")
        return 0
    if argv[:1] == ["train"]:
        argv = argv[1:]
    return train_main(argv)


if __name__ == "__main__":
    sys.exit(main())
