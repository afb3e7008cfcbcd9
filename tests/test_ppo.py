"""PPO's update and what a run keeps: the std's and the critic's own learning rates, the actor
weight average, evaluations and the re-rated best.pt, the anchor to labels, the curves."""

import copy
import csv

import numpy as np
import pytest
import torch


def sampled_batch(model, n: int = 256) -> dict[str, torch.Tensor]:
    """A PPO batch of ``n`` random (normalised) observations and actions drawn from ``model``'s
    Gaussian, zero values and returns; the caller sets ``advantages``."""
    obs = torch.randn(n, model.obs_norm.mean.shape[0])
    critic = torch.randn(n, model.critic_norm.mean.shape[0])
    with torch.no_grad():
        dist = model.distribution_normalized(obs)
        actions = dist.sample()
    return dict(
        obs=obs, critic_obs=critic, actions=actions, logp=dist.log_prob(actions).sum(-1),
        mu=dist.mean, sigma=dist.stddev, values=torch.zeros(n, 1), returns=torch.zeros(n, 1),
    )  # fmt: skip


def test_std_learning_rate_moves_the_std_while_the_kl_rate_holds_the_mean():
    """After a hand-over the KL-adaptive rate is ~1e-6; ``std_lr`` lets the action std move
    anyway. Advantages that reward actions near the mean must shrink the std, and only it."""
    from rl.ppo import PPO, ActorCritic, PPOConfig

    torch.manual_seed(0)
    config = PPOConfig(lr=1e-8, min_lr=1e-8, max_lr=1e-8, std_lr=1e-2, init_std=0.3, entropy_coef=0.0)
    model = ActorCritic(4, 5, 2, 1, config)
    ppo = PPO(model, config)
    batch = sampled_batch(model)
    actions, mu, sigma = batch["actions"], batch["mu"], batch["sigma"]
    batch["advantages"] = -((actions - mu) / sigma).pow(2).sum(-1, keepdim=True)  # near the mean: better
    weights = [p.detach().clone() for p in model.actor.parameters()]
    std_before = model.log_std.detach().exp().clone()
    ppo.update(batch)
    std_after = model.log_std.detach().exp()
    assert (std_after < 0.95 * std_before).all()  # 20 Adam steps of 1e-2 on log std: about -18 %
    moved = max(
        float((p.detach() - w).abs().max()) for p, w in zip(model.actor.parameters(), weights, strict=True)
    )
    assert moved < 1e-6


def test_critic_learning_rate_fits_the_values_while_the_kl_rate_holds_the_actor():
    """After a hand-over the KL-adaptive rate (~1e-6) also held the critic, so its warm-up
    barely fitted the cloned policy's returns. With ``critic_lr`` the critic moves at its
    own rate: one update on fixed returns must cut the value loss, the actor stay put."""
    from rl.ppo import PPO, ActorCritic, PPOConfig

    def value_loss_after_update(critic_lr: float) -> tuple[float, float, float]:
        torch.manual_seed(0)
        config = PPOConfig(lr=1e-6, min_lr=1e-6, max_lr=1e-6, critic_lr=critic_lr, init_std=0.3)
        model = ActorCritic(4, 5, 2, 1, config)
        ppo = PPO(model, config)
        batch = sampled_batch(model)
        batch["returns"] = batch["critic_obs"][:, :1] * 0.5 + 1.0  # a value the critic can fit
        batch["values"] = model.value_normalized(batch["critic_obs"]).detach()
        batch["advantages"] = torch.zeros_like(batch["returns"])
        weights = [p.detach().clone() for p in model.actor.parameters()]

        def loss() -> float:
            with torch.no_grad():
                return float(((model.value_normalized(batch["critic_obs"]) - batch["returns"]) ** 2).mean())

        before = loss()
        ppo.update(batch, actor=False)  # the warm-up's update: the value loss alone
        moved = max(
            float((p.detach() - w).abs().max())
            for p, w in zip(model.actor.parameters(), weights, strict=True)
        )
        return before, loss(), moved

    before, shared_rate, _ = value_loss_after_update(0.0)
    _, own_rate, actor_moved = value_loss_after_update(1e-3)
    assert shared_rate > 0.9 * before  # at the KL-adaptive 1e-6 the critic hardly moves
    assert own_rate < 0.5 * before
    assert actor_moved == 0.0  # a critic-only update leaves the actor exactly as it was


def test_actor_weight_average_is_an_ema_and_best_pt_carries_the_winner(tmp_path):
    """``actor_ema``: after each PPO update the average moves by (1 - decay) towards the
    actor; an evaluation rates the average beside the actor (and, with ``eval_dr``, both
    in randomised worlds too, see the next test), and best.pt holds the weights of whichever scored better
    while the run's own actor is left as the optimiser moved it."""
    from rl.train import Runner, TrainConfig

    out = tmp_path / "run"
    config = TrainConfig(
        motion="slow_squat", num_envs=2, steps_per_env=8, max_steps=16, actor_ema=0.75, eval_dr=True
    )
    runner = Runner(config, out)
    runner.train(progress=False)  # one PPO update: the average starts as that actor
    assert runner.ema_actor is not None
    start = [p.detach().clone() for p in runner.ema_actor.parameters()]
    with torch.no_grad():
        for p in runner.model.actor.parameters():
            p.add_(torch.randn_like(p))
    runner.evaluation.update_average()
    for average, begun, actor in zip(
        runner.ema_actor.parameters(), start, runner.model.actor.parameters(), strict=True
    ):
        torch.testing.assert_close(average, 0.75 * begun + 0.25 * actor)
    actor_before = copy_state(runner.model.actor)
    row: dict = {}
    runner.evaluation.evaluate_and_select(row)
    assert {"eval/elr", "eval/E_mpbpe_mm", "eval_ema/elr", "eval_ema/E_mpbpe_mm"} <= set(row)
    for key, value in copy_state(runner.model.actor).items():
        torch.testing.assert_close(value, actor_before[key])  # evaluation swaps weights back
    saved = torch.load(out / "best.pt", weights_only=True)["model"]
    winner = copy_state(runner.ema_actor) if row["best"] == "ema" else actor_before
    loser = actor_before if row["best"] == "ema" else copy_state(runner.ema_actor)
    first = next(iter(winner))
    torch.testing.assert_close(saved[f"actor.{first}"], winner[first])
    assert not torch.allclose(saved[f"actor.{first}"], loser[first])
    # a resumed run takes the average up where it was
    again = Runner(config, out)
    runner.save()
    again.load(out / "model.pt")
    for a, b in zip(again.ema_actor.parameters(), runner.ema_actor.parameters(), strict=True):
        torch.testing.assert_close(a, b)


def test_an_evaluation_goes_to_randomised_worlds_only_when_every_nominal_rollout_finished(tmp_path):
    """A residual that starts as the QP finishes slow_squat on every nominal seed and is then
    also tracked in the bench's randomised worlds for those seeds; the same run with a
    broken actor falls in the nominal world and spends no rollouts on randomised ones."""
    from dataclasses import replace

    from rl.ppo import PPOConfig
    from rl.train import Runner, TrainConfig

    config = TrainConfig(
        motion="slow_squat", num_envs=2, residual=True, eval_seeds=2, eval_dr=True,
        ppo=PPOConfig(zero_action_init=True),
    )  # fmt: skip
    runner = Runner(config, tmp_path / "run")
    row = runner.evaluation.evaluate()
    assert row["eval/elr"] == 1.0
    assert 0.5 < row["eval/elr_dr"] <= 1.0 and row["eval/E_mpbpe_dr_mm"] > 0
    with torch.no_grad():
        runner.model.actor[-1].bias.fill_(3.0)  # 0.75 rad off every joint's target
    row = runner.evaluation.evaluate()
    assert row["eval/elr"] < 1.0 and "eval/elr_dr" not in row
    assert replace(config, eval_dr=None).dr is False  # eval_dr follows dr by default
    assert Runner(replace(config, eval_dr=None), tmp_path / "b").evaluation.randomised is False


def test_best_pt_is_the_kept_evaluation_that_does_best_when_re_rated(tmp_path, monkeypatch):
    """``rerate_top``: the K best periodic evaluations' checkpoints stay in top/ (one pushed
    out is deleted); at the end every kept one is rated again on fresh seeds, always in the
    randomised worlds too, and best.pt becomes the one that holds best there, not the one
    that was luckiest in its own evaluation. A resumed run keeps the candidates up to its
    checkpoint. The rollouts are replaced by designed figures; each checkpoint is told
    apart by a marker in its action std."""
    import dataclasses

    from rl.evaluation import Evaluation
    from rl.train import Runner, TrainConfig

    def row(prefix, elr, error, elr_dr):
        figures = {f"{prefix}elr": elr, f"{prefix}E_mpbpe_mm": error, f"{prefix}E_g_mpbpe_mm": 2 * error}
        return figures | ({f"{prefix}elr_dr": elr_dr, f"{prefix}E_mpbpe_dr_mm": error} if elr_dr else {})

    periodic = {1: (1.0, 30.0, 1.0), 2: (1.0, 25.0, 1.0), 3: (0.6, 40.0, None), 4: (1.0, 20.0, 1.0)}
    rerated = {2: (1.0, 26.0, 1.0), 4: (1.0, 21.0, 0.8)}  # the 20 mm evaluation was lucky

    def measure(self, controller, seeds, prefix, randomised_always):
        marker = round(float(controller.model.log_std.detach()[0]))
        assert randomised_always == (prefix == "rerate/") and len(seeds) == (3 if randomised_always else 1)
        return row(prefix, *(rerated if randomised_always else periodic)[marker])

    monkeypatch.setattr(Evaluation, "measure", measure)
    out = tmp_path / "run"
    config = TrainConfig(
        motion="slow_squat",
        num_envs=1,
        eval_seeds=1,
        dr=True,
        rerate_top=2,
        rerate_seeds=3,
        rerate_soup=False,
    )
    runner = Runner(config, out)

    def best_marker(path):
        return round(float(torch.load(path, weights_only=True)["model"]["log_std"][0]))

    for iteration in periodic:
        runner.iteration = iteration
        with torch.no_grad():
            runner.model.log_std.fill_(float(iteration))
        runner.evaluation.evaluate_and_select({})
        if iteration == 2:
            runner.save()
    assert sorted(p.name for p in (out / "top").glob("*.pt")) == [
        "iteration_000002.pt",
        "iteration_000004.pt",
    ]
    assert best_marker(out / "best.pt") == 4  # the periodic choice
    assert runner.evaluation.rerate()["iteration"] == 2
    assert best_marker(out / "best.pt") == 2
    rows = list(csv.DictReader((out / "rerate.csv").open()))
    assert [(r["iteration"], r["chosen"]) for r in rows] == [("4", ""), ("2", "yes")]
    assert float(rows[0]["eval/E_mpbpe_mm"]) == 20.0 and float(rows[0]["rerate/elr_dr"]) == 0.8
    resumed = Runner(config, out)
    resumed.load(out / "model.pt")  # saved at iteration 2: the iteration-4 candidate came later
    assert [e["iteration"] for e in resumed.evaluation.top] == [2]
    off = Runner(dataclasses.replace(config, rerate_top=0), tmp_path / "off")
    with torch.no_grad():
        off.model.log_std.fill_(1.0)
    off.evaluation.evaluate_and_select({})
    assert not (tmp_path / "off" / "top").exists() and off.evaluation.rerate() is None


def copy_state(module: torch.nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_anchor_pulls_the_actor_to_a_fixed_labelled_set_only_when_asked():
    """``anchor_coef``: PPO's actor loss gains the squared distance to a fixed labelled set
    (DAgger's aggregate). From the same start and the same batch, the update with the anchor
    ends nearer those labels than the plain one, and the plain one is not pulled at all
    (its distance matches an update that never saw the set)."""
    from rl.ppo import PPO, ActorCritic, PPOConfig

    def one_update(anchor_coef: float, with_anchor: bool) -> float:
        torch.manual_seed(0)
        config = PPOConfig(lr=1e-3, min_lr=1e-3, max_lr=1e-3, init_std=0.3)
        model = ActorCritic(4, 5, 2, 1, config)
        ppo = PPO(model, config)
        batch = sampled_batch(model)
        batch["advantages"] = torch.randn(256, 1)
        generator = torch.Generator().manual_seed(1)
        anchor_obs, anchor_labels = torch.randn(512, 4, generator=generator), torch.ones(512, 2)

        def anchor(n):
            return anchor_obs[:n], anchor_labels[:n]

        stats = ppo.update(batch, anchor=anchor if with_anchor else None, anchor_coef=anchor_coef)
        assert (stats["anchor_loss"] > 0) == (with_anchor and anchor_coef > 0)
        with torch.no_grad():
            return float(torch.mean((model.act_deterministic(anchor_obs) - anchor_labels) ** 2))

    plain, anchored = one_update(0.0, True), one_update(10.0, True)
    assert anchored < 0.5 * plain
    assert plain == pytest.approx(one_update(10.0, False), rel=1e-6)


def test_curves_count_the_ppo_stage_evaluations_that_finished(tmp_path, capsys):
    """``kungfubot curves`` prints, per run, how many PPO-stage evaluations finished the clip
    and the best error among those (DAgger's evaluations are not counted)."""
    from rl.curves import main

    log = tmp_path / "progress.csv"
    log.write_text(
        "iteration,total_steps,phase,eval/elr,eval/E_mpbpe_mm,eval/E_g_mpbpe_mm\n"
        "10,100,dagger,1.0,20.0,50.0\n"
        "20,200,ppo,1.0,31.0,60.0\n"
        "30,300,ppo,0.5,25.0,70.0\n"
        "40,400,ppo,1.0,29.5,65.0\n"
    )
    main([str(log), "--out", str(tmp_path / "c.png")])
    assert "PPO stage: 2 of 3 evaluations finished the clip, the best at 29.5 mm" in capsys.readouterr().out


def test_gradient_signal_splits_a_known_signal_from_noise():
    """``benchmarks.ppo_noise.gradient_signal`` on K synthetic batch gradients ``s + n_i``
    with ``|s|^2 = 1`` and ``E|n|^2 = 100`` (PPO's regime on Horse-stance_pose: ~1 % signal)
    recovers both within a few standard errors, its jackknife error is the spread it has over
    repeats, and pure noise reads as no signal."""
    from benchmarks.ppo_noise import gradient_signal

    dim, k = 2000, 200
    generator = torch.Generator().manual_seed(0)
    signal = torch.randn(dim, generator=generator)
    signal /= signal.norm()
    estimates, errors = [], []
    for _ in range(8):
        noise = torch.randn(k, dim, generator=generator) * (10.0 / np.sqrt(dim))
        r = gradient_signal(signal + noise)
        estimates.append(r["signal_sq"])
        errors.append(r["signal_sq_stderr"])
        assert r["noise_sq"] == pytest.approx(100.0, rel=0.03)
        assert r["signal_share"] == pytest.approx(1.0 / 101.0, abs=4 * r["signal_sq_stderr"] / 101.0)
    assert np.mean(estimates) == pytest.approx(1.0, abs=3 * np.mean(errors) / np.sqrt(8))
    assert np.std(estimates) == pytest.approx(np.mean(errors), rel=0.6)
    pure = gradient_signal(torch.randn(k, dim, generator=generator))
    assert abs(pure["signal_sq"]) < 4 * pure["signal_sq_stderr"]
    assert abs(pure["cosine_mean"]) < 0.01


def test_ppo_batch_and_step_flags_reach_the_config():
    """``--ppo-steps-per-env``, ``--gae-lambda`` and ``--desired-kl`` set the fields PPO reads,
    and leave DAgger's iteration length alone."""
    from rl.__main__ import parse_command_line

    argv = ["slow_squat", "--steps", "10", "--steps-per-env", "24", "--ppo-steps-per-env", "48"]
    config, _ = parse_command_line([*argv, "--gae-lambda", "0.8", "--desired-kl", "0.005"])
    assert (config.ppo.lam, config.ppo.desired_kl) == (0.8, 0.005)
    assert (config.steps_per_env, config.ppo_rollout_steps) == (24, 48)
    default, _ = parse_command_line(["slow_squat", "--steps", "10"])
    assert default.ppo_rollout_steps == default.steps_per_env == 96
    assert (default.ppo.lam, default.ppo.desired_kl) == (0.95, 0.01)


def test_the_soup_averages_the_ppo_stage_candidates_and_wins_where_it_rates_best(tmp_path, monkeypatch):
    """``rerate_soup``: top/soup.pt holds the mean of the kept PPO-stage candidates' actor
    weights (a DAgger-stage candidate, and one whose observation normaliser differs, are left
    out; everything but the actor comes from the best member), and it is re-rated beside them:
    best.pt becomes the soup where it holds best. The rollouts are designed figures keyed by
    the actor's last bias, which the soup averages."""
    import dataclasses

    from rl.evaluation import Evaluation
    from rl.train import Runner, TrainConfig

    def row(prefix, elr, error):
        return {
            f"{prefix}elr": elr,
            f"{prefix}E_mpbpe_mm": error,
            f"{prefix}E_g_mpbpe_mm": 2 * error,
            f"{prefix}elr_dr": elr,
            f"{prefix}E_mpbpe_dr_mm": error,
        }

    # marker (the actor's last bias) -> (ELR, E_mpbpe): periodic evaluation, then re-rating
    periodic = {1.0: (1.0, 30.0), 2.0: (1.0, 24.0), 3.0: (1.0, 25.0), 7.0: (1.0, 26.0), 9.0: (1.0, 27.0)}
    rerated = {1.0: (1.0, 31.0), 2.0: (1.0, 25.0), 3.0: (1.0, 26.0), 7.0: (1.0, 27.0), 9.0: (1.0, 28.0)}
    rerated[(2.0 + 3.0 + 7.0) / 3] = (1.0, 22.0)  # the soup of the three PPO candidates

    def marker_of(model):
        return round(float(model.actor[-1].bias.detach()[0]), 6)

    def measure(self, controller, seeds, prefix, randomised_always):
        figures = rerated if randomised_always else periodic
        return row(prefix, *figures[marker_of(controller.model)])

    monkeypatch.setattr(Evaluation, "measure", measure)
    out = tmp_path / "run"
    config = TrainConfig(
        motion="slow_squat", num_envs=1, eval_seeds=1, dr=True, rerate_top=5, rerate_seeds=1, rerate_soup=True
    )
    # (marker, phase, observation normaliser shifted)
    evaluations = [
        (1.0, "dagger", False),
        (2.0, "ppo", False),
        (3.0, "ppo", False),
        (7.0, "ppo", False),
        (9.0, "ppo", True),
    ]

    def trained(config, out):
        runner = Runner(config, out)
        for iteration, (marker, phase, shifted) in enumerate(evaluations, start=1):
            runner.iteration, runner.phase = iteration, phase
            with torch.no_grad():
                runner.model.actor[-1].bias.fill_(marker)
                runner.model.obs_norm.mean.fill_(0.5 if shifted else 0.0)
            runner.evaluation.evaluate_and_select({})
        return runner

    runner = trained(config, out)
    chosen = runner.evaluation.rerate()
    assert chosen["file"] == "soup.pt" and chosen["source"] == "soup of 2 3 4"
    best = torch.load(out / "best.pt", weights_only=True)
    last = f"actor.{len(runner.model.actor) - 1}.bias"
    assert float(best["model"][last][0]) == pytest.approx(4.0)
    assert best["iteration"] == 2 and float(best["model"]["obs_norm.mean"][0]) == 0.0  # the best member's
    rows = list(csv.DictReader((out / "rerate.csv").open()))
    assert [r["chosen"] for r in rows] == ["", "", "", "", "", "yes"]
    # without the switch, or below two PPO-stage candidates, there is no soup
    off = Runner(dataclasses.replace(config, rerate_soup=False), tmp_path / "off")
    off.iteration, off.phase = 1, "ppo"
    with torch.no_grad():
        off.model.actor[-1].bias.fill_(2.0)
    off.evaluation.evaluate_and_select({})
    assert off.evaluation.rerate()["iteration"] == 1 and not (tmp_path / "off" / "top" / "soup.pt").exists()
    assert off.evaluation.write_soup() is None
    # a soup that rates below its best member (29 mm against 25) is best.pt with best_soup (the
    # default) and not without; one that rates below every member (40 mm; the DAgger clone's 31)
    # is passed over either way
    for soup_error, best_soup, expected in (
        (29.0, False, "iteration_000002.pt"),
        (29.0, True, "soup.pt"),
        (40.0, True, "iteration_000002.pt"),
    ):
        rerated[4.0] = (1.0, soup_error)
        folder = tmp_path / f"soup_{soup_error:.0f}_{best_soup}"
        run = trained(dataclasses.replace(config, best_soup=best_soup), folder)
        assert run.evaluation.rerate()["file"] == expected
        rows = list(csv.DictReader((folder / "rerate.csv").open()))
        assert rows[-1]["source"] == "soup of 2 3 4" and float(rows[-1]["rerate/E_mpbpe_mm"]) == soup_error
        assert (rows[-1]["chosen"] == "yes") == (expected == "soup.pt")


def test_a_wider_soup_keeps_its_members_beside_the_rerated_ones_and_the_soup_command_averages_files(
    tmp_path, monkeypatch, capsys
):
    """``soup_top`` K': top/ keeps the K' best evaluations, the soup averages all of them, and
    the re-rating still rates only the ``rerate_top`` best members (and the soup). ``python -m
    rl soup`` averages checkpoint files the same way and refuses actors that see different
    inputs, naming the file and the field."""
    from rl.__main__ import main as rl_main
    from rl.evaluation import Evaluation
    from rl.policy import CheckpointError, soup_policy
    from rl.train import Runner, TrainConfig

    errors = {2.0: 24.0, 3.0: 25.0, 7.0: 26.0, 9.0: 27.0, 5.25: 23.0}  # marker -> E_mpbpe

    def measure(self, controller, seeds, prefix, randomised_always):
        marker = round(float(controller.model.actor[-1].bias.detach()[0]), 6)
        error = errors[marker] + (1.0 if randomised_always else 0.0)
        return {
            f"{prefix}elr": 1.0,
            f"{prefix}E_mpbpe_mm": error,
            f"{prefix}E_g_mpbpe_mm": 2 * error,
            f"{prefix}elr_dr": 1.0,
            f"{prefix}E_mpbpe_dr_mm": error,
        }

    monkeypatch.setattr(Evaluation, "measure", measure)
    config = TrainConfig(
        motion="slow_squat", num_envs=1, eval_seeds=1, dr=True, rerate_top=2, rerate_seeds=1, soup_top=4
    )
    runner = Runner(config, tmp_path / "run")
    for iteration, marker in enumerate((2.0, 3.0, 7.0, 9.0), start=1):
        runner.iteration, runner.phase = iteration, "ppo"
        with torch.no_grad():
            runner.model.actor[-1].bias.fill_(marker)
        runner.evaluation.evaluate_and_select({})
    top = tmp_path / "run" / "top"
    assert [e["iteration"] for e in runner.evaluation.top] == [1, 2, 3, 4]
    chosen = runner.evaluation.rerate()
    assert chosen["source"] == "soup of 1 2 3 4"
    rows = list(csv.DictReader((tmp_path / "run" / "rerate.csv").open()))
    assert [r["source"] for r in rows] == ["actor", "actor", "soup of 1 2 3 4"]

    # the command: the mean of the files' actors; the first file's everything else
    out = tmp_path / "soup.pt"
    files = [str(top / f"iteration_{i:06d}.pt") for i in (1, 2, 4)]
    assert rl_main(["soup", *files, "--out", str(out)]) == 0
    soup = torch.load(out, weights_only=True)
    last = f"actor.{len(runner.model.actor) - 1}.bias"
    assert float(soup["model"][last][0]) == pytest.approx((2.0 + 3.0 + 9.0) / 3)
    assert soup["iteration"] == 1 and "optimizer" not in soup
    first = torch.load(files[0], weights_only=True)
    for key, value in first["model"].items():
        if not key.startswith("actor."):
            assert torch.equal(soup["model"][key], value), key
    shifted = torch.load(files[1], weights_only=True)
    shifted["model"]["obs_norm.mean"] += 0.5
    torch.save(shifted, tmp_path / "shifted.pt")
    with pytest.raises(CheckpointError, match=r"shifted\.pt: field 'model\.obs_norm\.mean' differs"):
        soup_policy([files[0], tmp_path / "shifted.pt"], tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="two checkpoints or more"):
        soup_policy([files[0]], tmp_path / "bad.pt")
    # after the fact from a run's kept evaluations: the best K of top/index.json
    assert rl_main(["soup", str(tmp_path / "run"), "--top", "3", "--out", str(tmp_path / "soup3.pt")]) == 0
    soup3 = torch.load(tmp_path / "soup3.pt", weights_only=True)
    assert float(soup3["model"][last][0]) == pytest.approx((2.0 + 3.0 + 7.0) / 3)
    # on the command line: a one-line error naming the file, exit status 2, no traceback
    (tmp_path / "notes.pt").write_text("not a checkpoint")
    for bad, says in (
        (tmp_path / "missing.pt", "no such checkpoint file"),
        (tmp_path / "notes.pt", "no pickled code runs"),
    ):
        with pytest.raises(SystemExit) as exited:
            rl_main(["soup", files[0], str(bad), "--out", str(tmp_path / "bad.pt")])
        assert exited.value.code == 2
        message = capsys.readouterr().err
        assert message.startswith("python -m rl soup: error:") and bad.name in message and says in message
    assert not (tmp_path / "bad.pt").exists()


def test_the_kl_target_falls_geometrically_over_the_budgets_end_and_the_update_follows_it(tmp_path):
    """``--desired-kl-final``: the target holds until ``--kl-anneal-from`` of the budget, then falls
    geometrically to the final value; a run logs the target each PPO update used and leaves
    the recorded config's starting target alone (a resume anneals from it again)."""
    from rl.__main__ import parse_command_line
    from rl.ppo import annealed_kl
    from rl.train import Runner, TrainConfig

    assert annealed_kl(0.01, 0.001, 0.3, 0.5) == 0.01
    assert annealed_kl(0.01, 0.001, 0.75, 0.5) == pytest.approx(0.01 * 0.1**0.5)
    assert annealed_kl(0.01, 0.001, 1.0, 0.5) == pytest.approx(0.001)
    assert annealed_kl(0.01, 0.0, 0.9, 0.5) == 0.01  # off
    config, _ = parse_command_line(["slow_squat", "--steps", "64", "--desired-kl-final", "0.002"])
    assert (config.desired_kl_final, config.kl_anneal_from) == (0.002, 0.5)
    with pytest.raises(SystemExit):
        parse_command_line(["slow_squat", "--steps", "64", "--kl-anneal-from", "1.0"])

    config = TrainConfig(
        motion="slow_squat",
        num_envs=2,
        steps_per_env=8,
        max_steps=64,
        desired_kl_final=0.001,
        kl_anneal_from=0.25,
    )
    runner = Runner(config, tmp_path / "run")
    runner.train(progress=False)
    rows = list(csv.DictReader((tmp_path / "run" / "progress.csv").open()))
    # the fraction is the samples before each update: 0, 16, 32, 48 of 64
    expected = [0.01, 0.01, 0.01 * 0.1 ** (1 / 3), 0.01 * 0.1 ** (2 / 3)]
    assert [float(r["desired_kl"]) for r in rows] == pytest.approx(expected)
    assert runner.ppo.config.desired_kl == pytest.approx(expected[-1])
    assert runner.config.ppo.desired_kl == 0.01  # the recorded config keeps the starting target


def test_a_run_that_lost_the_clip_rolls_back_to_its_best_kept_ppo_candidate(tmp_path, monkeypatch):
    """``rollback_window`` W: where none (``rollback_share`` 0) of the last W PPO-stage
    evaluations finished, the model, action std, optimiser state and learning rate become the
    best kept PPO-stage candidate's that finished (not a better DAgger-stage one, not a later,
    worse one), while the curricula and counters go on; the window then starts afresh. The
    rollouts are designed figures keyed by the actor's last bias."""
    import dataclasses

    from rl.evaluation import Evaluation
    from rl.train import Runner, TrainConfig

    # marker -> (nominal ELR, E_mpbpe)
    figures = {1.0: (1.0, 20.0), 2.0: (1.0, 25.0), 3.0: (1.0, 24.0), 5.0: (1.0, 30.0)}

    def measure(self, controller, seeds, prefix, randomised_always):
        marker = round(float(controller.model.actor[-1].bias.detach()[0]), 6)
        elr, error = figures.get(marker, (0.4, 60.0))
        return {f"{prefix}elr": elr, f"{prefix}E_mpbpe_mm": error, f"{prefix}E_g_mpbpe_mm": 2 * error}

    monkeypatch.setattr(Evaluation, "measure", measure)
    config = TrainConfig(
        motion="slow_squat", num_envs=1, eval_seeds=1, dr=False, rerate_top=3, rerate_seeds=1,
        rollback_window=4, rollback_share=0.0,
    )  # fmt: skip
    runner = Runner(config, tmp_path / "run")
    assert "rollback" in runner.evaluation.columns()
    model, ppo = runner.model, runner.ppo
    saved = {}

    def evaluate(iteration: int, marker: float, phase: str = "ppo") -> dict:
        runner.iteration, runner.phase = iteration, phase
        for p in model.parameters():  # one optimiser step on a made-up gradient: state to restore
            p.grad = torch.full_like(p, 1e-3 * iteration)
        ppo.optimizer.step()
        with torch.no_grad():  # after the step, which moved every weight: the marker is evaluated
            model.actor[-1].bias.fill_(marker)
            model.log_std.fill_(-marker)
        ppo.lr = 1e-4 * iteration
        saved[iteration] = copy.deepcopy(ppo.optimizer.state_dict()["state"])
        row = {}
        runner.evaluation.evaluate_and_select(row)
        return row

    evaluate(1, 1.0, phase="dagger")  # the best figures, but the clone: never rolled back to
    evaluate(2, 2.0)
    evaluate(3, 3.0)  # the best PPO-stage candidate
    for iteration, marker in ((4, 11.0), (5, 5.0), (6, 12.0), (7, 13.0), (8, 14.0)):
        assert "rollback" not in evaluate(iteration, marker)  # a finish (5) in every window of 4
    runner.env.curricula.alpha = 0.7
    row = evaluate(9, 15.0)
    assert row["rollback"] == 3 and runner.evaluation.rollbacks == 1
    assert float(model.actor[-1].bias[0].detach()) == 3.0 and float(model.log_std[0].detach()) == -3.0
    assert ppo.lr == pytest.approx(3e-4)
    restored = ppo.optimizer.state_dict()["state"]
    for key, state in saved[3].items():
        assert torch.equal(restored[key]["exp_avg"], state["exp_avg"])
        assert not torch.equal(saved[9][key]["exp_avg"], state["exp_avg"])
    assert runner.env.curricula.alpha == 0.7 and runner.iteration == 9  # what goes on
    # the window starts afresh: three more lost evaluations are not enough, the fourth is
    assert all("rollback" not in evaluate(i, 20.0 + i) for i in (10, 11, 12))
    assert evaluate(13, 33.0)["rollback"] == 3 and runner.evaluation.rollbacks == 2

    # nothing from PPO that finished: no rollback (the DAgger clone's candidate is not one)
    clone_only = Runner(config, tmp_path / "clone_only")
    runner, model, ppo = clone_only, clone_only.model, clone_only.ppo
    evaluate(1, 1.0, phase="dagger")
    assert all("rollback" not in evaluate(i, 40.0 + i) for i in range(2, 8))
    # off: no column, no rollback
    runner = Runner(dataclasses.replace(config, rollback_window=0), tmp_path / "off")
    model, ppo = runner.model, runner.ppo
    assert "rollback" not in runner.evaluation.columns()
    evaluate(1, 3.0)
    assert all("rollback" not in evaluate(i, 50.0 + i) for i in range(2, 8))


def test_rollback_flags_reach_the_config_and_bad_values_are_refused():
    from rl.__main__ import parse_command_line

    config, _ = parse_command_line(
        ["slow_squat", "--steps", "10", "--rollback-window", "40", "--rollback-share", "0.1"]
    )
    assert (config.rollback_window, config.rollback_share) == (40, 0.1)
    default, _ = parse_command_line(["slow_squat", "--steps", "10"])
    assert default.rollback_window == 0
    for bad in (["--rollback-window", "-1"], ["--rollback-share", "1.0"]):
        with pytest.raises(SystemExit):
            parse_command_line(["slow_squat", "--steps", "10", *bad])


def test_a_bf16_critic_fits_the_values_as_the_float32_one_and_leaves_the_actor_in_float32():
    """``PPOConfig.critic_bf16``: at Table 8 sizes the critic's heads under bfloat16 autocast
    are the float32 ones to within bf16's rounding, come back as float32, and critic-only PPO
    updates from the same start fit a smooth value target as far as float32's do; the actor's
    distribution (the PPO ratio's) stays float32."""
    from rl.ppo import PPO, ActorCritic, PPOConfig

    torch.manual_seed(0)
    n, obs_dim, critic_dim, heads = 512, 64, 96, 21
    critic_obs = torch.randn(n, critic_dim)
    mixing = torch.randn(critic_dim, heads) / critic_dim**0.5
    returns = torch.sin(2.0 * critic_obs @ mixing)  # a smooth target per head
    start = ActorCritic(obs_dim, critic_dim, 23, heads, PPOConfig())
    fits = {}
    for bf16 in (False, True):
        model = copy.deepcopy(start)
        ppo = PPO(model, PPOConfig(critic_bf16=bf16, lr=1e-3))
        values = ppo.values(critic_obs)
        assert values.dtype == torch.float32
        if bf16:
            reference = start.value_normalized(critic_obs).detach()
            scale = float(reference.abs().max())
            assert float((values.detach() - reference).abs().max()) < 0.02 * scale
            assert float((values.detach() - reference).abs().max()) > 0.0  # it did run in bf16
        obs = torch.randn(n, obs_dim)
        with torch.no_grad():
            dist = model.distribution_normalized(obs)
            actions = dist.sample()
        assert dist.mean.dtype == torch.float32
        losses = []
        for _ in range(12):
            with torch.no_grad():
                current = ppo.values(critic_obs)
            losses.append(float(((current - returns) ** 2).sum(-1).mean()))
            batch = {
                "obs": obs, "critic_obs": critic_obs, "actions": actions,
                "logp": dist.log_prob(actions).sum(-1), "values": current, "returns": returns,
                "advantages": torch.randn(n, heads), "mu": dist.mean, "sigma": dist.stddev,
            }  # fmt: skip
            ppo.update(batch, actor=False)
        fits[bf16] = losses
    assert fits[False][-1] < 0.3 * fits[False][0]  # the target is learnable in this many steps
    assert fits[True][-1] < 1.15 * fits[False][-1]
