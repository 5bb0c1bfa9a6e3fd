"""DDPG and the LSTM-based deterministic policy gradient (Algorithm 2 of Hu, Song & Chen 2019), DP-supervised or not.

Run through ``plume-rl train RECIPE``; ``main`` is one flat sequence of commented blocks, every piece a factory of
the ``plume_rl`` package. ``algorithm: ddpg`` trains MLP networks on transitions. ``algorithm: lstm_ddpg`` trains
LSTM networks on sequence slices: the actor starts each slice from the hidden state it had when the data was
collected, and the critic from zero.
"""

from __future__ import annotations

import copy
import math
import time
from collections import deque
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.modules import set_recurrent_mode

from plume_rl.demos import collect_demonstrations, read_demonstrations
from plume_rl.envs import make_env
from plume_rl.evaluation import check_training_seed, evaluate, write_report
from plume_rl.exploration import PlumeEpsilonGreedy, gaussian_exploration, ou_exploration
from plume_rl.models import input_dim, lstm_actor, lstm_critic, make_primers, mlp_actor, mlp_critic
from plume_rl.policies.checkpoint import save_policy
from plume_rl.policies.registry import PolicySpec, resolve_policy
from plume_rl.runs import Checkpointer, MetricLogger, ProgressBar, finished_episodes, plot_learning_curve
from plume_rl.training.losses import circular_bc_loss, ddpg_loss
from plume_rl.training.replay import TRAJ_KEY, TrajectoryIds, make_replay_buffer
from plume_rl.transforms import standard_transforms


def main(cfg, run_dir: Path, *, resume: bool = False) -> dict:  # noqa: C901 (a recipe reads top to bottom)
    """Trains ``cfg`` in ``run_dir`` (resuming from its last checkpoint if ``resume``); returns the final summary."""
    start_time = time.perf_counter()
    run_dir = Path(run_dir)

    # ---- Seeds: training seeds lie below the evaluation seeds
    check_training_seed(cfg.seed)
    torch.manual_seed(cfg.seed)

    # ---- Environment: the standard observation stack (+ the (o, a) history for the memoryless DDPG)
    def make_train_env(seed: int):
        base = make_env(cfg.scenario, cfg.env.num_envs, seed=seed, device=cfg.device, **cfg.env.training_overrides())
        return standard_transforms(base, history=cfg.env.history, window=cfg.env.window)

    env = make_train_env(cfg.seed)
    sc = env.scenario
    in_key = ["observation", "history"] if cfg.env.history else "observation"
    obs_dim = input_dim(env, in_key)

    # ---- Networks: the paper's shapes (actor LSTM 2 layers + head, critic LSTM 3 layers + head) or MLPs
    m = cfg.model
    if cfg.recurrent:
        actor_kwargs = dict(
            obs_dim=obs_dim, hidden_size=m.lstm_hidden, num_layers=m.actor_layers, head=m.hidden, frame=m.frame
        )
        actor = lstm_actor(**actor_kwargs)
        critic = lstm_critic(
            obs_dim, hidden_size=m.lstm_hidden, num_layers=m.critic_layers, head=m.hidden, frame=m.frame
        )
        for primer in make_primers(actor):  # the actor's hidden state travels with the data
            env.append_transform(primer)
        builder = "plume_rl.models:lstm_actor"
    else:
        actor_kwargs = dict(obs_dim=obs_dim, in_key=in_key, hidden=m.hidden, frame=m.frame)
        actor = mlp_actor(**actor_kwargs)
        critic = mlp_critic(obs_dim, in_key=in_key, hidden=m.hidden, frame=m.frame)
        builder = "plume_rl.models:mlp_actor"
    with torch.no_grad():  # materialise shapes once
        critic(actor(env.reset()))

    # ---- Exploration: the paper's modified epsilon-greedy (no noise in the plume), Gaussian or OU
    x = cfg.exploration
    if x.kind == "plume_epsilon":
        explore = PlumeEpsilonGreedy(
            env.action_spec_unbatched,
            sigma_init=x.sigma_init,
            sigma_end=x.sigma_end,
            annealing_num_steps=x.annealing_frames,
            calm_after=x.calm_after,
        )
    elif x.kind == "gaussian":
        explore = gaussian_exploration(env.action_spec_unbatched, x.sigma_init, x.sigma_end, x.annealing_frames)
    else:
        # the OU process has diffusion sigma_init; its scale eps anneals from 1 to sigma_end / sigma_init
        eps_end = x.sigma_end / x.sigma_init if x.sigma_init > 0 else 0.0
        explore = ou_exploration(
            env.action_spec_unbatched, 1.0, min(eps_end, 1.0), x.annealing_frames, sigma=x.sigma_init
        )
    policy = TensorDictSequential(actor, explore)

    # ---- Losses and optimisers: DDPG with target networks (SoftUpdate); circular behaviour cloning for pretraining
    o = cfg.optim
    loss, target_updater = ddpg_loss(actor, critic, gamma=o.gamma, tau=o.tau)
    opt_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=o.lr_actor)
    opt_critic = torch.optim.Adam(loss.value_network_params.values(True, True), lr=o.lr_critic)

    # ---- Replay: transitions (MLP) or slices (LSTM); expert data in a buffer of its own, mixed into batches
    slice_len = cfg.replay.slice_len if cfg.recurrent else None
    n_batch = o.batch_size
    rb = make_replay_buffer(cfg.replay.capacity, None, slice_len=slice_len, prioritized=cfg.replay.prioritized)
    keys = _training_keys(env)
    expert_rb = None
    p = cfg.pretrain
    if p.enabled:
        demos = cfg.demos_path()
        if demos is None:
            demos = run_dir / "demos"
            if not demos.exists():
                collect_demonstrations(
                    resolve_policy(p.expert, seed=cfg.seed).build,
                    cfg.scenario,
                    demos,
                    episodes=p.episodes,
                    seed=cfg.seed + 1,
                    num_envs=p.num_envs,
                    only_successful=p.only_successful,
                    history=cfg.env.history,
                    window=cfg.env.window,
                    overrides=cfg.env.training_overrides(),
                    expert_name=p.expert,
                )
        expert_data, meta = read_demonstrations(demos)
        tf = meta["transforms"]
        if tf["history"] != cfg.env.history or tf["window"] != cfg.env.window:
            raise ValueError(
                f"pretrain.demos {demos}: recorded with history={tf['history']}, window={tf['window']}; the "
                f"recipe uses history={cfg.env.history}, window={cfg.env.window}"
            )
        expert_data = _with_zero_states(expert_data.to_tensordict(), env, keys)
        expert_rb = make_replay_buffer(len(expert_data), None, slice_len=slice_len)
        expert_rb.extend(expert_data.select(*keys))

    def expert_weight(frames_done: int) -> float:
        """1 at the start of training, annealing linearly to 0 over ``pretrain.expert_frames``."""
        if expert_rb is None or p.expert_frames <= 0:
            return 0.0
        return max(0.0, 1.0 - frames_done / p.expert_frames)

    def sample(frames_done: int) -> TensorDict:
        """A training batch: online data, with a share of expert data that anneals to 0 over ``expert_frames``."""
        share = p.expert_fraction * expert_weight(frames_done)
        n_exp = round(share * n_batch) if len(rb) else n_batch
        parts = []
        if n_exp and expert_rb is not None:
            parts.append(expert_rb.sample(n_exp * (slice_len or 1)))
        if n_batch - n_exp and len(rb):
            parts.append(rb.sample((n_batch - n_exp) * (slice_len or 1)))
        return torch.cat(parts, 0)

    bc = circular_bc_loss(actor) if expert_rb is not None else None

    def expert_batch() -> TensorDict:
        """Expert slices (or transitions) for the BC loss, one sequence in recurrent mode."""
        batch = expert_rb.sample(n_batch * (slice_len or 1))
        return batch.unsqueeze(0) if cfg.recurrent else batch

    def ddpg_update(batch: TensorDict, *, actor_too: bool = True, bc_weight: float = 0.0) -> dict[str, float]:
        """One actor step, one critic step, soft target updates.

        The critic's parameters are detached in the actor loss; ``bc_weight > 0`` adds the BC loss on expert data.
        """
        if cfg.recurrent:  # one long sequence; is_init marks the slice starts, for the target unrolls too
            batch = batch.unsqueeze(0)
            batch.set(("next", "is_init"), batch.get("is_init"))
        with set_recurrent_mode(cfg.recurrent):
            out = loss(batch)
            loss_actor = out["loss_actor"]
            bc_weight = bc_weight if actor_too else 0.0
            if bc_weight > 0:  # TD3+BC: the Q term over its mean magnitude, plus the weighted BC loss
                loss_bc = bc(expert_batch())["loss_bc"]
                loss_actor = loss_actor / loss_actor.detach().abs().clamp_min(1e-3) + bc_weight * loss_bc
        result = {"loss_value": float(out["loss_value"].detach())}
        if actor_too:  # first: the critic's step below changes weights the actor loss's graph holds
            opt_actor.zero_grad()
            loss_actor.backward(retain_graph=True)
            torch.nn.utils.clip_grad_norm_(loss.actor_network_params.values(True, True), o.max_grad_norm)
            opt_actor.step()
            result["loss_actor"] = float(out["loss_actor"].detach())
            if bc_weight > 0:
                result["loss_bc"] = float(loss_bc.detach())
        opt_critic.zero_grad()
        out["loss_value"].backward()
        torch.nn.utils.clip_grad_norm_(loss.value_network_params.values(True, True), o.max_grad_norm)
        opt_critic.step()
        target_updater.step()
        return result

    # ---- Run state: checkpoints, metrics, counters; restored on resume
    ckpt = Checkpointer(run_dir)
    logger = MetricLogger(run_dir)
    ids = TrajectoryIds()
    counters = {"frames": 0, "episodes": 0, "updates": 0, "batches": 0, "pretrained": 0, "best_success": -1.0}
    best_actor = copy.deepcopy(actor)  # the actor of the best intermediate evaluation (eval.keep_best)
    modules = {
        "best_actor": best_actor,
        "actor": actor,
        "critic": critic,
        "loss": loss,
        "explore": explore,
        "opt_actor": opt_actor,
        "opt_critic": opt_critic,
    }
    generators = {"env": env.base_env.rng}
    buffers = {"online": rb}
    if resume:
        state = ckpt.load_last(replay_buffers=buffers)
        if state is not None:
            counters.update(ckpt.restore(state, modules, generators))
            ids.load_state_dict(state["trajectory_ids"])
            ids.resume()  # the new collector counts trajectories from 0 again
            logger.truncate_after(counters["frames"], episode=counters["episodes"])

    def checkpoint() -> None:
        state = dict(Checkpointer.capture(modules, counters, generators), trajectory_ids=ids.state_dict())
        ckpt.save(state, counters["frames"], replay_buffers=buffers)

    def interim_evaluation():
        """The current actor, deterministic, on ``eval.interim_episodes`` evaluation episodes."""
        spec = PolicySpec("interim", {"history": cfg.env.history, "window": cfg.env.window}, lambda _env: actor)
        return evaluate(
            spec,
            cfg.scenario,
            episodes=cfg.eval.interim_episodes,
            seed=cfg.eval.validation_seed,  # validation episodes: the final test episodes stay unseen
            num_envs=cfg.eval.num_envs,
            overrides=cfg.env.overrides,
        )

    # ---- Supervised pretraining on the expert data (Section VI-D): BC for the actor, TD for the critic
    if expert_rb is not None and not counters["pretrained"]:
        opt_bc = torch.optim.Adam(bc.parameters(), lr=p.lr)
        for g in opt_critic.param_groups:
            g["lr"] = p.lr
        for i in range(p.bc_steps):
            with set_recurrent_mode(cfg.recurrent):
                out = bc(expert_batch())
            opt_bc.zero_grad()
            out["loss_bc"].backward()
            opt_bc.step()
            if i % 100 == 0 or i == p.bc_steps - 1:
                logger.log({"pretrain/loss_bc": float(out["loss_bc"].detach())}, step=i)
        for i in range(p.critic_steps):
            res = ddpg_update(expert_rb.sample(n_batch * (slice_len or 1)), actor_too=False)
            if i % 100 == 0 or i == p.critic_steps - 1:
                logger.log({"pretrain/loss_value": res["loss_value"]}, step=i)
        for g in opt_critic.param_groups:
            g["lr"] = o.lr_critic
        counters["pretrained"] = 1
        if cfg.eval.interim_episodes:  # the cloned policy alone, before any RL: a candidate for keep_best too
            rep = interim_evaluation()
            logger.log({"pretrain/success_rate": rep.summary["success_rate"]}, step=0)
            counters["best_success"] = rep.summary["success_rate"]
            best_actor.load_state_dict(actor.state_dict())

    # ---- Collector: batched env, exploration policy, the remaining frame budget
    remaining = cfg.collector.total_frames - counters["frames"]
    collector = None
    if remaining > 0:
        collector = Collector(
            env,
            policy,
            frames_per_batch=cfg.collector.frames_per_batch,
            total_frames=remaining,
            init_random_frames=max(0, cfg.collector.init_random_frames - counters["frames"]),
        )

    # ---- Training loop: collect, store, update, log, checkpoint
    recent = deque(maxlen=100)  # outcomes of the last episodes, for the running success rate
    bar = ProgressBar(cfg.collector.total_frames, initial=counters["frames"])
    budget_s = cfg.collector.time_budget_min * 60.0
    next_eval = (
        cfg.eval.every_frames * (counters["frames"] // cfg.eval.every_frames + 1) if cfg.eval.every_frames else 0
    )
    for data in collector or []:
        t0 = time.perf_counter()
        # finished episodes of this batch, in the order they ended
        rows = finished_episodes(data, sc.dt, first_episode=counters["episodes"])
        counters["episodes"] += len(rows)
        recent.extend(r["outcome"] == "found" for r in rows)
        logger.log_episodes(rows)
        data = ids.assign(data.reshape(-1))
        rb.extend(data.select(*keys))
        frames = data.numel()
        counters["frames"] += frames
        explore.step(frames)
        # updates
        losses: dict[str, list[float]] = {}
        if counters["frames"] >= cfg.collector.init_random_frames:
            w_bc = p.bc_weight * expert_weight(counters["frames"])
            actor_too = counters["frames"] > o.actor_delay_frames
            for _ in range(o.updates_per_batch):
                for k, v in ddpg_update(sample(counters["frames"]), actor_too=actor_too, bc_weight=w_bc).items():
                    losses.setdefault(k, []).append(v)
                counters["updates"] += 1
        counters["batches"] += 1
        success = sum(recent) / len(recent) if recent else float("nan")
        metrics = {f"train/{k}": sum(v) / len(v) for k, v in losses.items()}
        metrics.update({"train/success_rate": success, "train/episodes": counters["episodes"]})
        metrics["time/fps"] = frames / max(time.perf_counter() - t0, 1e-9)
        logger.log(metrics, step=counters["frames"])
        bar.update(frames, episodes=len(rows), success_rate=None if math.isnan(success) else success)
        if counters["batches"] % cfg.collector.checkpoint_every == 0:
            checkpoint()
        if next_eval and counters["frames"] >= next_eval:
            rep = interim_evaluation()
            success = rep.summary["success_rate"]
            logger.log({"eval/validation_success_rate": success}, step=counters["frames"])
            if success >= counters["best_success"]:
                counters["best_success"] = success
                best_actor.load_state_dict(actor.state_dict())
            next_eval += cfg.eval.every_frames
        if budget_s and time.perf_counter() - start_time > budget_s:
            break
    bar.close()
    if collector is not None:
        collector.shutdown()
    checkpoint()
    logger.log({"time/elapsed_s": time.perf_counter() - start_time}, step=counters["frames"])

    # ---- Final: the policy file (the last actor, or the best by validation), the evaluation protocol, the curve
    policy_path = run_dir / "policy.pt"
    keep_best = cfg.eval.keep_best and counters["best_success"] >= 0
    finals = {"policy.pt": best_actor if keep_best else actor}
    if keep_best:
        finals["policy-last.pt"] = actor
    for file_name, final_actor in finals.items():
        if not (run_dir / file_name).exists():
            save_policy(
                run_dir / file_name,
                final_actor,
                builder=builder,
                builder_kwargs={k: list(v) if isinstance(v, tuple) else v for k, v in actor_kwargs.items()},
                transforms={"history": cfg.env.history, "window": cfg.env.window},
                metadata={
                    "recipe": cfg.name,
                    "frames": counters["frames"],
                    "episodes": counters["episodes"],
                    "selected": "best validation" if final_actor is best_actor else "last",
                    "validation_success_rate": counters["best_success"] if final_actor is best_actor else None,
                },
            )
    report = evaluate(  # deterministic actions, fixed evaluation episodes
        str(policy_path),
        cfg.scenario,
        episodes=cfg.eval.episodes,
        seed=cfg.eval.seed,
        num_envs=cfg.eval.num_envs,
        overrides=cfg.env.overrides,
    )
    eval_dir = run_dir / "eval"
    if not eval_dir.exists():
        write_report(report, eval_dir)
    if counters["episodes"]:
        plot_learning_curve(run_dir / "episodes.csv", run_dir / "learning_curve.png")
    logger.log({"eval/test_success_rate": report.summary["success_rate"]}, step=counters["frames"])
    logger.close()
    return report.summary


def _training_keys(env) -> list:
    """The entries stored for training: observations, action, flags, ids, recurrent state, and their next values."""
    obs = [
        k
        for k in env.observation_spec.keys(True, True)
        if k != "outcome" and not (isinstance(k, tuple) and k[0] == "truth")
    ]
    nxt = [("next", k) if isinstance(k, str) else ("next", *k) for k in obs]
    flags = [("next", "reward"), ("next", "done"), ("next", "terminated"), ("next", "truncated")]
    return [*obs, "action", *nxt, *flags, TRAJ_KEY]


def _with_zero_states(data: TensorDict, env, keys: list) -> TensorDict:
    """Expert data with zero recurrent states where the training data has them (the expert has none)."""
    for k in keys:
        if k not in data.keys(True, True):
            spec = env.observation_spec[k[1:] if isinstance(k, tuple) and k[0] == "next" else k]
            data.set(k, torch.zeros(data.batch_size + spec.shape[1:], dtype=spec.dtype))
    return data
