"""PPO and recurrent PPO for plume tracing, in one flat TorchRL script (the ``ppo`` and ``lstm_ppo`` recipes).

Read it top to bottom, like CleanRL's or TorchRL's sota scripts: seeds → env → networks → loss → collector →
(resume) → training loop → final policy file, evaluation and learning curve. Every building block comes from
``plume_rl``; this file only wires them together.

Usage::

    from plume_rl.training.recipe import load_recipe
    from plume_rl.runs import create_run_dir, save_config

    cfg = load_recipe("ppo", ["scenario=steady"])
    run_dir = create_run_dir(cfg.name)
    save_config(run_dir, cfg)
    summary = main(cfg, run_dir)            # main(cfg, run_dir, resume=True) continues from the last checkpoint

The run folder gets ``checkpoints/``, ``metrics.csv``, ``episodes.csv``, ``policy.pt``, ``eval/`` and
``learning_curve.png`` (see :mod:`plume_rl.runs`). On resume, a ``policy.pt`` / ``eval/`` left by an earlier finish
is moved aside to ``policy-step-<N>.pt`` / ``eval-step-<N>/`` (nothing is overwritten).
"""

from __future__ import annotations

import math
import pathlib
import time

import torch
from torchrl.modules import set_recurrent_mode

from plume_rl.runs import Checkpointer, MetricLogger, ProgressBar, finished_episodes
from plume_rl.training.blocks import anneal_learning_rates, expert_data, ppo_networks, seed_everything, stored_keys
from plume_rl.training.cloning import BehaviourCloning
from plume_rl.training.collection import WorkerEnv, make_collector, merged_batches
from plume_rl.training.finals import BestByValidation, final_actors, save_and_evaluate, set_aside_finals
from plume_rl.training.losses import ppo_loss
from plume_rl.training.recipe import RecipeConfig
from plume_rl.viz.figures import plot_learning_curve


def main(cfg: RecipeConfig, run_dir: pathlib.Path, *, resume: bool = False) -> dict:  # noqa: C901 (one flat script)
    """Trains PPO (``cfg.algorithm`` ``ppo``) or recurrent PPO (``lstm_ppo``) into ``run_dir``.

    Args:
        cfg: The recipe (:func:`plume_rl.training.recipe.load_recipe`).
        run_dir: The run folder (:func:`plume_rl.runs.create_run_dir`).
        resume: Continue from the last checkpoint in ``run_dir`` (networks, optimiser, counters, RNG states).

    Returns:
        The final evaluation's summary (:attr:`plume_rl.evaluation.EvaluationReport.summary`).
    """
    run_dir = pathlib.Path(run_dir)
    if cfg.algorithm not in ("ppo", "lstm_ppo"):
        raise ValueError(f"train_ppo.py trains the ppo / lstm_ppo recipes, not {cfg.algorithm!r}")

    # ---- seeds: random, numpy and torch; training seeds lie below the evaluation seeds ------------------------
    seed = seed_everything(cfg.seed)
    start_time = time.perf_counter()

    # ---- env: base env (own generator), standard observation stack, LSTM primers when recurrent ------------
    env_recipe = WorkerEnv(
        cfg.env.training_scenario(cfg.scenario),  # env.scenarios: one block of vehicles per scenario
        cfg.env.num_envs,
        seed=seed,
        device=cfg.device,
        history=cfg.env.history,
        window=cfg.env.window,
        extra_features=cfg.env.extra_features,
        overrides=cfg.env.training_overrides(),
    )  # picklable: each collector worker builds its own copy of it
    env = env_recipe.build()
    base_env = env.base_env
    dt = base_env.scenario.dt

    # ---- networks: Gaussian actor and value (LSTMs with their primers when recurrent), on the observation and the
    # window of (o, a) pairs when env.history > 0 ------------------------------------------------------------------
    actor, value, builder, actor_kwargs = ppo_networks(
        env,
        recurrent=cfg.recurrent,
        hidden=list(cfg.model.hidden),
        lstm_hidden=cfg.model.lstm_hidden,
        actor_layers=cfg.model.actor_layers,
        critic_layers=cfg.model.critic_layers,
        frame=cfg.model.frame,
        shortcut=cfg.model.shortcut,
        device=cfg.device,
    )

    # ---- loss, GAE, one Adam with a learning rate per network --------------------------------------------------
    loss_module, gae = ppo_loss(
        actor,
        value,
        gamma=cfg.optim.gamma,
        lmbda=cfg.optim.gae_lambda,
        clip_epsilon=cfg.optim.clip_epsilon,
        entropy_coef=cfg.optim.entropy_coef,
    )
    if cfg.recurrent:
        gae.deactivate_vmap = True  # the LSTM value cannot run under vmap
    optim = torch.optim.Adam(
        [
            {"params": list(actor.parameters()), "lr": cfg.optim.lr_actor},
            {"params": list(value.parameters()), "lr": cfg.optim.lr_critic},
        ]
    )
    params = [p for group in optim.param_groups for p in group["params"]]
    base_lrs = [cfg.optim.lr_actor, cfg.optim.lr_critic]  # the groups' rates at frame 0 (optim.anneal_lr)

    # ---- checkpoint restore ----------------------------------------------------------------------------------
    checkpointer = Checkpointer(run_dir)
    logger = MetricLogger(run_dir, tensorboard=False)
    keeper = BestByValidation(  # validation episodes: the final test episodes stay unseen
        actor,
        finalists=cfg.eval.finalists,
        **cfg.validation_settings(),
    )
    modules = {"actor": actor, "value": value, "optim": optim, "keeper": keeper}
    generators = base_env.generators  # a scenario mixture has one per scenario
    counters = {"frames": 0, "episodes": 0, "updates": 0, "elapsed_s": 0.0, "pretrained": 0}
    if resume:
        state = checkpointer.load_last()
        if state is None:
            raise FileNotFoundError(f"{run_dir}: --resume, but the run has no checkpoint")
        counters.update(Checkpointer.restore(state, modules, generators))
        logger.truncate_after(counters["frames"], episode=counters["episodes"])  # drop rows logged after it
        set_aside_finals(run_dir, int(counters["frames"]))  # an earlier finish: kept, never overwritten
    frames, episodes, updates = int(counters["frames"]), int(counters["episodes"]), int(counters["updates"])
    elapsed = float(counters["elapsed_s"])

    # ---- supervised start: the same demonstrations and BC block as the DDPG recipes clone the actor -----------
    p = cfg.pretrain
    if p.enabled and not counters["pretrained"]:
        demos = expert_data(
            env,
            stored_keys(env, actor),
            demos=cfg.demos_path(),
            collect_to=run_dir / "demos",
            expert=p.expert,
            scenario=cfg.scenario,
            episodes=p.episodes,
            seed=seed,
            num_envs=p.num_envs,
            only_successful=p.only_successful,
            history=cfg.env.history,
            window=cfg.env.window,
            extra_features=cfg.env.extra_features,
            overrides=cfg.env.training_overrides(),
        )
        cloning = BehaviourCloning(actor, demos, recurrent=cfg.recurrent, batch_size=cfg.optim.batch_size, lr=p.lr)
        for i in range(p.bc_steps):
            loss_bc = cloning.step()
            if i % 100 == 0 or i == p.bc_steps - 1:
                logger.log({"pretrain/loss_bc": loss_bc}, step=i)
        counters["pretrained"] = 1
        if cfg.eval.every_frames:  # the clone alone: a keep_best candidate too
            logger.log({"pretrain/success_rate": keeper(actor)}, step=0)

    # ---- collector: the env already carries InitTracker and the primers (collector.workers processes or Ray
    # actors: each builds an env of its own with the same primers and runs a copy of the actor) --------------
    collector = make_collector(
        env,
        actor,
        worker_env=env_recipe.with_primers(actor, value) if cfg.recurrent else env_recipe,
        workers=cfg.collector.workers,
        backend=cfg.collector.backend,
        generator=base_env.rng,
        frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=-1,  # the loop below stops on cfg.collector.total_frames (counted across resumes)
    )

    # ---- training loop: stop on the frame budget (the time limit is a safety cap) -----------------------------
    cap_s = cfg.collector.time_budget_min * 60.0
    stopped_by = "frames"
    pbar = ProgressBar(cfg.collector.total_frames, initial=frames)
    start = time.perf_counter()
    frames_at_start = frames
    t_batch = start
    next_eval = cfg.eval.every_frames * (frames // cfg.eval.every_frames + 1) if cfg.eval.every_frames else 0
    batches = 0  # collected by this process (the checkpoint cadence)

    def save_checkpoint() -> None:
        checkpointer.save(Checkpointer.capture(modules, counters, generators), step=frames)

    for data in merged_batches(collector) if frames < cfg.collector.total_frames else ():
        n = data.numel()
        frames += n

        # episodes that finished in this batch, in the order they finished
        records = finished_episodes(data, dt, first_episode=episodes)
        episodes += len(records)
        logger.log_episodes(records)

        # learning rates for this batch: decaying linearly to 0 over the budget (optim.anneal_lr), else constant
        if cfg.optim.anneal_lr:
            anneal_learning_rates(optim, base_lrs, frames - n, cfg.collector.total_frames)

        # GAE over the whole [B, T] batch
        with torch.no_grad(), set_recurrent_mode(cfg.recurrent):
            gae(data)

        # PPO epochs: MLP over shuffled flat transitions, LSTM over shuffled env rows (whole [T] sequences); while
        # frames <= optim.actor_delay_frames only the value network learns (the clone's values, before it moves)
        value_only = frames <= cfg.optim.actor_delay_frames
        sums: dict[str, float] = {}
        count = 0
        for _ in range(cfg.optim.ppo_epochs):
            rows = data if cfg.recurrent else data.reshape(-1)  # [B, T] sequences or [B*T] transitions
            for idx in torch.randperm(rows.shape[0], device=rows.device).split(cfg.optim.batch_size):
                with set_recurrent_mode(cfg.recurrent):
                    out = loss_module(rows[idx])
                loss = (
                    out["loss_critic"]
                    if value_only
                    else out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                )
                optim.zero_grad(set_to_none=True)
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(params, cfg.optim.max_grad_norm)
                optim.step()
                updates += 1
                count += 1
                for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction", "kl_approx"):
                    if key in out.keys():
                        sums[key] = sums.get(key, 0.0) + float(out[key].detach())
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(grad_norm)
        collector.update_policy_weights_()

        # log
        now = time.perf_counter()
        success = sum(r["outcome"] == "found" for r in records) / len(records) if records else math.nan
        metrics = {f"train/{k}": v / count for k, v in sums.items()}
        metrics["train/episodes"] = episodes
        metrics["train/updates"] = updates
        metrics["train/actor_learns"] = float(not value_only)
        metrics["train/lr_actor"] = optim.param_groups[0]["lr"]  # the rate this batch's steps used
        if records:
            metrics["train/success_rate"] = success
            metrics["train/episode_reward"] = sum(r["reward"] for r in records) / len(records)
            metrics["train/episode_steps"] = sum(r["steps"] for r in records) / len(records)
        metrics["time/fps"] = n / max(now - t_batch, 1e-9)
        metrics["time/elapsed_s"] = elapsed + (now - start)
        logger.log(metrics, step=frames)
        pbar.update(n, episodes=len(records), success_rate=None if math.isnan(success) else success)
        t_batch = now
        if next_eval and frames >= next_eval:
            logger.log({"eval/validation_success_rate": keeper(actor)}, step=frames)
            next_eval += cfg.eval.every_frames

        # checkpoint every collector.checkpoint_every batches, and after the last (atomic; 'last' points at it only
        # once complete)
        counters.update(frames=frames, episodes=episodes, updates=updates, elapsed_s=elapsed + now - start)
        batches += 1
        if batches % cfg.collector.checkpoint_every == 0:
            save_checkpoint()

        # stop on the frame budget, or on the safety cap
        if frames >= cfg.collector.total_frames:
            break
        if cap_s and elapsed + now - start >= cap_s:
            stopped_by = "time cap"
            break
    loop_s = time.perf_counter() - start
    if batches and checkpointer.last_step() != frames:
        save_checkpoint()
    collector.shutdown()
    pbar.close()

    # ---- final policy (the last actor, or the best by validation / the best finalist), evaluation, curve ---------
    finals, selection = final_actors(
        keeper,
        actor,
        keep_best=cfg.eval.keep_best,
        finalist_episodes=cfg.eval.finalist_episodes,
        finalist_seed=cfg.eval.finalist_seed,
        finalist_rule=cfg.eval.finalist_rule,
    )
    meta = {"recipe": cfg.name, "algorithm": cfg.algorithm, "seed": seed, "frames": frames, "episodes": episodes}
    report = save_and_evaluate(
        run_dir,
        finals,
        builder=builder,
        builder_kwargs=actor_kwargs,
        history=cfg.env.history,
        window=cfg.env.window,
        extra_features=cfg.env.extra_features,
        metadata={
            "policy.pt": {**meta, **selection, "updates": updates},
            "policy-last.pt": {**meta, "selected": "last", "updates": updates},
        },
        scenario=cfg.scenario,
        episodes=cfg.eval.episodes,
        seed=cfg.eval.seed,
        num_envs=cfg.eval.num_envs,
        device=cfg.device,
        overrides=cfg.env.overrides,
        workers=cfg.eval.workers,
    )
    summary = report.summary
    logger.log(
        {f"eval/{k}": v for k, v in summary.items() if isinstance(v, int | float) and not isinstance(v, bool)},
        step=frames,
    )
    if (run_dir / "episodes.csv").is_file():
        plot_learning_curve(run_dir / "episodes.csv", run_dir / "learning_curve.png")
    logger.close()
    return {
        **summary,
        "training": {
            "frames": frames,
            "episodes": episodes,
            "updates": updates,
            "wall_s": elapsed + time.perf_counter() - start_time,
            "frames_per_s": (frames - frames_at_start) / loop_s if loop_s > 0 and frames > frames_at_start else None,
            "stopped_by": stopped_by,
            "best_validation_success": keeper.best_success,
            **({"finalists": selection["finalists"]} if "finalists" in selection else {}),
        },
    }
