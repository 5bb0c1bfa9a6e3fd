"""End-to-end smoke tests of ``recipes/train_ppo.py`` (PPO and recurrent PPO) on tiny budgets."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest
import torch

from plume_rl.evaluation import evaluate
from plume_rl.runs import Checkpointer, create_run_dir, save_config
from plume_rl.training.recipe import load_recipe

SCRIPT = Path(__file__).resolve().parent.parent / "recipes" / "train_ppo.py"

TINY = [
    "scenario=steady",
    "env.num_envs=4",
    "env.overrides.max_steps=30",
    "collector.frames_per_batch=128",
    "collector.total_frames=256",
    "optim.ppo_epochs=1",
    "eval.episodes=8",
    "eval.num_envs=8",
]


@pytest.fixture(scope="module")
def train_ppo():
    spec = importlib.util.spec_from_file_location("train_ppo", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(train_ppo, tmp_path: Path, recipe: str, extra: list[str], *, resume_dir: Path | None = None):
    cfg = load_recipe(recipe, TINY + extra)
    if resume_dir is None:
        run_dir = create_run_dir(cfg.name, tmp_path)
        save_config(run_dir, cfg)
        return run_dir, train_ppo.main(cfg, run_dir)
    return resume_dir, train_ppo.main(cfg, resume_dir, resume=True)


def _episodes(run_dir: Path) -> list[dict]:
    with (run_dir / "episodes.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def _metric_steps(run_dir: Path, key: str) -> list[int]:
    with (run_dir / "metrics.csv").open(newline="") as f:
        return [int(r["step"]) for r in csv.DictReader(f) if r["key"] == key]


def _check_outputs(run_dir: Path, summary: dict) -> None:
    for name in ("policy.pt", "episodes.csv", "metrics.csv", "eval/summary.json", "learning_curve.png"):
        assert (run_dir / name).is_file(), name
    assert summary["episodes"] == 8
    assert 0.0 <= summary["success_rate"] <= 1.0
    rows = _episodes(run_dir)
    assert rows and list(rows[0]) == ["episode", "outcome", "steps", "reward"]
    assert [int(r["episode"]) for r in rows] == list(range(1, len(rows) + 1))
    assert all(1 <= int(r["steps"]) <= 30 for r in rows)
    keys = {r["key"] for r in csv.DictReader((run_dir / "metrics.csv").open(newline=""))}
    assert {"train/loss_objective", "train/loss_critic", "train/loss_entropy", "time/fps"} <= keys
    assert "train/success_rate" in keys
    # the saved policy file evaluates on its own
    report = evaluate(str(run_dir / "policy.pt"), "steady", episodes=4, num_envs=4, overrides={"max_steps": 30})
    assert len(report.records) == 4


def test_ppo_mlp(train_ppo, tmp_path):
    run_dir, summary = _run(train_ppo, tmp_path, "ppo", ["env.history=0"])
    _check_outputs(run_dir, summary)
    assert Checkpointer(run_dir).last_step() == 256


def test_ppo_mlp_with_history(train_ppo, tmp_path):
    run_dir, summary = _run(train_ppo, tmp_path, "ppo", ["env.history=2"])
    _check_outputs(run_dir, summary)


def test_lstm_ppo(train_ppo, tmp_path):
    run_dir, summary = _run(train_ppo, tmp_path, "lstm_ppo", ["model.lstm_hidden=16", "model.hidden=[16]"])
    _check_outputs(run_dir, summary)


def test_lstm_ppo_with_the_window_and_the_shortcut(train_ppo, tmp_path):
    extra = ["model.lstm_hidden=16", "model.hidden=[16]", "env.history=2", "model.shortcut=true"]
    run_dir, summary = _run(train_ppo, tmp_path, "lstm_ppo", extra)
    _check_outputs(run_dir, summary)  # the policy file rebuilds the actor with both
    kwargs = torch.load(run_dir / "policy.pt", weights_only=False)["builder_kwargs"]
    assert kwargs["in_key"] == ["observation", "history"] and kwargs["shortcut"] is True


@pytest.mark.parametrize("recipe", ["ppo", "lstm_ppo"])
def test_resume_continues_counters_and_logs(train_ppo, tmp_path, recipe):
    extra = ["env.history=0"] if recipe == "ppo" else ["model.lstm_hidden=16", "model.hidden=[16]"]
    run_dir, _ = _run(train_ppo, tmp_path, recipe, extra)
    first = _episodes(run_dir)
    first_updates = torch.load(Checkpointer(run_dir).path(256), weights_only=True)["counters"]["updates"]

    _, summary = _run(train_ppo, tmp_path, recipe, [*extra, "collector.total_frames=384"], resume_dir=run_dir)
    _check_outputs(run_dir, summary)
    ckpt = Checkpointer(run_dir)
    assert ckpt.last_step() == 384
    counters = torch.load(ckpt.path(384), weights_only=True)["counters"]
    assert counters["frames"] == 384
    assert counters["updates"] > first_updates
    rows = _episodes(run_dir)
    assert rows[: len(first)] == first  # appended, not rewritten
    assert len(rows) > len(first)
    assert counters["episodes"] == len(rows)
    # one batch more, logged once per step
    assert _metric_steps(run_dir, "time/fps") == [128, 256, 384]
    # the first finish is kept aside, not overwritten
    assert (run_dir / "policy-step-256.pt").is_file()
    assert (run_dir / "eval-step-256" / "summary.json").is_file()


def test_ppo_on_a_scenario_mixture_checkpoints_every_blocks_generator(train_ppo, tmp_path):
    run_dir, summary = _run(
        train_ppo, tmp_path, "ppo", ["env.history=0", "env.num_envs=8", "env.scenarios=[steady, meander]"]
    )
    _check_outputs(run_dir, summary)
    saved = torch.load(Checkpointer(run_dir).path(256), weights_only=True)["rng"]["generators"]
    assert set(saved) == {"env", "env.1"}


def test_resume_without_checkpoint_fails(train_ppo, tmp_path):
    cfg = load_recipe("ppo", [*TINY, "env.history=0"])
    run_dir = create_run_dir(cfg.name, tmp_path)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train_ppo.main(cfg, run_dir, resume=True)


def test_time_cap_stops_training_and_says_so(train_ppo, tmp_path):
    run_dir, summary = _run(train_ppo, tmp_path, "ppo", ["env.history=0", "collector.time_budget_min=1e-6"])
    assert Checkpointer(run_dir).last_step() == 128  # one batch, then the safety cap is hit
    assert (run_dir / "policy.pt").is_file()
    assert summary["training"]["stopped_by"] == "time cap" and summary["training"]["frames"] == 128
    _, full = _run(train_ppo, tmp_path, "ppo", ["env.history=0"])
    assert full["training"]["stopped_by"] == "frames" and full["training"]["frames"] == 256


@pytest.mark.parametrize("recipe", ["ppo", "lstm_ppo"])
def test_ppo_starts_from_a_cloned_actor(train_ppo, tmp_path, recipe):
    extra = ["env.history=0"] if recipe == "ppo" else ["model.lstm_hidden=16", "model.hidden=[16]"]
    extra += ["pretrain.episodes=6", "pretrain.expert=surge-cast", "pretrain.bc_steps=150", "pretrain.num_envs=8"]
    extra += ["optim.actor_delay_frames=128", "eval.every_frames=128", "eval.interim_episodes=4", "eval.keep_best=true"]
    extra += ["model.frame=upflow", "eval.finalists=1"]  # the BC block clones the upflow-frame Gaussian actor too
    run_dir, summary = _run(train_ppo, tmp_path, recipe, extra)
    _check_outputs(run_dir, summary)
    with (run_dir / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    bc = [float(r["value"]) for r in rows if r["key"] == "pretrain/loss_bc"]
    assert len(bc) >= 2 and bc[-1] < bc[0]  # the same BC block as the DDPG recipes cloned the expert
    assert [r for r in rows if r["key"] == "pretrain/success_rate"]  # the clone was validated
    # while frames <= actor_delay_frames only the value network learned: no policy loss was applied
    learns = [float(r["value"]) for r in rows if r["key"] == "train/actor_learns"]
    assert learns == [0.0, 1.0]
    meta = torch.load(run_dir / "policy.pt", weights_only=False)["metadata"]
    assert meta["selected"] == "best validation" and (run_dir / "policy-last.pt").is_file()
    assert torch.load(run_dir / "policy.pt", weights_only=False)["builder_kwargs"]["frame"] == "upflow"


@pytest.mark.parametrize("recipe", ["ppo", "lstm_ppo"])
def test_anneal_lr_decays_both_learning_rates_linearly_over_the_budget(train_ppo, tmp_path, recipe):
    extra = ["env.history=0"] if recipe == "ppo" else ["model.lstm_hidden=16", "model.hidden=[16]"]
    extra += ["collector.total_frames=384", "optim.lr_actor=3e-4", "optim.lr_critic=1e-3"]
    run_dir, _ = _run(train_ppo, tmp_path, recipe, [*extra, "optim.anneal_lr=true"])
    with (run_dir / "metrics.csv").open(newline="") as f:
        lrs = [float(r["value"]) for r in csv.DictReader(f) if r["key"] == "train/lr_actor"]
    assert lrs == pytest.approx([3e-4, 2e-4, 1e-4])  # set before each batch of 128 from the frames before it
    groups = torch.load(Checkpointer(run_dir).path(384), weights_only=True)["modules"]["optim"]["param_groups"]
    assert [g["lr"] for g in groups] == pytest.approx([1e-4, 1e-3 / 3])  # what the last batch's steps used
    constant, _ = _run(train_ppo, tmp_path, recipe, extra)  # off: the rates stay the recipe's
    groups = torch.load(Checkpointer(constant).path(384), weights_only=True)["modules"]["optim"]["param_groups"]
    assert [g["lr"] for g in groups] == pytest.approx([3e-4, 1e-3])


def test_checkpoint_every_sets_the_checkpoint_cadence_and_the_last_batch_is_kept(train_ppo, tmp_path):
    extra = ["env.history=0", "collector.total_frames=384", "collector.checkpoint_every=2"]
    run_dir, _ = _run(train_ppo, tmp_path, "ppo", extra)
    saved = sorted(p.name for p in (run_dir / "checkpoints").glob("step-*.pt"))
    assert saved == ["step-256.pt", "step-384.pt"]  # after batch 2, and after the last (batch 3)
    assert Checkpointer(run_dir).last_step() == 384


def test_ppo_networks_read_the_window_and_refuse_a_shortcut_for_the_mlp():
    from plume_rl.training.blocks import ppo_networks, training_env

    env = training_env("paper", 4, seed=0, history=8)
    actor, value, builder, kwargs = ppo_networks(env, recurrent=True, hidden=[16], lstm_hidden=8, shortcut=True)
    assert builder == "plume_rl.modules:lstm_gaussian_actor"
    assert kwargs["in_key"] == ["observation", "history"] and kwargs["shortcut"] is True
    assert {"actor_rec", "value_rec"} <= set(env.observation_spec.keys())  # the primers, appended to the env
    with pytest.raises(ValueError, match="shortcut is for the LSTM networks"):
        ppo_networks(training_env("paper", 4, seed=0), recurrent=False, hidden=[16], shortcut=True)
