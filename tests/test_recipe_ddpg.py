"""The DDPG recipes end to end with tiny budgets: outputs, supervised pretraining, resume after a kill, the CLI."""

import csv
import json
import os
import subprocess
import sys

import pytest
import torch

import plume_rl.training.collection
import plume_rl.training.finals
import plume_rl.training.replay
from plume_rl.cli import main
from plume_rl.demos import TRAJ_KEY
from plume_rl.envs import load_scenario
from plume_rl.evaluation import evaluate, read_training_log
from plume_rl.policies.policy_file import load_policy
from plume_rl.runs import Checkpointer, RunDirBusy
from plume_rl.training.dagger import EXPERT_ACTION_KEY
from plume_rl.training.losses import circular_distance
from plume_rl.training.replay import DISCOUNT_KEY, make_replay_buffer
from plume_rl.training.runner import train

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
    "eval.episodes=8",
    "eval.num_envs=8",
    "eval.workers=1",  # the waves in this process, where the tests' patches see them (test_evaluation_workers: 2)
]


#: A training reward only the training env pays: half a point per step without a detection. Returns under eq. 28
#: are whole numbers; training returns with steps off the plume are not.
STEP_COST = {"no_detection": -0.5}

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture
def buffers(monkeypatch):
    """Every replay buffer the recipe makes, in the order it makes them."""
    made = []

    def recording(*args, **kwargs):
        made.append(make_replay_buffer(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(plume_rl.training.replay, "make_replay_buffer", recording)
    return made


def _outputs_ok(run_dir):
    for name in ("config.yaml", "policy.pt", "episodes.csv", "metrics.csv", "eval/summary.json"):
        assert (run_dir / name).is_file(), name
    assert json.loads((run_dir / "eval" / "summary.json").read_text())["summary"]["episodes"] == 8
    # the trained policy goes through the same evaluation path as every other policy
    report = evaluate(str(run_dir / "policy.pt"), "steady", episodes=4, num_envs=4, overrides={"max_steps": 40})
    assert len(report.records) == 4


@pytest.mark.parametrize(
    ("recipe", "exploration"), [("ddpg", "gaussian"), ("ddpg", "ou"), ("lstm_ddpg", "plume_epsilon")]
)
def test_recipe_runs_end_to_end(recipe, exploration, tmp_path):
    extra = [f"exploration.kind={exploration}"] + (["env.history=2"] if recipe == "ddpg" else ["replay.slice_len=8"])
    if exploration == "ou":  # training rewards: the training env's only; the evaluation keeps eq. 28
        extra += [f"env.train_reward.{k}={v}" for k, v in STEP_COST.items()]
    run_dir, summary = train(recipe, TINY + extra, root=tmp_path)
    assert 0.0 <= summary["success_rate"] <= 1.0
    _outputs_ok(run_dir)
    log = read_training_log(run_dir / "episodes.csv")
    assert len(log.success) >= 1
    if exploration == "ou":
        assert any(r != round(r) for r in log.reward)  # the step cost was paid in training
        evaluated = [float(r["reward"]) for r in csv.DictReader((run_dir / "eval" / "episodes.csv").open())]
        assert all(r == round(r) for r in evaluated)  # and not in the evaluation
    assert (run_dir / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"


def test_supervised_recipe_pretrains_from_the_expert(tmp_path, monkeypatch, buffers):
    validated = []  # the weights of every actor validated, scored by the order of the calls

    def scoring(actor, **_):
        validated.append(torch.cat([v.detach().flatten() for v in actor.state_dict().values()]))
        success = [0.75, 0.25][len(validated) - 1] if len(validated) <= 2 else 0.5
        return {"success_rate": success, "mean_steps": 50.0}

    monkeypatch.setattr(plume_rl.training.finals, "validation_summary", scoring)
    over = [*TINY, "replay.slice_len=8", "pretrain.episodes=8", "pretrain.bc_steps=300", "pretrain.critic_steps=10"]
    over += ["pretrain.expert_frames=256", "pretrain.only_successful=false", "pretrain.num_envs=4"]
    over += ["pretrain.dagger_rounds=1", "pretrain.dagger_frames=64", "pretrain.dagger_bc_steps=5"]
    over += ["eval.interim_episodes=8"]
    run_dir, _ = train("lstm_ddpg_supervised", over, root=tmp_path)
    _outputs_ok(run_dir)
    # the expert's demonstrations were collected into the run, with negative ids
    meta = json.loads((run_dir / "demos" / "demos.json").read_text())
    assert meta["expert"] == "surge-cast" and meta["episodes"] == 8 and meta["id_range"][1] == -1
    # ... and fill the expert buffer (made anew whenever its LSTM states are recomputed): every transition, the 8
    # trajectories -1 ... -8; the online buffer has none
    online, expert = buffers[0], buffers[-1]
    ids = expert[:][TRAJ_KEY]
    assert len(expert) == meta["steps"] and sorted(ids.unique().tolist()) == list(range(-8, 0))
    assert (online[:][TRAJ_KEY] >= 0).all()
    # the DAgger round: the clone drove (its 64 frames come first in the online buffer), surge/cast labelled every
    # step with a heading of its own, and the labels go on during RL
    stored = online[:]
    labels, actions = stored[EXPERT_ACTION_KEY].squeeze(-1), stored["action"].squeeze(-1)
    assert len(stored) == 64 + 256 and labels.abs().max() <= torch.pi
    assert (circular_distance(labels, actions) > 1e-3).any()
    # plain BC (round 0, scored 0.75 here) and the DAgger round (0.25) were validated, and only they, before the two
    # finalists (both rounds) were scored again at the end: the clone RL starts from is round 0's (the actor waits
    # optim.actor_delay_frames, so the last actor still has its weights)
    assert _metric(run_dir, "pretrain/dagger_success_rate") == [0.75, 0.25]
    assert _metric(run_dir, "pretrain/success_rate") == [0.75] and len(validated) == 4
    assert not torch.equal(validated[0], validated[1])
    assert torch.equal(validated[2], validated[0]) and torch.equal(validated[3], validated[1])
    last = torch.load(run_dir / "policy-last.pt", weights_only=False)["state_dict"]
    assert torch.equal(torch.cat([v.flatten() for v in last.values()]), validated[0])
    # behaviour cloning lowered the BC loss
    rows = [line.split(",") for line in (run_dir / "metrics.csv").read_text().splitlines()[1:]]
    bc = [float(v) for _, k, v in rows if k == "pretrain/loss_bc"]
    # the first 4 rows are the 300 BC steps on the demonstrations (logged every 100 and at the last); the DAgger
    # round's 5 steps (2 rows) add the labelled rollouts to the loss
    assert len(bc) == 4 + 2 and bc[3] < bc[0]


def test_n_step_transitions_fill_the_replay_buffer(tmp_path, buffers):
    train("ddpg", [*TINY, "env.history=2", "replay.n_steps=3", "optim.gamma=0.5"], root=tmp_path)
    stored = buffers[0][:]
    assert len(stored) == 256
    # every window is 3 steps, but where an episode ends (or the collected batch does) within 2 steps
    discount = stored[DISCOUNT_KEY].squeeze(-1)
    assert set(discount.unique().tolist()) <= {0.5, 0.25, 0.125} and (discount == 0.125).float().mean() > 0.8
    # each transition's next observation is the one at the window's end: without a detection in between, the time
    # since the last detection (entry 4 of the observation, in units of lost_after) is 3 s on
    lost_after = load_scenario("steady").lost_after
    obs, nxt = (stored[k][:, 4] * lost_after for k in ("observation", ("next", "observation")))
    full = (discount == 0.125) & (nxt > 3.5)
    assert full.any() and torch.allclose((nxt - obs)[full], torch.full_like(nxt[full], 3.0), atol=1e-4)


def _metric(run_dir, key):
    rows = [line.split(",") for line in (run_dir / "metrics.csv").read_text().splitlines()[1:]]
    return [float(v) for _, k, v in rows if k == key]


def test_upflow_frame_bc_term_actor_delay_and_keep_best(tmp_path):
    over = [
        *TINY,
        "replay.slice_len=8",
        "pretrain.episodes=8",
        "pretrain.bc_steps=20",
        "pretrain.critic_steps=5",
        "pretrain.num_envs=8",
        "pretrain.dagger_rounds=0",
    ]
    over.append("pretrain.only_successful=false")
    over += ["model.frame=upflow", "pretrain.bc_weight=1.0", "pretrain.expert_frames=10000"]
    over += ["optim.actor_delay_frames=128", "eval.every_frames=64", "eval.interim_episodes=8", "eval.keep_best=true"]
    over += ["eval.finalists=2", "eval.finalist_episodes=6"]
    run_dir, summary = train("lstm_ddpg_supervised", over, root=tmp_path)
    _outputs_ok(run_dir)
    # the actor (and its BC term) only learns after the first 128 frames: 2 of the 4 batches
    assert len(_metric(run_dir, "train/loss_actor")) == len(_metric(run_dir, "train/loss_bc")) == 2
    assert len(_metric(run_dir, "train/loss_value")) == 4
    # policy.pt is the best of the two best actors by validation, scored again on 6 episodes of their own; the last
    # actor is kept beside it
    validation = _metric(run_dir, "eval/validation_success_rate")
    assert len(validation) == 4
    best = torch.load(run_dir / "policy.pt", weights_only=False)["metadata"]
    finalists = best["finalists"]
    assert best["selected"] == "best finalist" and len(finalists) == 2 and summary["training"]["finalists"] == finalists
    assert (
        sorted(f["validation"] for f in finalists)
        == sorted(validation + [_metric(run_dir, "pretrain/success_rate")[0]])[-2:]
    )
    chosen = max(finalists, key=lambda f: (f["finalist"], f["validation"]))
    assert best["validation_success_rate"] == chosen["validation"] and all(
        round(f["finalist"] * 6, 6) % 1 == 0 for f in finalists
    )
    assert torch.load(run_dir / "policy-last.pt", weights_only=False)["metadata"]["selected"] == "last"


def test_the_weight_average_is_a_candidate_and_a_policy_file(tmp_path):
    over = [*TINY, "replay.slice_len=8", "eval.every_frames=64", "eval.interim_episodes=8", "eval.keep_best=true"]
    over += [
        "eval.finalists=2",
        "eval.finalist_episodes=6",
        "eval.average_decay=0.5",
        "collector.init_random_frames=64",
    ]
    run_dir, summary = train("lstm_ddpg", over, root=tmp_path)
    _outputs_ok(run_dir)
    actor_scores = _metric(run_dir, "eval/validation_success_rate")
    average_scores = _metric(run_dir, "eval/validation_success_rate_average")
    assert len(actor_scores) == len(average_scores) == 4
    # the finalists are the two best of both series, each with where it came from
    finalists = summary["training"]["finalists"]
    assert sorted(f["validation"] for f in finalists) == sorted(actor_scores + average_scores)[-2:]
    assert {f["source"] for f in finalists} <= {"actor", "average"}
    average = torch.load(run_dir / "policy-average.pt", weights_only=False)
    last = torch.load(run_dir / "policy-last.pt", weights_only=False)
    assert average["metadata"]["selected"] == "weight average" and average["metadata"]["average_decay"] == 0.5
    weights = [k for k in last["state_dict"] if k.endswith("weight")]
    assert any(not torch.equal(average["state_dict"][k], last["state_dict"][k]) for k in weights)
    # the average is in the checkpoint, so a resumed run goes on averaging from where it was
    state = Checkpointer(run_dir).load_last()
    assert "average" in state["modules"] and any(k.startswith("average.") for k in state["modules"]["average"])


class _Killed(RuntimeError):
    pass


_HOLDER = """
import sys, time
from plume_rl.runs import hold_run_dir
with hold_run_dir(sys.argv[1]):
    print("held", flush=True)
    time.sleep(120)
"""


def test_resume_after_a_kill_continues_the_run(tmp_path, monkeypatch):
    real = plume_rl.training.collection.Collector

    class DyingCollector(real):
        def __iter__(self):
            for i, batch in enumerate(super().__iter__()):
                if i == 3:
                    raise _Killed("killed")
                yield batch

    monkeypatch.setattr(plume_rl.training.collection, "Collector", DyingCollector)
    over = [*TINY, "replay.slice_len=8", "collector.total_frames=512"]
    with pytest.raises(_Killed):
        train("lstm_ddpg", over, root=tmp_path)
    run_dir = tmp_path / "lstm_ddpg"
    assert Checkpointer(run_dir).last_step() == 192 and not (run_dir / "policy.pt").exists()
    episodes_before = len(read_training_log(run_dir / "episodes.csv").success)
    monkeypatch.setattr(plume_rl.training.collection, "Collector", real)
    if os.name == "posix":  # a training still writing there (here: a process holding the folder) is refused first
        holder = subprocess.Popen(
            [sys.executable, "-c", _HOLDER, str(run_dir)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        assert holder.stdout.readline().strip() == b"held"
        before = {p: p.stat().st_mtime_ns for p in run_dir.rglob("*") if p.is_file()}
        with pytest.raises(RunDirBusy, match=rf"pid {holder.pid}"):
            train(resume=run_dir)
        assert {p: p.stat().st_mtime_ns for p in run_dir.rglob("*") if p.is_file()} == before
        holder.kill()  # SIGKILL: the kernel releases its lock
        holder.wait()
    run_dir2, _ = train(resume=run_dir)
    assert run_dir2 == run_dir
    state = Checkpointer(run_dir).load_last()
    assert state["counters"]["frames"] == 512  # 192 before the kill + the remaining 320
    log = read_training_log(run_dir / "episodes.csv")  # episode numbers continue, none repeated
    assert len(log.success) >= episodes_before
    _outputs_ok(run_dir)


def test_a_scenario_mixture_trains_checkpoints_every_blocks_generator_and_resumes(tmp_path, monkeypatch):
    real = plume_rl.training.collection.Collector

    class DyingCollector(real):
        def __iter__(self):
            for i, batch in enumerate(super().__iter__()):
                if i == 3:  # after 48 steps of every vehicle: episodes (40 steps at most) have ended
                    raise _Killed("killed")
                yield batch

    monkeypatch.setattr(plume_rl.training.collection, "Collector", DyingCollector)
    over = [*TINY, "env.history=2", "env.scenarios=[steady, meander]"]  # env.overrides apply to each scenario
    with pytest.raises(_Killed):
        train("ddpg", over, root=tmp_path)
    run_dir = tmp_path / "ddpg"
    saved = Checkpointer(run_dir).load_last()["rng"]["generators"]
    assert set(saved) == {"env", "env.1"} and not torch.equal(saved["env"], saved["env.1"])
    monkeypatch.setattr(plume_rl.training.collection, "Collector", real)
    train(resume=run_dir)
    assert Checkpointer(run_dir).load_last()["counters"]["frames"] == 256
    _outputs_ok(run_dir)


def test_train_cli_and_bad_input(tmp_path, capsys):
    assert (
        main(["train", "ddpg", *TINY, "env.history=2", "--root", str(tmp_path), "--rerun", "--rerun-episodes", "2"])
        == 0
    )
    assert "success rate" in capsys.readouterr().out
    # --rerun: the final policy's first evaluation episodes, recorded in the run folder
    from rerun.chunk import RrdReader

    entities = {c.entity_path for c in RrdReader(tmp_path / "ddpg" / "episodes.rrd").stream().to_chunks()}
    assert {"/episode_000/world/map/vehicle", "/episode_001/world/map/vehicle"} <= entities
    # evaluating the run on other vehicles per wave than its own test report's is other episodes: a warning says so
    run, same = str(tmp_path / "ddpg"), ["--scenario", "steady", "--set", "max_steps=40", "--set", "plume.spin_up=20"]
    for num_envs, warned in (("4", True), ("8", False)):
        out = str(tmp_path / "evals" / num_envs)
        assert main(["evaluate", run, *same, "--episodes", "8", "--num-envs", num_envs, "--out", out]) == 0
        err = capsys.readouterr().err
        assert ("with 8 vehicles per wave" in err and "num_envs=8 (--num-envs 8)" in err) is warned
    assert main(["train", "ddpg", "optim.lr_actr=1", "--root", str(tmp_path)]) == 2
    assert "optim.lr_actr" in capsys.readouterr().err
    assert main(["train", "nope", "--root", str(tmp_path)]) == 2
    assert main(["train", "--resume", str(tmp_path / "missing")]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ddpg", "evals"]  # bad input made no run folder


def test_fused_plume_loops_run_in_training_only(tmp_path, monkeypatch):
    import plume_rl.physics.fused as fused

    calls = []
    real_advance = fused.advance_on_grid_fused

    def counting(*args, **kwargs):
        calls.append(1)
        return real_advance(*args, **kwargs)

    monkeypatch.setattr(fused, "advance_on_grid_fused", counting)
    evaluated = []  # the scenario overrides of every evaluation
    real_evaluate = plume_rl.training.finals.evaluate

    def recording(*args, overrides=None, **kwargs):
        evaluated.append((len(calls), overrides))
        return real_evaluate(*args, overrides=overrides, **kwargs)

    monkeypatch.setattr(plume_rl.training.finals, "evaluate", recording)
    run_dir, _ = train("ddpg", [*TINY, "scenario=paper", "env.history=2", "env.fused=true"], root=tmp_path)
    _outputs_ok(run_dir)
    # the training env stepped the fused loops; the final evaluation ran the scenario's own kernels
    assert evaluated and calls and all(n == len(calls) for n, _ in evaluated)
    assert all("fused" not in o.get("plume", {}) for _, o in evaluated)


def test_fused_validation_keeps_the_test_on_the_protocols_kernels(tmp_path, monkeypatch):
    import plume_rl.physics.fused as fused

    calls = []  # fused filament steps
    real_advance = fused.advance_on_grid_fused

    def counting(*args, **kwargs):
        calls.append(1)
        return real_advance(*args, **kwargs)

    monkeypatch.setattr(fused, "advance_on_grid_fused", counting)
    evaluated = []  # (seed, scenario overrides, fused steps it ran) of every evaluation
    real_evaluate = plume_rl.training.finals.evaluate

    def recording(*args, seed, overrides=None, **kwargs):
        before = len(calls)
        report = real_evaluate(*args, seed=seed, overrides=overrides, **kwargs)
        evaluated.append((seed, overrides, len(calls) - before))
        return report

    monkeypatch.setattr(plume_rl.training.finals, "evaluate", recording)
    over = [*TINY, "scenario=paper", "eval.every_frames=128", "eval.interim_episodes=8", "eval.keep_best=true"]
    over += ["eval.finalists=2", "eval.finalist_episodes=6", "eval.fused=true"]
    run_dir, summary = train("ddpg", over, root=tmp_path)
    _outputs_ok(run_dir)
    # two validations and two finalists on the fused plume (seeds 1 and 2), then the test (seed 0) on the scenario's
    assert [s for s, _, _ in evaluated] == [1, 1, 2, 2, 0]
    assert [bool(o.get("plume", {}).get("fused")) for _, o, _ in evaluated] == [True] * 4 + [False]
    assert all(n > 0 for _, _, n in evaluated[:4]) and evaluated[4][2] == 0  # the loops ran where they were asked
    assert len(calls) == sum(n for _, _, n in evaluated)  # and nowhere else: the training env is the scenario's
    assert len(summary["training"]["finalists"]) == 2


def test_extra_features_reach_the_training_env_demonstrations_policy_file_and_evaluation(tmp_path, buffers):
    over = [*TINY, "env.history=2", "env.extra_features=[ever_detected]", "eval.interim_episodes=4"]
    over += ["eval.every_frames=128", "eval.keep_best=true", "pretrain.episodes=4", "pretrain.num_envs=4"]
    over += ["pretrain.bc_steps=2", "pretrain.critic_steps=2", "pretrain.only_successful=false"]
    run_dir, _ = train("ddpg", over, root=tmp_path)
    # the training env and the expert's demonstrations both carry the feature: 10 entries, 2 pairs of 11 in history
    for rb in buffers:
        stored = rb[:]
        assert stored["observation"].shape[-1] == 10 and stored["history"].shape[-1] == 22
        assert set(stored["observation"][:, -1].unique().tolist()) <= {0.0, 1.0}
    meta = json.loads((run_dir / "demos" / "demos.json").read_text())
    assert meta["transforms"]["extra_features"] == ["ever_detected"]
    # the policy file asks for the same stack, and the evaluation builds it (_outputs_ok evaluates policy.pt)
    assert torch.load(run_dir / "policy.pt", weights_only=False)["transforms"]["extra_features"] == ["ever_detected"]
    _outputs_ok(run_dir)
    # demonstrations recorded with another stack are refused, naming the difference
    with pytest.raises(ValueError, match=r"extra_features=\['ever_detected'\]; the recipe uses .*extra_features=\[\]"):
        train(
            "ddpg",
            [*TINY, "env.history=2", "env.extra_features=[]", f"pretrain.demos={run_dir / 'demos'}"],
            root=tmp_path / "again",
        )


def test_privileged_critic_reads_the_source_offset_in_training_only(tmp_path, buffers):
    run_dir, _ = train("ddpg", [*TINY, "env.history=2", "model.privileged_critic=true"], root=tmp_path)
    # the buffer holds the offset, now and next, in units of half the region (steady: 100 m): of order one
    stored = buffers[0][:]
    for key in ("source_offset", ("next", "source_offset")):
        offset = stored[key]
        assert offset.shape[-1] == 2 and 0 < offset.abs().max() <= 2.0 and offset.std(0).min() > 0
    # the critic reads observation (9 + the recipe's detection_offset, 2) + history (2 x 12) + source offset (2) +
    # action (1); the actor and its policy file read the observation and history only, and the evaluation (no source
    # offset in its env) runs it
    learner = Checkpointer(run_dir).load_last()["modules"]["learner"]
    assert learner["critic.heads.0.module.0.module.0.0.weight"].shape[-1] == 11 + 24 + 2 + 1
    policy_file = torch.load(run_dir / "policy.pt", weights_only=False)
    assert policy_file["builder_kwargs"]["in_key"] == ["observation", "history"]
    _outputs_ok(run_dir)


@pytest.mark.parametrize("history", [0, 2])
def test_shortcut_lstm_networks_read_the_observation_in_training_and_in_the_policy_file(tmp_path, history):
    overrides = [*TINY, "replay.slice_len=8", "model.shortcut=true", f"env.history={history}"]
    run_dir, _ = train("lstm_ddpg", overrides, root=tmp_path)
    learner = Checkpointer(run_dir).load_last()["modules"]["learner"]
    # the LSTMs read the observation's 9 + 2 (the recipe's detection_offset) and the window of history x (11 + 1);
    # the actor's head reads the LSTM's 64 and those, each Q head also the action (1)
    width = 11 + history * 12
    (lstm_in,) = [v.shape[-1] for k, v in learner.items() if k.startswith("actor.") and k.endswith("weight_ih_l0")]
    assert lstm_in == width
    heads = {k: v.shape[-1] for k, v in learner.items() if k.endswith("module.0.0.weight") and "target" not in k}
    assert sorted(heads.values()) == [64 + width, 64 + width + 1], heads
    policy_file = torch.load(run_dir / "policy.pt", weights_only=False)
    assert policy_file["builder_kwargs"]["shortcut"] is True
    assert policy_file["builder_kwargs"].get("in_key", "observation") == (
        ["observation", "history"] if history else "observation"
    )
    _outputs_ok(run_dir)  # the evaluation rebuilds the actor from its policy file and stack


def test_the_vector_heading_output_trains_and_its_policy_file_rebuilds_it(tmp_path):
    run_dir, _ = train("lstm_ddpg", [*TINY, "replay.slice_len=8", "model.heading_output=vector"], root=tmp_path)
    policy_file = torch.load(run_dir / "policy.pt", weights_only=False)
    assert policy_file["builder_kwargs"]["heading_output"] == "vector"
    actor, _, _ = load_policy(run_dir / "policy.pt")
    (last,) = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1:]
    assert last.out_features == 2  # atan2 of two outputs
    _outputs_ok(run_dir)  # the evaluation rebuilds the actor from its policy file and stack
    plain, _ = train("lstm_ddpg", [*TINY, "replay.slice_len=8"], root=tmp_path / "plain")
    assert "heading_output" not in torch.load(plain / "policy.pt", weights_only=False)["builder_kwargs"]


@pytest.mark.parametrize("recipe", ["ddpg", "lstm_ddpg"])
def test_anneal_lr_decays_both_learning_rates_linearly_over_the_rl_budget(tmp_path, recipe):
    extra = [*TINY, "optim.lr_actor=4e-4", "optim.lr_critic=2e-3"] + (
        ["replay.slice_len=8"] if recipe != "ddpg" else []
    )
    run_dir, _ = train(recipe, [*extra, "optim.anneal_lr=true"], root=tmp_path)
    assert _metric(run_dir, "train/lr_actor") == pytest.approx([4e-4, 3e-4, 2e-4, 1e-4])  # 4 batches of 64 frames
    modules = torch.load(Checkpointer(run_dir).path(256), weights_only=True)["modules"]
    assert modules["opt_actor"]["param_groups"][0]["lr"] == pytest.approx(1e-4)  # what the last batch's steps used
    assert modules["opt_critic"]["param_groups"][0]["lr"] == pytest.approx(5e-4)
    constant, _ = train(recipe, extra, root=tmp_path / "constant")  # off: the rates stay the recipe's
    modules = torch.load(Checkpointer(constant).path(256), weights_only=True)["modules"]
    assert [modules[k]["param_groups"][0]["lr"] for k in ("opt_actor", "opt_critic")] == pytest.approx([4e-4, 2e-3])
    assert not _metric(constant, "train/lr_actor")


def test_privileged_critic_of_the_lstm_actor_is_an_mlp_on_observation_and_offset(tmp_path):
    run_dir, _ = train("lstm_ddpg", [*TINY, "replay.slice_len=8", "model.privileged_critic=true"], root=tmp_path)
    learner = Checkpointer(run_dir).load_last()["modules"]["learner"]
    assert not any(k.startswith("critic.trunk") for k in learner)  # no LSTM trunk, no stored critic state
    # observation (9 + the recipe's detection_offset, 2) + history (8 x 12) + source offset (2) + action (1)
    assert learner["critic.heads.0.module.0.module.0.0.weight"].shape[-1] == 11 + 96 + 2 + 1
    _outputs_ok(run_dir)
