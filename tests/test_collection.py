"""Distributed collection (``collector.workers`` / ``collector.backend``): MultiSyncCollector and RayCollector.

Each worker steps an env of its own built by ``WorkerEnv``; the policy's weights and the exploration's annealed noise
reach the workers through ``update_policy_weights_``; ``merged_batches`` keeps trajectory ids distinct.
"""

import os
import pickle

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import check_env_specs

from plume_rl.config import ConfigError
from plume_rl.demos import TRAJ_KEY
from plume_rl.modules import make_primers
from plume_rl.training.blocks import ddpg_networks, exploration_module, training_env
from plume_rl.training.collection import OverlappedCollector, WorkerEnv, make_collector, merged_batches
from plume_rl.training.recipe import load_recipe
from plume_rl.training.runner import train

ENV = dict(scenario="steady", num_envs=4, overrides={"max_steps": 40, "plume": {"spin_up": 20}})


def _setup():
    """The training env, an LSTM actor and critic trunk, plume-epsilon exploration, and the workers' env recipe."""
    env = training_env(ENV["scenario"], ENV["num_envs"], seed=3, overrides=ENV["overrides"])
    actor, critic, *_ = ddpg_networks(env, recurrent=True, hidden=[16], lstm_hidden=16)
    explore = exploration_module(
        "plume_epsilon", env.action_spec_unbatched, sigma_init=1.0, sigma_end=0.0, annealing_frames=100
    )
    policy = TensorDictSequential(actor, critic.trunk, explore)
    worker_env = WorkerEnv(**ENV, seed=0, primers=tuple(make_primers(actor, critic)))
    return env, actor, explore, policy, worker_env


def test_worker_env_pickles_and_matches_the_training_env():
    env, *_, worker_env = _setup()
    built = pickle.loads(pickle.dumps(worker_env))()
    check_env_specs(built, seed=0)
    assert built.observation_spec == env.observation_spec  # the recurrent states included
    assert ("actor_rec", "h") in built.observation_spec.keys(True)


def test_merged_batches_keep_worker_trajectories_apart():
    # two workers, 3 rows each, 4 steps; both count their trajectories from 0 (as Ray's actors do)
    ids = torch.tensor([[0, 0, 1, 1], [2, 2, 2, 2], [3, 4, 4, 4]])
    data = TensorDict({"collector": {"traj_ids": torch.stack([ids, ids])}, "x": torch.arange(24.0).view(2, 3, 4)})
    data.batch_size = [2, 3, 4]
    (merged,) = list(merged_batches([data]))
    assert merged.shape == (6, 4)
    assert torch.equal(merged["x"], torch.arange(24.0).view(6, 4))  # worker 0's rows, then worker 1's
    out = merged["collector", "traj_ids"]
    assert torch.equal(out[:3], ids * 2) and torch.equal(out[3:], ids * 2 + 1)
    # a single collector's [B, T] batch passes through as it is
    single = TensorDict({"collector": {"traj_ids": ids}}, batch_size=[3, 4])
    assert torch.equal(next(merged_batches([single]))["collector", "traj_ids"], ids)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(backend="mpi"), "backend must be one of"),
        (dict(workers=0), "workers must be an integer >= 1"),
        (dict(workers=3), "must be a multiple of the workers"),
        (dict(workers=2, worker_env=None), "need a worker_env"),
        (dict(overlap=True, backend="ray"), "overlap needs the local backend"),
    ],
)
def test_make_collector_rejects_bad_settings(kwargs, message):
    env, _, _, policy, worker_env = _setup()
    args = dict(worker_env=worker_env, frames_per_batch=64, total_frames=128) | kwargs
    with pytest.raises(ValueError, match=message):
        make_collector(env, policy, **args)


@pytest.mark.parametrize(
    "override, message",
    [
        ("collector.workers=3", r"frames_per_batch \(1024\) must be a multiple of collector.workers \(3\)"),
        ("collector.backend=slurm", "backend must be 'local' or 'ray', got 'slurm'"),
        ("collector.workers=0", "workers must be > 0"),
    ],
)
def test_bad_collector_settings_fail_at_load(override, message):
    with pytest.raises(ConfigError, match=message):
        load_recipe("lstm_ddpg", [override])


@pytest.mark.parametrize(
    "recipe, overrides, message",
    [
        ("lstm_ddpg", ["collector.overlap=true", "collector.backend=ray"], "overlap: true needs backend: local"),
        ("ppo", ["collector.overlap=true"], "collector.overlap.*not used by algorithm 'ppo'"),
        ("lstm_ppo", ["collector.overlap=true"], "collector.overlap.*not used by algorithm 'lstm_ppo'"),
        ("lstm_ddpg", ["collector.overlap=3"], "overlap"),
    ],
)
def test_bad_overlap_settings_fail_at_load(recipe, overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_recipe(recipe, overrides)


def _weights_reach_the_workers(backend):
    """Two workers collect; after zeroing the actor and annealing the noise away, every heading is exactly 0."""
    env, actor, explore, policy, worker_env = _setup()
    gen = torch.Generator().manual_seed(0)
    collector = make_collector(
        env, policy, worker_env=worker_env, workers=2, backend=backend, generator=gen,
        frames_per_batch=64, total_frames=192,
    )  # fmt: skip
    try:
        batches = []
        for i, data in enumerate(merged_batches(collector)):
            batches.append(data)
            if i == 0:
                with torch.no_grad():
                    for p in actor.parameters():
                        p.zero_()
                explore.step(1000)  # sigma 1 -> 0 and eps -> its end value
                explore.eps.zero_()
                collector.update_policy_weights_()
    finally:
        collector.shutdown()
    first, _, last = batches
    assert first.shape == last.shape == (2 * ENV["num_envs"], 8)  # 2 workers x 4 vehicles, 8 steps each
    assert first["action"].abs().max() > 0
    assert last["action"].abs().max() == 0  # the workers run the updated actor and the annealed exploration
    # the two workers stepped different plumes (seeds drawn from the generator) and their trajectories stay apart
    assert not torch.equal(first["observation"][:4], first["observation"][4:])
    ids = first["collector", "traj_ids"]
    assert not set(ids[:4].flatten().tolist()) & set(ids[4:].flatten().tolist())


def test_multisync_workers_get_the_new_weights_and_noise():
    _weights_reach_the_workers("local")


@pytest.mark.parametrize("workers", [1, 2])
def test_overlapped_collection_lags_the_weights_by_exactly_one_batch(workers):
    """Batch k + 1 is collected while the caller trains on batch k: it runs the weights of batch k's arrival."""
    env, actor, explore, policy, worker_env = _setup()
    gen, threads = torch.Generator().manual_seed(0), torch.get_num_threads()
    collector = make_collector(
        env, policy, worker_env=worker_env, workers=workers, generator=gen,
        frames_per_batch=32 * workers, total_frames=96 * workers, overlap=True,
    )  # fmt: skip
    assert isinstance(collector, OverlappedCollector)
    assert torch.get_num_threads() == max(1, min(threads, (os.cpu_count() or 1) - workers))  # the cores left
    try:
        batches = []
        for i, data in enumerate(merged_batches(collector)):
            batches.append(data)
            if i == 0:  # the "updates" on the first batch: a zero actor and no exploration noise
                with torch.no_grad():
                    for p in actor.parameters():
                        p.zero_()
                explore.step(1000)
                explore.eps.zero_()
                collector.update_policy_weights_()  # what the recipe calls; the weights leave with the next batch
    finally:
        collector.shutdown()
    assert torch.get_num_threads() == threads  # given back
    assert [b.shape for b in batches] == [(4 * workers, 8)] * 3
    first, second, third = batches
    assert first["action"].abs().max() > 0
    assert second["action"].abs().max() > 0  # collected during the first batch's updates, with the old weights
    assert third["action"].abs().max() == 0  # the first batch's updates reach the third batch
    ids = torch.cat([b["collector", "traj_ids"] for b in batches], 1)
    assert (ids >= 0).all()


def test_ray_workers_get_the_new_weights_and_noise(monkeypatch):
    pytest.importorskip("ray", reason="the scale-out extra (pip install -e '.[scale]') is not installed")
    monkeypatch.setenv("RAY_worker_niceness", "0")  # the actors at normal priority beside the test
    _weights_reach_the_workers("ray")


TINY = [
    "scenario=steady",
    "env.num_envs=4",
    "env.overrides.max_steps=40",
    "env.overrides.plume.spin_up=20",
    "collector.frames_per_batch=64",
    "collector.total_frames=256",
    "collector.checkpoint_every=1",
    "optim.updates_per_batch=2",
    "optim.batch_size=8",
    "replay.capacity=4000",
    "replay.slice_len=8",
    "eval.episodes=8",
    "eval.num_envs=8",
]


@pytest.mark.parametrize(
    "mode, workers",
    [
        pytest.param(["collector.workers=2"], 2, id="two-workers"),
        # the same worker machinery as two-workers (the labeller in the worker's copy); the overlap's own tests are
        # the lag and the reproducible run: this one (~80 s) is in the slow tier
        pytest.param(["collector.overlap=true"], 1, id="overlap", marks=pytest.mark.slow),
    ],
)
def test_supervised_recipe_with_collector_processes(tmp_path, monkeypatch, mode, workers):
    stored = []  # what went into the online replay buffer

    import plume_rl.training.replay

    real = plume_rl.training.replay.make_replay_buffer

    def recording(*args, **kwargs):
        rb = real(*args, **kwargs)
        stored.append(rb)
        return rb

    monkeypatch.setattr(plume_rl.training.replay, "make_replay_buffer", recording)
    over = [*TINY, *mode, "pretrain.episodes=8", "pretrain.bc_steps=20", "pretrain.critic_steps=5"]
    over += ["pretrain.num_envs=4", "pretrain.only_successful=false", "pretrain.dagger_rounds=1"]
    over += ["pretrain.dagger_frames=64", "pretrain.dagger_bc_steps=5", "eval.interim_episodes=8"]
    run_dir, summary = train("lstm_ddpg_supervised", over, root=tmp_path)
    assert summary["training"]["frames"] == 256 and (run_dir / "policy.pt").exists()
    online = stored[0][:]
    assert len(online) == 64 + 256  # the DAgger round, then the RL frames of the workers
    rl = online[64:]
    # every RL step was labelled by the expert in its worker's policy copy, and workers x 4 rows were stepped
    assert torch.isfinite(rl["expert_action"]).all()
    assert len(rl[TRAJ_KEY].unique()) >= 4 * workers


def test_lstm_ppo_recipe_on_two_ray_actors(tmp_path, monkeypatch):
    pytest.importorskip("ray", reason="the scale-out extra (pip install -e '.[scale]') is not installed")
    monkeypatch.setenv("RAY_worker_niceness", "0")
    over = ["scenario=steady", "env.num_envs=4", "env.overrides.max_steps=30", "collector.frames_per_batch=128"]
    over += ["collector.total_frames=256", "optim.ppo_epochs=1", "eval.episodes=8", "eval.num_envs=8"]
    over += ["collector.workers=2", "collector.backend=ray"]
    run_dir, summary = train("lstm_ppo", over, root=tmp_path)
    assert summary["training"]["frames"] == 256 and summary["episodes"] == 8
    rows = (run_dir / "episodes.csv").read_text().splitlines()[1:]
    assert len(rows) >= 8  # 2 actors x 4 vehicles x 32 steps: every 30-step episode ended at least once


@pytest.mark.parametrize("mode", [["collector.workers=2"], ["collector.overlap=true"]], ids=["two-workers", "overlap"])
def test_a_run_with_collector_processes_is_reproducible(tmp_path, mode):
    # each worker's process is seeded (its exploration noise too): the same seed gives the same policy; overlapped,
    # the policy lag is one batch however the processes are scheduled
    over = [*TINY, *mode, "collector.init_random_frames=0"]  # the actor acts and learns from the start
    states = []
    for name in ("a", "b"):
        run_dir, _ = train("lstm_ddpg", over, root=tmp_path / name)
        states.append(torch.load(run_dir / "policy.pt", weights_only=False)["state_dict"])
        assert (run_dir / "episodes.csv").read_text() == (tmp_path / "a" / "lstm_ddpg" / "episodes.csv").read_text()
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])


def test_exploration_factory_takes_the_random_heading_probabilities_from_the_recipe():
    x = load_recipe("lstm_ddpg_supervised", ["exploration.eps_init=0.05", "exploration.eps_end=0.01"]).exploration
    env = training_env(ENV["scenario"], 2, seed=3, overrides=ENV["overrides"])
    kw = dict(sigma_init=x.sigma_init, sigma_end=x.sigma_end, annealing_frames=100)
    explore = exploration_module(x.kind, env.action_spec_unbatched, eps_init=x.eps_init, eps_end=x.eps_end, **kw)
    assert explore.eps.item() == pytest.approx(0.05) and explore.eps_end.item() == pytest.approx(0.01)
    explore.step(100)
    assert explore.eps.item() == pytest.approx(0.01)
    default = exploration_module(x.kind, env.action_spec_unbatched, **kw)  # the module's 0.2 -> 0.02
    assert default.eps.item() == pytest.approx(0.2) and default.eps_end.item() == pytest.approx(0.02)
