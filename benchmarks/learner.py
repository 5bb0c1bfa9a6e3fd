"""The cost of learning: one update per recipe, collection at the recipe's env set-up, and whole-training frames/s.

    python benchmarks/learner.py                                   # every recipe, the reference update too
    python benchmarks/learner.py --recipes lstm_ddpg_supervised --repeats 50
    python benchmarks/learner.py --train-frames 20000              # + a short training run per recipe (frames/s),
                                                                   #   and the reference loop beside it
    python benchmarks/learner.py --recipes lstm_ddpg --set "model.hidden=[128, 128]"   # a variant, by overrides
    python benchmarks/learner.py --recipes lstm_ddpg_supervised --train-frames 30720 --set collector.overlap=true

For each recipe it builds the recipe's env, networks, exploration and learner with the same blocks the recipe script
uses (:mod:`plume_rl.training.blocks`), fills a replay buffer by collecting with the exploring policy, and prints:

* **update**: the median wall time of one learner update (sampling excluded, then sampling alone) on the recipe's
  batch (``optim.batch_size`` slices of ``replay.slice_len`` steps, or transitions);
* **reference**: for the LSTM recipes, the same batch through the learner this project used before issue 10:
  ``torchrl.objectives.DDPGLoss`` with the paper's critic (an LSTM over observation and action, 3 layers, zero
  initial state), one flat sequence split at the slice starts, its LSTMs torchrl's ``LSTMModule`` as issue 10's
  code ran them (until the fifteenth session the project's, whose sequences now skip ``LSTMModule``'s packing);
* **collect**: frames/s of the recipe's collector (env + transforms + actor + exploration);
* **train** (with ``--train-frames``): frames/s of the training loop of ``plume-rl train`` (collection, storage and
  ``optim.updates_per_batch`` updates per batch, overlapped if the recipe sets ``collector.overlap``), read from the
  run's summary; no pretraining. For a supervised
  recipe a second run gives the loop as the recipe runs it after a token pretraining: expert share in every batch,
  the BC term, and (with DAgger rounds) the expert labelling every step. Neither counts validation evaluations or
  checkpoints of the replay buffer, which the recipe's own frames/s (its summary) includes;
* for the PPO recipes, **update** is one PPO step (``ClipPPOLoss`` on a minibatch of ``optim.batch_size`` env rows,
  or transitions, of one collected batch; backward, clip, Adam), its **reference** (``lstm_ppo``) the same step with
  the LSTMs as torchrl's ``LSTMModule``, which packs the pieces of a sequence that restarts inside
  (:class:`plume_rl.modules.lstm._SelectedLSTM` pads and unrolls them together); **collect** the recipe's collector
  over two batches; **train** the recipe's loop (no evaluations);
* **reference loop** (with ``--train-frames``, LSTM DDPG recipes): the training loop issue 10 started from, rebuilt on
  today's env and timed in the same invocation, so that the ratio does not depend on the hour (this host's speed
  varies by up to ~1.7x): 16 vehicles on 16 plumes, the paper's actor collecting with the recipe's exploration,
  8 reference updates per batch, the LSTMs ``LSTMModule`` as above. Issue 10 measured that loop at ~650 frames/s;
  today's env makes the rebuilt one faster than it was, so the ratio is a lower bound of the speed-up.

Quote medians; the machine has 2 cores and is shared (say when another job ran beside it).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import statistics
import tempfile
import time

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.modules import LSTMModule, set_recurrent_mode

from plume_rl.modules import input_dim, lstm_critic, make_primers
from plume_rl.modules.lstm import _SelectedLSTM
from plume_rl.training.blocks import ddpg_networks, exploration_module, ppo_networks, stored_keys, training_env
from plume_rl.training.losses import ddpg_loss, ppo_loss
from plume_rl.training.recipe import load_recipe
from plume_rl.training.replay import TrajectoryIds, make_replay_buffer, sample_batch
from plume_rl.training.td3 import TD3Learner


def _median_ms(fn, repeats: int, warmup: int = 3) -> float:
    times = []
    for i in range(repeats + warmup):
        t0 = time.perf_counter()
        fn()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _recipe_env(cfg, **kwargs):
    """The recipe's training env (seed 0), as its script builds it."""
    return training_env(
        cfg.scenario,
        cfg.env.num_envs,
        seed=0,
        history=cfg.env.history,
        window=cfg.env.window,
        extra_features=cfg.env.extra_features,
        overrides=cfg.env.training_overrides(),
        **kwargs,
    )


def _train_fps(recipe: str, overrides: list[str], frames: int) -> float:
    """Frames/s of ``plume-rl train RECIPE`` on ``frames`` frames without evaluations, from its summary."""
    from plume_rl.training.runner import train

    bare = [
        f"collector.total_frames={frames}",
        "eval.every_frames=0",
        "eval.keep_best=false",
        "eval.finalists=1",
        "eval.episodes=100",
    ]
    with tempfile.TemporaryDirectory() as root:
        _, summary = train(recipe, [*overrides, *bare], root=root)
    return summary["training"]["frames_per_s"]


def _torchrl_lstms(module: torch.nn.Module) -> torch.nn.Module:
    """A copy of ``module`` whose LSTMs are torchrl's ``LSTMModule`` itself, as issue 10's code ran them.

    Its step goes through ``LSTMModule``'s bookkeeping, and a sequence that restarts inside is packed (the project's
    LSTMs compute the step on the tensors they read, and pad the pieces of such a sequence into one fused call).
    """
    ref = copy.deepcopy(module)
    for sub in ref.modules():
        if isinstance(sub, _SelectedLSTM):
            sub.__class__ = LSTMModule
    return ref


def _reference_learner(cfg, env) -> tuple[torch.nn.Module, callable]:
    """The pre-issue-10 learner: torchrl's DDPGLoss, the paper's obs+action LSTM critic, one flat split sequence.

    Returns ``(actor, update)``: ``update(batch_flat)`` is one actor and one critic step on a flat ``[N]`` batch of
    slices (``is_init`` at each slice's start), the critic's 3-layer state zero at each.
    """
    m, o = cfg.model, cfg.optim
    from plume_rl.modules import lstm_actor

    obs_dim = input_dim(env, "observation")
    actor = lstm_actor(obs_dim, hidden_size=m.lstm_hidden, num_layers=m.actor_layers, head=m.hidden, frame=m.frame)
    critic = lstm_critic(obs_dim, hidden_size=m.lstm_hidden, num_layers=3, head=m.hidden, frame=m.frame)
    actor, critic = _torchrl_lstms(actor), _torchrl_lstms(critic)  # issue 10's LSTMs (since the fifteenth session)

    def with_critic_state(batch_flat):
        td = batch_flat.copy()  # the reference critic's 3-layer state under critic_rec, replacing any stored one
        for k in (("critic_rec", "h"), ("critic_rec", "c"), ("next", "critic_rec", "h"), ("next", "critic_rec", "c")):
            td.set(k, torch.zeros(*td.batch_size, 3, m.lstm_hidden))
        return td

    loss = target = opt_a = opt_c = None

    def update(batch_flat):
        nonlocal loss, target, opt_a, opt_c
        td = with_critic_state(batch_flat)
        if loss is None:  # the critic's shapes, then torchrl's loss and the optimisers, on the first batch
            with torch.no_grad():
                critic(actor(td[:1].clone()))
            loss, target = ddpg_loss(actor, critic, gamma=o.gamma, tau=o.tau)
            opt_a = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=o.lr_actor)
            opt_c = torch.optim.Adam(loss.value_network_params.values(True, True), lr=o.lr_critic)
        b = td.unsqueeze(0)
        b.set(("next", "is_init"), b.get("is_init"))
        with set_recurrent_mode(True):
            out = loss(b)
        opt_a.zero_grad()
        out["loss_actor"].backward(retain_graph=True)
        opt_a.step()
        opt_c.zero_grad()
        out["loss_value"].backward()
        opt_c.step()
        target.step()

    return actor, update


def _reference_loop(cfg, frames: int) -> float:
    """Frames/s of the training loop issue 10 measured (~650), rebuilt on today's env and in this invocation.

    16 vehicles on 16 plumes, the reference actor collecting with the recipe's exploration, and 8 reference updates
    (:func:`_reference_learner`) of ``optim.batch_size`` slices per batch; no evaluations, no pretraining.
    """
    o, x = cfg.optim, cfg.exploration
    overrides = {**cfg.env.training_overrides(), "vehicles_per_plume": 1}
    env = training_env(
        cfg.scenario, 16, seed=0, window=cfg.env.window, extra_features=cfg.env.extra_features, overrides=overrides
    )
    actor, update = _reference_learner(cfg, env)
    for primer in make_primers(actor):
        env.append_transform(primer)
    explore = exploration_module(
        x.kind, env.action_spec_unbatched, sigma_init=x.sigma_init, sigma_end=x.sigma_end, annealing_frames=1000
    )
    seq = cfg.replay.slice_len
    rb = make_replay_buffer(frames + 1, None, slice_len=seq, pad=True)
    keys, ids = stored_keys(env, actor), TrajectoryIds()
    policy = TensorDictSequential(actor, explore)
    collector = Collector(env, policy, frames_per_batch=cfg.collector.frames_per_batch, total_frames=frames)
    t0, n = time.perf_counter(), 0
    for data in collector:
        rb.extend(ids.assign(data.reshape(-1)).select(*keys))
        n += data.numel()
        for _ in range(8):
            update(rb.sample(o.batch_size * seq))
    fps = n / (time.perf_counter() - t0)
    collector.shutdown()
    return fps


def bench(recipe: str, repeats: int, collect_frames: int, train_frames: int, overrides: list[str] = ()) -> dict:
    cfg = load_recipe(recipe, overrides)
    o, x = cfg.optim, cfg.exploration
    env = _recipe_env(cfg, privileged=cfg.model.privileged_critic)
    actor, critic, _, _ = ddpg_networks(env, recurrent=cfg.recurrent, **dataclasses.asdict(cfg.model))
    explore = exploration_module(
        x.kind, env.action_spec_unbatched, sigma_init=x.sigma_init, sigma_end=x.sigma_end, annealing_frames=1000
    )
    policy = TensorDictSequential(actor, *([critic.trunk] if critic.trunk is not None else []), explore)
    learner = TD3Learner(
        actor,
        critic,
        gamma=o.gamma,
        tau=o.tau,
        lr_actor=o.lr_actor,
        lr_critic=o.lr_critic,
        policy_noise=o.policy_noise,
        noise_clip=o.noise_clip,
        actor_every=o.actor_every,
        recurrent=cfg.recurrent,
        fused_adam=o.fused_adam,
    )
    seq = cfg.replay.slice_len if cfg.recurrent else None
    rb = make_replay_buffer(collect_frames + 1, None, slice_len=seq, pad=True)
    keys, ids = stored_keys(env, actor, critic), TrajectoryIds()
    collector = Collector(env, policy, frames_per_batch=cfg.collector.frames_per_batch, total_frames=collect_frames)
    t0, n = time.perf_counter(), 0
    for data in collector:
        rb.extend(ids.assign(data.reshape(-1)).select(*keys))
        n += data.numel()
    collect_fps = n / (time.perf_counter() - t0)
    collector.shutdown()

    def sample():
        return sample_batch(rb, o.batch_size, seq)

    batches = [sample() for _ in range(repeats + 3)]
    it = iter(batches)
    out = {
        "recipe": recipe,
        "batch": f"{o.batch_size} x {seq}" if cfg.recurrent else f"{o.batch_size}",
        "update_ms": _median_ms(lambda: learner.update(next(it)), repeats),
        "sample_ms": _median_ms(sample, repeats),
        "collect_fps": collect_fps,
    }
    if cfg.recurrent:
        _, reference = _reference_learner(cfg, env)
        flat = rb.sample(o.batch_size * seq)
        out["reference_ms"] = _median_ms(lambda: reference(flat), repeats)
    if train_frames:
        bare = ["optim.actor_delay_frames=0", "pretrain.episodes=0", "pretrain.demos=null"]
        out["train_fps"] = _train_fps(recipe, [*overrides, *bare], train_frames)
        if cfg.recurrent:
            out["reference_train_fps"] = _reference_loop(cfg, train_frames)
        if cfg.pretrain.enabled:  # the recipe's own loop: expert share, BC term, DAgger labels; a token pretraining
            token = ["pretrain.episodes=200", "pretrain.bc_steps=50", "pretrain.critic_steps=20"]
            if cfg.pretrain.dagger_rounds:
                token += ["pretrain.dagger_rounds=1", "pretrain.dagger_frames=2048", "pretrain.dagger_bc_steps=20"]
            out["recipe_fps"] = _train_fps(recipe, [*overrides, "optim.actor_delay_frames=0", *token], train_frames)
    return out


def bench_ppo(recipe: str, repeats: int, train_frames: int, overrides: list[str] = ()) -> dict:
    """One PPO step (a minibatch of ``optim.batch_size`` env rows, or transitions), collection, the training loop.

    The step is the recipe's: ``ClipPPOLoss`` on a minibatch of one collected batch (GAE computed once), backward,
    gradient clip, Adam. For ``lstm_ppo`` the reference is the same step with the LSTMs as torchrl's ``LSTMModule``
    (which packs the pieces of a sequence with resets inside; the recipe pads and unrolls them together).
    """
    cfg = load_recipe(recipe, overrides)
    o = cfg.optim
    env = _recipe_env(cfg)
    m = cfg.model
    actor, value, _, _ = ppo_networks(
        env,
        recurrent=cfg.recurrent,
        hidden=list(m.hidden),
        lstm_hidden=m.lstm_hidden,
        actor_layers=m.actor_layers,
        critic_layers=m.critic_layers,
        frame=m.frame,
        shortcut=m.shortcut,
    )
    frames = cfg.collector.frames_per_batch
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=2 * frames)
    t0 = time.perf_counter()
    batches = [data.clone() for data in collector]
    collect_fps = 2 * frames / (time.perf_counter() - t0)
    collector.shutdown()
    data = batches[-1]  # a batch of the running env (the first one starts from a reset of every row)

    def stepper(actor: torch.nn.Module, value: torch.nn.Module):
        loss, gae = ppo_loss(
            actor, value, gamma=o.gamma, lmbda=o.gae_lambda, clip_epsilon=o.clip_epsilon, entropy_coef=o.entropy_coef
        )
        gae.deactivate_vmap = cfg.recurrent
        params = [*actor.parameters(), *value.parameters()]
        optim = torch.optim.Adam(params, lr=o.lr_actor)
        batch = data.clone()
        with torch.no_grad(), set_recurrent_mode(cfg.recurrent):
            gae(batch)
        rows = batch if cfg.recurrent else batch.reshape(-1)
        minibatches = iter([rows[idx] for idx in torch.randperm(rows.shape[0]).split(o.batch_size)] * (repeats + 3))

        def step() -> None:
            with set_recurrent_mode(cfg.recurrent):
                out = loss(next(minibatches))
            total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
            optim.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, o.max_grad_norm)
            optim.step()

        return step

    out = {
        "recipe": recipe,
        "batch": f"{o.batch_size} x {data.shape[-1]}" if cfg.recurrent else f"{o.batch_size}",
        "update_ms": _median_ms(stepper(actor, value), repeats),
        "collect_fps": collect_fps,
    }
    if cfg.recurrent:
        out["reference_ms"] = _median_ms(stepper(_torchrl_lstms(actor), _torchrl_lstms(value)), repeats)
    if train_frames:
        out["train_fps"] = _train_fps(recipe, list(overrides), train_frames)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--recipes", nargs="+", default=["lstm_ddpg_supervised", "lstm_ddpg", "ddpg", "lstm_ppo", "ppo"]
    )
    parser.add_argument("--repeats", type=int, default=30, help="updates timed per recipe (median)")
    parser.add_argument("--collect-frames", type=int, default=16384, help="frames collected to fill the buffer")
    parser.add_argument("--train-frames", type=int, default=0, help="frames of a short training run (0: none)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="overrides for every recipe")
    args = parser.parse_args()
    for recipe in args.recipes:  # every config error before any measurement
        load_recipe(recipe, args.set)
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} threads; medians of {args.repeats} updates; overrides {args.set}")
    for recipe in args.recipes:
        if load_recipe(recipe, args.set).algorithm in ("ppo", "lstm_ppo"):
            r = bench_ppo(recipe, args.repeats, args.train_frames, args.set)
        else:
            r = bench(recipe, args.repeats, args.collect_frames, args.train_frames, args.set)
        line = f"{r['recipe']:<22} batch {r['batch']:<8} update {r['update_ms']:6.1f} ms"
        if "reference_ms" in r:
            line += f" (reference {r['reference_ms']:6.1f} ms, {r['reference_ms'] / r['update_ms']:.1f}x)"
        if "sample_ms" in r:  # PPO steps on the collected batch: no sampling
            line += f"  sample {r['sample_ms']:5.1f} ms"
        line += f"  collect {r['collect_fps']:7.0f} frames/s"
        if "train_fps" in r:
            line += f"  train {r['train_fps']:6.0f} frames/s"
        if "recipe_fps" in r:
            line += f" (with the expert share, BC term and labels: {r['recipe_fps']:6.0f})"
        if "reference_train_fps" in r:
            ratio = r["train_fps"] / r["reference_train_fps"]
            line += f"  reference loop {r['reference_train_fps']:6.0f} frames/s ({ratio:.1f}x)"
        print(line, flush=True)


if __name__ == "__main__":
    main()
