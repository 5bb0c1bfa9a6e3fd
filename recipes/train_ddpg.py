"""DDPG, TD3 and the LSTM-based DPG (Algorithm 2 of Hu, Song & Chen 2019), expert-supervised or not.

Run through ``plume-rl train RECIPE``; ``main`` is one flat sequence of commented blocks, every piece a factory of
the ``plume_rl`` package. ``algorithm: ddpg`` trains MLP networks on transitions. ``algorithm: lstm_ddpg`` trains
LSTM networks on ``[B, T]`` sequence slices: the actor and the critic's trunk each start a slice from the recurrent
state they had when the data was collected (R2D2's stored state). The learner is
:class:`plume_rl.training.td3.TD3Learner` (TD3 with ``model.num_q=2``, ``optim.policy_noise > 0``,
``optim.actor_every=2``; DDPG with 1, 0, 1).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector

from plume_rl.policies.registry import resolve_policy
from plume_rl.runs import Checkpointer, MetricLogger, ProgressBar, finished_episodes
from plume_rl.training.blocks import (
    anneal_learning_rates,
    ddpg_networks,
    expert_data,
    exploration_module,
    seed_everything,
    stored_keys,
)
from plume_rl.training.cloning import BehaviourCloning
from plume_rl.training.collection import WorkerEnv, make_collector, merged_batches
from plume_rl.training.dagger import EXPERT_ACTION_KEY, ExpertLabeller
from plume_rl.training.finals import (
    BestByValidation,
    WeightAverage,
    final_actors,
    save_and_evaluate,
    set_aside_finals,
)
from plume_rl.training.replay import (
    TrajectoryIds,
    make_replay_buffer,
    n_step_transitions,
    recompute_states,
    sample_batch,
)
from plume_rl.training.td3 import TD3Learner
from plume_rl.viz.figures import plot_learning_curve


def main(cfg, run_dir: Path, *, resume: bool = False) -> dict:  # noqa: C901 (a recipe reads top to bottom)
    """Trains ``cfg`` in ``run_dir`` (resuming from its last checkpoint if ``resume``); returns the final summary."""
    start_time = time.perf_counter()
    run_dir = Path(run_dir)

    # ---- Seeds: training seeds lie below the evaluation seeds; random, numpy and torch
    seed = seed_everything(cfg.seed)

    # ---- Environment: the standard observation stack (+ the window of (o, a) pairs, env.history)
    env_recipe = WorkerEnv(
        cfg.env.training_scenario(cfg.scenario),  # env.scenarios: one block of vehicles per scenario
        cfg.env.num_envs,
        seed=seed,
        device=cfg.device,
        history=cfg.env.history,
        window=cfg.env.window,
        extra_features=cfg.env.extra_features,
        privileged=cfg.model.privileged_critic,  # the source offset, for an asymmetric critic (training env only)
        overrides=cfg.env.training_overrides(),
    )  # picklable: each collector worker builds its own copy of it
    env = env_recipe.build()
    sc = env.scenario

    # ---- Networks: LSTM actor (the paper's two layers + head) or MLP actor; twin Q heads on an LSTM trunk or not
    model = dataclasses.asdict(cfg.model)  # plain values: the factory never sees the config object
    actor, critic, builder, actor_kwargs = ddpg_networks(env, recurrent=cfg.recurrent, device=cfg.device, **model)

    # ---- Exploration: the paper's modified epsilon-greedy (no noise in the plume), Gaussian or OU
    x = cfg.exploration
    explore = exploration_module(
        x.kind,
        env.action_spec_unbatched,
        sigma_init=x.sigma_init,
        sigma_end=x.sigma_end,
        annealing_frames=x.annealing_frames,
        calm_after=x.calm_after,
        correlation_steps=x.correlation_steps,
        eps_init=x.eps_init,
        eps_end=x.eps_end,
    )
    # the critic's trunk runs during collection too, so that its state is stored with the data; with DAgger rounds
    # the expert runs beside the actor and labels every step with its own heading
    p = cfg.pretrain
    labeller = None
    if p.enabled and p.dagger_rounds:
        labeller = ExpertLabeller(resolve_policy(p.expert, seed=seed).build(env))
    acting = [*([labeller] if labeller else []), actor, *([critic.trunk] if critic.trunk is not None else [])]
    policy = TensorDictSequential(*acting, explore)

    # ---- Learner: TD3 / DDPG, target networks, optimisers (TD3+BC when pretrain.bc_weight > 0)
    o = cfg.optim
    learner = TD3Learner(
        actor,
        critic,
        gamma=o.gamma,
        tau=o.tau,
        lr_actor=o.lr_actor,
        lr_critic=o.lr_critic,
        max_grad_norm=o.max_grad_norm,
        policy_noise=o.policy_noise,
        noise_clip=o.noise_clip,
        actor_every=o.actor_every,
        recurrent=cfg.recurrent,
        fused_adam=o.fused_adam,
    )

    # ---- Replay: transitions (MLP) or padded slices (LSTM); expert data in a buffer of its own, mixed into batches
    seq = cfg.replay.slice_len if cfg.recurrent else None  # slices of seq steps, or transitions
    n_batch = o.batch_size
    rb = make_replay_buffer(cfg.replay.capacity, None, slice_len=seq, pad=True)
    keys = stored_keys(env, actor, critic) + ([EXPERT_ACTION_KEY] if labeller else [])
    n_td = cfg.replay.n_steps  # n-step transitions (MLP only: slices stay one-step sequences)

    def transitions(data: TensorDict) -> TensorDict:
        """A collected batch ``[B, T]`` (or flat episodes ``[N]``) as the flat transitions the buffer stores."""
        data = data.select(*keys)
        return (n_step_transitions(data, n_td, o.gamma) if n_td > 1 else data).reshape(-1)

    expert = expert_rb = None
    if p.enabled:
        expert = expert_data(
            env,
            keys,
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

    def refresh_expert() -> None:
        """(Re)fills the expert buffer; the LSTM states along each demonstration are the current networks'."""
        nonlocal expert_rb
        if cfg.recurrent:
            recompute_states(expert, actor, critic.trunk)
        expert_rb = make_replay_buffer(len(expert), None, slice_len=seq, pad=True)
        expert_rb.extend(transitions(expert))

    def expert_weight(frames_done: int) -> float:
        """1 at the start of training, annealing linearly to ``pretrain.expert_floor`` over ``expert_frames``."""
        if expert is None:
            return 0.0
        if p.expert_frames <= 0:
            return p.expert_floor
        return max(p.expert_floor, 1.0 - frames_done / p.expert_frames)

    def sample(frames_done: int, expert_only: bool = False) -> TensorDict:
        """A batch ``[n, slice_len]`` (LSTM) or ``[n]``: online data, with a share of expert data that anneals."""
        share = 1.0 if expert_only else p.expert_fraction * expert_weight(frames_done)
        n_exp = round(share * n_batch) if len(rb) else n_batch
        parts = []
        if n_exp and expert_rb is not None:
            parts.append(sample_batch(expert_rb, n_exp, seq))
        if n_batch - n_exp and len(rb):
            parts.append(sample_batch(rb, n_batch - n_exp, seq))
        return torch.cat(parts, 0)

    def labelled_batch() -> TensorDict:
        """Slices (LSTM) or transitions of the clone's own rollouts, with the expert's labels (DAgger)."""
        return sample_batch(rb, n_batch, seq)

    # ---- Run state: checkpoints, metrics, counters; restored on resume
    ckpt = Checkpointer(run_dir)
    logger = MetricLogger(run_dir)
    ids = TrajectoryIds()
    counters = {"frames": 0, "episodes": 0, "updates": 0, "batches": 0, "pretrained": 0}
    counters.update(clone_success=-1.0, wall_s=0.0, pretrain_frames=0)
    keeper = BestByValidation(  # validation episodes: the final test episodes stay unseen
        actor,
        finalists=cfg.eval.finalists,
        **cfg.validation_settings(),
    )
    # the actor's weight average (eval.average_decay): a candidate of its own at every validation
    average = WeightAverage(actor, cfg.eval.average_decay) if cfg.eval.average_decay > 0 else None
    modules = {"keeper": keeper, "learner": learner, "explore": explore, **learner.optimizers()}
    if average is not None:
        modules["average"] = average
    generators = env.base_env.generators  # a scenario mixture has one per scenario
    buffers = {"online": rb}
    if resume:
        state = ckpt.load_last(replay_buffers=buffers)
        if state is None:
            raise FileNotFoundError(f"{run_dir}: --resume, but the run has no checkpoint")
        counters.update(ckpt.restore(state, modules, generators))
        ids.load_state_dict(state["trajectory_ids"])
        ids.resume()  # the new collector counts trajectories from 0 again
        logger.truncate_after(counters["frames"], episode=counters["episodes"])
        set_aside_finals(run_dir, int(counters["frames"]))  # an earlier finish: kept, never overwritten
    elapsed_before = counters["wall_s"]

    def checkpoint() -> None:
        counters["wall_s"] = elapsed_before + time.perf_counter() - start_time
        state = dict(Checkpointer.capture(modules, counters, generators), trajectory_ids=ids.state_dict())
        ckpt.save(state, counters["frames"], replay_buffers=buffers)

    # ---- Supervised pretraining on the expert data (Section VI-D): BC for the actor, TD for the critic
    # (DAgger rounds: the clone drives, the expert labels, the clone learns the labels; its rollouts seed the replay)
    if expert is not None and not counters["pretrained"]:
        cloning = BehaviourCloning(actor, expert, recurrent=cfg.recurrent, batch_size=n_batch, lr=p.lr)
        step = 0
        validate_rounds = bool(p.dagger_rounds and cfg.eval.interim_episodes and cfg.eval.every_frames)
        for r in range(p.dagger_rounds + 1):
            if r:
                for data in Collector(
                    env,
                    TensorDictSequential(*acting),
                    frames_per_batch=cfg.collector.frames_per_batch,
                    total_frames=p.dagger_frames,
                ):
                    rb.extend(transitions(ids.assign(data)))
                    counters["pretrain_frames"] += data.numel()
            n_steps = p.bc_steps if r == 0 else p.dagger_bc_steps
            for i in range(n_steps):
                loss_bc = cloning.step(labelled_batch() if r else None)
                if i % 100 == 0 or i == n_steps - 1:
                    logger.log({"pretrain/loss_bc": loss_bc}, step=step)
                step += 1
            if validate_rounds:  # round 0 is plain behaviour cloning
                logger.log({"pretrain/dagger_success_rate": keeper(actor)}, step=r)
        if validate_rounds:  # DAgger hands back its best round, not its last (ties: the later round)
            actor.load_state_dict(keeper.best.state_dict())
        learner.sync_targets()
        refresh_expert()
        for g in learner.opt_critic.param_groups:
            g["lr"] = p.lr
        for i in range(p.critic_steps):
            res = learner.update(sample(0, expert_only=not len(rb)), update_actor=False)
            if i % 100 == 0 or i == p.critic_steps - 1:
                logger.log({"pretrain/loss_value": res["loss_value"]}, step=i)
        for g in learner.opt_critic.param_groups:
            g["lr"] = o.lr_critic
        learner.sync_targets()
        if average is not None:
            average.restart()  # the average starts from the clone, as RL does
        counters["pretrained"] = 1
        if validate_rounds:  # the clone is the best round, already a keep_best candidate
            counters["clone_success"] = keeper.best_success
        elif cfg.eval.interim_episodes and cfg.eval.every_frames:  # the clone alone: a keep_best candidate too
            counters["clone_success"] = keeper(actor)
        if counters["clone_success"] >= 0:
            logger.log({"pretrain/success_rate": counters["clone_success"]}, step=0)
    if expert is not None and expert_rb is None:
        refresh_expert()  # on resume

    # ---- Collector: batched env, exploration policy, the remaining frame budget (collector.workers processes or
    # Ray actors, each with a batched env of its own and a copy of the policy)
    remaining = cfg.collector.total_frames - counters["frames"]
    collector = None
    if remaining > 0:
        collector = make_collector(
            env,
            policy,
            worker_env=env_recipe.with_primers(actor, critic),
            workers=cfg.collector.workers,
            backend=cfg.collector.backend,
            generator=env.base_env.rng,
            frames_per_batch=cfg.collector.frames_per_batch,
            total_frames=remaining,
            init_random_frames=max(0, cfg.collector.init_random_frames - counters["frames"]),
            overlap=cfg.collector.overlap,
        )

    # ---- Training loop: collect, store, update, log, checkpoint; stop on the frame budget (time: a safety cap)
    recent = deque(maxlen=100)  # outcomes of the last episodes, for the running success rate
    bar = ProgressBar(cfg.collector.total_frames, initial=counters["frames"])
    cap_s = cfg.collector.time_budget_min * 60.0
    stopped_by = "frames"
    next_eval = (
        cfg.eval.every_frames * (counters["frames"] // cfg.eval.every_frames + 1) if cfg.eval.every_frames else 0
    )
    t_loop = t_batch = time.perf_counter()
    frames_at_loop = counters["frames"]
    for data in merged_batches(collector) if collector is not None else ():
        # finished episodes of this batch, in the order they ended
        rows = finished_episodes(data, sc.dt, first_episode=counters["episodes"])
        counters["episodes"] += len(rows)
        recent.extend(r["outcome"] == "found" for r in rows)
        logger.log_episodes(rows)
        rb.extend(transitions(ids.assign(data)))
        frames = data.numel()
        counters["frames"] += frames
        explore.step(frames)
        # updates: the actor waits optim.actor_delay_frames (the critic first learns the clone's values)
        losses: dict[str, list[float]] = {}
        if o.anneal_lr:  # both rates decay linearly to 0 over the budget, set from the frames before this batch
            for opt, lr in ((learner.opt_actor, o.lr_actor), (learner.opt_critic, o.lr_critic)):
                anneal_learning_rates(opt, [lr], counters["frames"] - frames, cfg.collector.total_frames)
        if counters["frames"] >= cfg.collector.init_random_frames:
            w_bc = p.bc_weight * expert_weight(counters["frames"])
            actor_too = counters["frames"] > o.actor_delay_frames
            for _ in range(o.updates_per_batch):
                for k, v in learner.update(sample(counters["frames"]), update_actor=actor_too, bc_weight=w_bc).items():
                    losses.setdefault(k, []).append(v)
                counters["updates"] += 1
                if average is not None:
                    average.update()
        collector.update_policy_weights_()  # new weights and noise scale to the workers' copies of the policy
        counters["batches"] += 1
        success = sum(recent) / len(recent) if recent else float("nan")
        metrics = {f"train/{k}": sum(v) / len(v) for k, v in losses.items()}
        metrics.update({"train/success_rate": success, "train/episodes": counters["episodes"]})
        if o.anneal_lr:
            metrics["train/lr_actor"] = learner.opt_actor.param_groups[0]["lr"]  # the rate this batch's steps used
        now = time.perf_counter()  # frames/s over the whole batch, collection included (as the PPO recipe logs it)
        metrics["time/fps"] = frames / max(now - t_batch, 1e-9)
        t_batch = now
        logger.log(metrics, step=counters["frames"])
        bar.update(frames, episodes=len(rows), success_rate=None if math.isnan(success) else success)
        if counters["batches"] % cfg.collector.checkpoint_every == 0:
            checkpoint()
        if next_eval and counters["frames"] >= next_eval:
            logger.log({"eval/validation_success_rate": keeper(actor)}, step=counters["frames"])
            if average is not None:
                score = keeper(average.average, source="average")
                logger.log({"eval/validation_success_rate_average": score}, step=counters["frames"])
            if expert is not None and cfg.recurrent:
                refresh_expert()
            next_eval += cfg.eval.every_frames
        if cap_s and elapsed_before + time.perf_counter() - start_time > cap_s:
            stopped_by = "time cap"
            break
    loop_s = time.perf_counter() - t_loop
    bar.close()
    if collector is not None:
        collector.shutdown()
    checkpoint()
    logger.log({"time/elapsed_s": counters["wall_s"]}, step=counters["frames"])

    # ---- Final: the policy file (the last actor, or the best by validation: the best finalist on episodes of its
    # own), the evaluation protocol, the curve
    finals, selection = final_actors(
        keeper,
        actor,
        keep_best=cfg.eval.keep_best,
        finalist_episodes=cfg.eval.finalist_episodes,
        finalist_seed=cfg.eval.finalist_seed,
        finalist_rule=cfg.eval.finalist_rule,
    )
    if average is not None:
        finals["policy-average.pt"] = average.average
    meta = {"recipe": cfg.name, "seed": seed, "frames": counters["frames"], "episodes": counters["episodes"]}
    report = save_and_evaluate(
        run_dir,
        finals,
        builder=builder,
        builder_kwargs=actor_kwargs,
        history=cfg.env.history,
        window=cfg.env.window,
        extra_features=cfg.env.extra_features,
        metadata={
            "policy.pt": {**meta, **selection},
            "policy-last.pt": {**meta, "selected": "last"},
            "policy-average.pt": {**meta, "selected": "weight average", "average_decay": cfg.eval.average_decay},
        },
        scenario=cfg.scenario,
        episodes=cfg.eval.episodes,
        seed=cfg.eval.seed,
        num_envs=cfg.eval.num_envs,
        device=cfg.device,
        overrides=cfg.env.overrides,
        workers=cfg.eval.workers,
    )
    if counters["episodes"]:
        plot_learning_curve(run_dir / "episodes.csv", run_dir / "learning_curve.png")
    logger.log({"eval/test_success_rate": report.summary["success_rate"]}, step=counters["frames"])
    logger.close()
    rl_frames = counters["frames"] - frames_at_loop
    return {
        **report.summary,
        "training": {
            "frames": counters["frames"],
            "episodes": counters["episodes"],
            "updates": counters["updates"],
            "wall_s": counters["wall_s"],
            "frames_per_s": rl_frames / loop_s if loop_s > 0 and rl_frames else None,
            "stopped_by": stopped_by,
            "pretrain_frames": counters["pretrain_frames"],
            "clone_validation_success": counters["clone_success"] if counters["clone_success"] >= 0 else None,
            "best_validation_success": keeper.best_success,
            **({"finalists": selection["finalists"]} if "finalists" in selection else {}),
        },
    }
