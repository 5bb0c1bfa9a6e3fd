"""The evaluation protocol: fixed episodes, metrics, convergent episodes, policy files, the ``evaluate`` command."""

from __future__ import annotations

import csv
import json
import math
import os

import pytest
import torch
from torchrl.envs.utils import step_mdp

from plume_rl import modules
from plume_rl.cli import main
from plume_rl.evaluation import (
    EVAL_SEED_OFFSET,
    EpisodeRecord,
    binomial_standard_error,
    check_training_seed,
    convergence_from_log,
    convergent_episode,
    default_out_dir,
    episodes_to_success,
    evaluate,
    evaluation_seed,
    markdown_table,
    read_training_log,
    summarize,
    wilson_interval,
    write_report,
)
from plume_rl.policies import UpflowPolicy
from plume_rl.policies.policy_file import PolicyFileError, load_policy, save_policy
from plume_rl.policies.registry import POLICY_NAMES, resolve_policy

# Small budgets: the easy steady plume, short episodes, two waves of 8 vehicles.
SCENARIO = "steady"
OVER = {"max_steps": 60}
EPISODES, NUM_ENVS = 16, 8
CLI = ["--scenario", SCENARIO, "--set", "max_steps=60", "--episodes", "16", "--num-envs", "8"]


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)  # small tensors: extra threads only add overhead on the shared cores
    yield
    torch.set_num_threads(n)


def run(policy, seed=0, episodes=EPISODES, num_envs=NUM_ENVS):
    return evaluate(policy, SCENARIO, episodes=episodes, seed=seed, num_envs=num_envs, overrides=OVER)


@pytest.fixture(scope="module")
def reports():
    return {"upflow": run("upflow"), "random": run("random"), "upflow-again": run("upflow"), "seed1": run("upflow", 1)}


def starts(report):
    return [(r.index, r.source_x, r.source_y, r.start_x, r.start_y) for r in report.records]


# ----------------------------------------------------------------------------------------------------- seeds
def test_evaluation_seeds_are_disjoint_from_training_seeds():
    assert evaluation_seed(0, 0) == EVAL_SEED_OFFSET == 2**40
    assert evaluation_seed(3, 5) == 2**40 + 3 * 2**20 + 5
    seeds = {evaluation_seed(s, w) for s in (0, 1, 2, 2**20 - 1) for w in (0, 1, 7, 2**20 - 1)}
    assert len(seeds) == 16 and min(seeds) >= EVAL_SEED_OFFSET
    assert check_training_seed(0) == 0 and check_training_seed(EVAL_SEED_OFFSET - 1) == EVAL_SEED_OFFSET - 1
    for bad in (EVAL_SEED_OFFSET, evaluation_seed(0, 3), -1):
        with pytest.raises(ValueError, match="training seed"):
            check_training_seed(bad)
    for s, w, what in ((-1, 0, "seed"), (2**20, 0, "seed"), (0, 2**20, "wave"), (0, -1, "wave")):
        with pytest.raises(ValueError, match=f"evaluation {what}"):
            evaluation_seed(s, w)


# ----------------------------------------------------------------------------------------------------- protocol
def test_every_policy_sees_the_same_episodes(reports):
    up, rnd = reports["upflow"], reports["random"]
    assert [r.index for r in up.records] == list(range(EPISODES))
    assert [(r.wave, r.row) for r in up.records] == [(i // NUM_ENVS, i % NUM_ENVS) for i in range(EPISODES)]
    assert starts(up) == starts(rnd)
    assert len({(r.source_x, r.source_y) for r in up.records}) == EPISODES  # one plume per vehicle, all distinct
    assert [r.outcome for r in up.records] != [r.outcome for r in rnd.records]  # the policies do differ


def test_same_seed_reproduces_the_report_and_another_seed_differs(reports):
    a, b, c = reports["upflow"], reports["upflow-again"], reports["seed1"]
    assert a.records == b.records
    sa, sb = a.summary, b.summary
    for k in ("wall_time_s", "steps_per_s"):
        sa.pop(k), sb.pop(k)
    assert json.dumps(sa) == json.dumps(sb)
    assert not any(x[1:] == y[1:] for x, y in zip(starts(a), starts(c), strict=True))


def test_records_are_consistent(reports):
    rep = reports["upflow"]
    assert rep.waves == 2 and rep.num_envs == NUM_ENVS and rep.vehicle_steps >= sum(r.steps for r in rep.records)
    outcomes = {r.outcome for r in rep.records}
    assert outcomes <= {"found", "lost", "out", "timeout"} and "found" in outcomes
    for r in rep.records:
        assert 1 <= r.steps <= 60
        assert r.path_length == pytest.approx(r.steps * 1.0, rel=1e-4)  # constant speed 1 m/s, dt 1 s
        d = math.hypot(r.start_x - r.source_x, r.start_y - r.source_y)
        assert r.straight_distance == pytest.approx(d, rel=1e-5)
        if r.outcome == "found":
            assert r.path_efficiency == pytest.approx(r.straight_distance / r.path_length)
            assert r.time_to_source == r.steps * 1.0
            assert r.reward >= 100.0
        else:
            assert math.isnan(r.path_efficiency) and math.isnan(r.time_to_source)
        if r.outcome == "timeout":
            assert r.steps == 60


def test_waves_match_a_hand_rollout(reports):
    """Wave 0, stepped by hand: per-row returns and lengths up to the first done, later steps ignored."""
    from plume_rl import make_env
    from plume_rl.transforms import standard_transforms

    env = standard_transforms(make_env(SCENARIO, NUM_ENVS, spare_plumes=0, **OVER))
    env.set_seed(evaluation_seed(0, 0))
    td = env.reset()
    policy = UpflowPolicy()
    ret, steps, outcome = [0.0] * NUM_ENVS, [0] * NUM_ENVS, [None] * NUM_ENVS
    while None in outcome:
        td = env.step(policy(td))
        for i in range(NUM_ENVS):
            if outcome[i] is None:
                ret[i] += float(td["next", "reward"][i])
                steps[i] += 1
                if td["next", "done"][i]:
                    outcome[i] = ("running", "found", "lost", "out", "timeout")[int(td["next", "outcome"][i])]
        td = step_mdp(td)
    wave0 = reports["upflow"].records[:NUM_ENVS]
    assert [r.outcome for r in wave0] == outcome
    assert [r.steps for r in wave0] == steps
    assert [r.reward for r in wave0] == pytest.approx(ret)


def test_episodes_need_not_fill_the_last_wave():
    rep = run("upflow", episodes=5, num_envs=4)
    assert len(rep.records) == 5 and rep.waves == 2 and rep.summary["episodes"] == 5


def test_bad_arguments_fail_before_running():
    with pytest.raises(ValueError, match="episodes"):
        run("upflow", episodes=0)
    with pytest.raises(ValueError, match="seed"):
        run("upflow", seed=2**20)
    with pytest.raises(ValueError, match="num_envs"):
        run("upflow", num_envs=0)
    with pytest.raises(ValueError, match="bogus"):
        run("bogus")


# ----------------------------------------------------------------------------------------------------- metrics
def rec(outcome, steps, reward, eff=math.nan, dt=1.0):
    found = outcome == "found"
    tts = steps * dt if found else math.nan
    return EpisodeRecord(outcome, steps, reward, path_efficiency=eff if found else math.nan, time_to_source=tts)


def test_metrics_match_hand_computation():
    records = [
        rec("found", 10, 120.0, 0.8),
        rec("found", 20, 130.0, 0.6),
        rec("found", 40, 150.0, 0.9),
        rec("lost", 30, -80.0),
        rec("out", 5, -100.0),
        rec("timeout", 60, 40.0),
        rec("timeout", 60, 20.0),
        rec("lost", 45, -70.0),
        rec("lost", 50, -90.0),
        rec("lost", 80, -60.0),
    ]
    s = summarize(records)
    assert s["episodes"] == 10 and (s["found"], s["lost"], s["out"], s["timeout"]) == (3, 4, 1, 2)
    assert s["success_rate"] == 0.3 and s["frac_lost"] == 0.4
    # Wilson 95 % for 3 / 10, by hand: centre (0.3 + z²/20) / (1 + z²/10), half-width z/(1 + z²/10)·sqrt(.021 + z²/400)
    z = 1.959963984540054
    centre = (0.3 + z * z / 20) / (1 + z * z / 10)
    half = z / (1 + z * z / 10) * math.sqrt(0.3 * 0.7 / 10 + z * z / 400)
    assert (s["success_ci_low"], s["success_ci_high"]) == pytest.approx((centre - half, centre + half))
    assert (s["success_ci_low"], s["success_ci_high"]) == pytest.approx((0.1078, 0.6032), abs=1e-4)  # textbook values
    assert (s["min_reward"], s["max_reward"], s["mean_reward"]) == (-100.0, 150.0, 6.0)
    assert s["mean_steps"] == 40.0 and s["reward_per_step"] == pytest.approx(6.0 / 40.0)
    assert s["mean_steps_found"] == pytest.approx(70 / 3)
    assert s["path_efficiency_mean"] == pytest.approx(2.3 / 3) and s["path_efficiency_median"] == 0.8
    assert s["time_to_source_median"] == 20.0
    assert (s["time_to_source_q1"], s["time_to_source_q3"]) == (15.0, 30.0)  # linear interpolation
    assert s["time_to_source_p90"] == pytest.approx(36.0)


def test_reward_per_step_is_the_ratio_of_averages_as_in_table_1():
    # the DP column of Table I: average reward 176 over average steps 246
    records = [rec("found", 200, 150.0), rec("lost", 292, 202.0)]
    s = summarize(records)
    assert round(s["reward_per_step"], 4) == 0.7154
    assert s["reward_per_step"] != pytest.approx((150 / 200 + 202 / 292) / 2)


def test_wilson_edges_and_no_found_episodes():
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    with pytest.raises(ValueError):
        wilson_interval(3, 0)
    s = summarize([rec("lost", 10, -100.0), rec("out", 3, -100.0)])
    assert s["success_rate"] == 0.0 and math.isnan(s["path_efficiency_mean"]) and math.isnan(s["time_to_source_p90"])


def test_binomial_standard_error_is_the_add_one_estimate():
    # sqrt(p (1 - p) / n) at p = (k + 1) / (n + 2): 8 of 10 -> p = 0.75, sqrt(0.75 * 0.25 / 10)
    assert binomial_standard_error(8, 10) == pytest.approx(math.sqrt(0.1875 / 10), rel=1e-12)
    assert binomial_standard_error(1000, 1000) == pytest.approx(math.sqrt(1001 / 1002 / 1002 / 1000), rel=1e-12)
    edge = binomial_standard_error(5, 5)
    assert edge > 0 and binomial_standard_error(0, 5) == pytest.approx(edge, rel=1e-12)
    for bad in ((3, 0), (-1, 5), (6, 5)):
        with pytest.raises(ValueError, match="binomial_standard_error"):
            binomial_standard_error(*bad)


def test_markdown_table_compares_policies_side_by_side(reports):
    table = markdown_table([reports["upflow"], reports["random"]])
    lines = table.splitlines()
    assert lines[0] == "| | upflow | random |"
    labels = [ln.split("|")[1].strip() for ln in lines[2:]]
    for label in ("Min reward", "Max reward", "Average reward", "Average steps", "Reward per step",
                  "Convergent episodes", "Success rate [95% CI]", "Found / lost / out / timeout"):  # fmt: skip
        assert label in labels
    assert all(ln.count("|") == 4 for ln in lines)
    s = reports["upflow"].summary
    assert f"{s['reward_per_step']:.4f}" in table and f"{s['success_rate']:.2%}" in table


# ----------------------------------------------------------------------------------------------------- convergence
def test_convergent_episode_on_hand_made_sequences():
    assert convergent_episode([1] * 9, window=10) is None  # fewer episodes than the window
    assert convergent_episode([], window=1) is None
    assert convergent_episode([1] * 10, window=10) == 10
    assert convergent_episode([True] * 30, window=5) == 5
    # learning: 20 failures, then successes; m_t reaches 1 at t = 30 (m_29 = 0.9 is out of the 0.05 band)
    assert convergent_episode([0] * 20 + [1] * 30, window=10) == 30
    assert convergent_episode([0] * 20 + [1] * 30, window=10, band=0.1) == 29
    # a dip after convergence: failures at episodes 51..60 push the answer past the dip, to t = 70
    dip = [1] * 50 + [0] * 10 + [1] * 40
    assert convergent_episode(dip, window=10) == 70
    assert convergent_episode(dip, window=10, band=1.0) == 10
    # never settles: blocks of 10 successes and 10 failures; only t = T matches the final rate
    never = ([1] * 10 + [0] * 10) * 5
    assert convergent_episode(never, window=10) == len(never)
    # fractional successes and a plateau at 0.5
    assert convergent_episode([0.0] * 10 + [0.5] * 20, window=5) == 15
    for bad in (dict(window=0), dict(band=-0.1)):
        with pytest.raises(ValueError):
            convergent_episode([1, 0], **bad)


def test_episodes_to_success_on_hand_made_sequences():
    learning = [0] * 20 + [1] * 30
    assert episodes_to_success(learning, 0.5, window=10) == 25  # episodes 16..25 hold 5 successes
    assert episodes_to_success(learning, 1.0, window=10) == 30
    assert episodes_to_success(learning, 0.0, window=10) == 10
    assert episodes_to_success([0, 1] * 50, 0.6, window=10) is None  # the rate stays at 0.5
    assert episodes_to_success([1] * 5, 0.5, window=10) is None  # fewer episodes than the window
    # unlike the convergent episode, a later dip does not move it
    dip = [1] * 50 + [0] * 10 + [1] * 40
    assert episodes_to_success(dip, 0.9, window=10) == 10 and convergent_episode(dip, window=10) == 70
    for bad in (dict(window=0), dict(level=1.5)):
        with pytest.raises(ValueError):
            episodes_to_success([1, 0], **{"level": 0.5, **bad})


def write_log(path, outcomes, extra_column=True):
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "outcome", "steps", "reward"] + (["loss"] if extra_column else []))
        for i, o in enumerate(outcomes, start=1):
            w.writerow([i, o, 10, 1.0] + ([0.5] if extra_column else []))


def test_training_log(tmp_path):
    log = tmp_path / "episodes.csv"
    write_log(log, ["lost"] * 20 + ["found", 1] * 15)  # outcome names or codes
    t = read_training_log(log)
    assert t.episode == tuple(range(1, 51)) and t.success[:21] == (False,) * 20 + (True,)
    assert convergence_from_log(log, window=10, band=0.05) == convergent_episode(t.success, window=10)
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        read_training_log(tmp_path / "nope.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("episode,steps,reward\n1,10,1.0\n")
    with pytest.raises(ValueError, match=r"bad\.csv.*outcome"):
        read_training_log(bad)
    bad.write_text("episode,outcome,steps,reward\n1,found,10,1.0\n2,maybe,10,1.0\n")
    with pytest.raises(ValueError, match="line 3.*maybe"):
        read_training_log(bad)


# ----------------------------------------------------------------------------------------------------- reports
def test_write_report_never_overwrites(reports, tmp_path):
    out = write_report(reports["upflow"], tmp_path / "r")
    data = json.loads((out / "summary.json").read_text())
    assert data["config"]["seed"] == 0 and data["config"]["episodes"] == EPISODES
    assert data["config"]["evaluation_seeds"] == [evaluation_seed(0, 0), evaluation_seed(0, 1)]
    assert data["summary"]["episodes"] == EPISODES
    with pytest.raises(FileExistsError, match="refusing"):
        write_report(reports["upflow"], out)
    (tmp_path / "empty").mkdir()
    write_report(reports["random"], tmp_path / "empty")  # an empty folder is fine
    assert sorted(os.listdir(tmp_path)) == ["empty", "r"]  # no temporary folder left behind
    assert default_out_dir("upflow", "steady", 0, root=tmp_path) == tmp_path / "upflow-steady-seed0"
    (tmp_path / "upflow-steady-seed0").mkdir()
    (tmp_path / "upflow-steady-seed0-1").mkdir()
    assert default_out_dir("upflow", "steady", 0, root=tmp_path) == tmp_path / "upflow-steady-seed0-2"


# ----------------------------------------------------------------------------------------------------- CLI
def test_cli_end_to_end(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "cmp"
    assert main(["evaluate", "upflow", "random", *CLI, "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "| | upflow | random |" in stdout and "Success rate" in stdout
    assert (out / "table.md").read_text() in stdout
    for name in ("upflow", "random"):
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["config"]["policy"] == name and summary["config"]["overrides"] == {"max_steps": 60}
        with (out / name / "episodes.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert [int(r["index"]) for r in rows] == list(range(EPISODES))
    # --out is never overwritten
    assert main(["evaluate", "upflow", *CLI, "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    # without --out: runs/eval/<policy>-<scenario>-seed<S>, then -1
    assert main(["evaluate", "upflow", *CLI]) == 0
    assert main(["evaluate", "upflow", *CLI]) == 0
    assert sorted(os.listdir(tmp_path / "runs" / "eval")) == ["upflow-steady-seed0", "upflow-steady-seed0-1"]
    first = (tmp_path / "runs/eval/upflow-steady-seed0/episodes.csv").read_text()
    assert first == (tmp_path / "runs/eval/upflow-steady-seed0-1/episodes.csv").read_text()
    assert first == (out / "upflow" / "episodes.csv").read_text()


@pytest.mark.parametrize(
    ("argv", "bad"),
    [
        (["evaluate", "upflow", "nosuchpolicy", *CLI], "nosuchpolicy"),
        (["evaluate", "runs/missing/policy.pt", *CLI], "runs/missing/policy.pt"),
        (["evaluate", "upflow", *CLI, "--scenario", "atlantis"], "atlantis"),
        (["evaluate", "upflow", *CLI, "--episodes", "0"], "--episodes"),
        (["evaluate", "upflow", *CLI, "--num-envs", "0"], "--num-envs"),
        (["evaluate", "upflow", *CLI, "--seed", "-1"], "--seed"),
        (["evaluate", "upflow", *CLI, "--set", "max_stepz=3"], "max_stepz"),
        (["evaluate", "upflow", *CLI, "--set", "max_steps"], "max_steps"),
        (["evaluate", "upflow", *CLI, "--device", "toaster"], "toaster"),
    ],
    ids=["policy", "checkpoint", "scenario", "episodes", "num-envs", "seed", "key", "set-syntax", "device"],
)
def test_cli_rejects_bad_input_before_running(argv, bad, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("plume-rl: error:") and bad in err[0]
    assert cap.out == "" and not (tmp_path / "runs").exists()  # nothing ran, nothing written
    if bad in ("nosuchpolicy", "runs/missing/policy.pt"):
        assert all(name in err[0] for name in POLICY_NAMES)


# ----------------------------------------------------------------------------------------------------- policy files
def trained(hidden=8, in_key="observation", in_dim=9):
    from _policy_builders import mlp_policy

    torch.manual_seed(0)
    return mlp_policy(in_key=in_key, in_dim=in_dim, hidden=hidden)


def test_policy_file_round_trip_and_errors(tmp_path):
    module = trained()
    kwargs = {"in_key": "observation", "in_dim": 9, "hidden": 8}
    path = save_policy(
        tmp_path / "p.pt", module, builder="_policy_builders:mlp_policy", builder_kwargs=kwargs, transforms={},
        metadata={"recipe": "test", "seed": 3},
    )  # fmt: skip
    loaded, transforms, metadata = load_policy(path)
    assert transforms == {} and metadata == {"recipe": "test", "seed": 3}
    for k, v in module.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v)
    assert sorted(os.listdir(tmp_path)) == ["p.pt"]
    with pytest.raises(FileExistsError, match="p.pt"):
        save_policy(path, module, builder="_policy_builders:mlp_policy", builder_kwargs=kwargs, transforms={})
    with pytest.raises(PolicyFileError, match="unknown builder"):
        save_policy(tmp_path / "q.pt", module, builder="no_such_module:f", builder_kwargs={}, transforms={})
    with pytest.raises(PolicyFileError, match="state_dict does not match"):
        save_policy(tmp_path / "q.pt", module, builder="_policy_builders:mlp_policy", builder_kwargs={}, transforms={})
    assert not (tmp_path / "q.pt").exists()

    junk = tmp_path / "junk.pt"
    junk.write_text("not a torch file")
    with pytest.raises(PolicyFileError, match=r"junk\.pt: not a plume-rl policy file"):
        load_policy(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(PolicyFileError, match=r"other\.pt.*format"):
        load_policy(other)
    data = torch.load(path, weights_only=True)
    for name, change, msg in (
        ("builder.pt", {"builder": "_policy_builders:nope"}, "unknown builder"),
        ("notmodule.pt", {"builder": "_policy_builders:not_a_module", "builder_kwargs": {}}, "not a TensorDict"),
        ("shape.pt", {"builder_kwargs": {**kwargs, "hidden": 4}}, "state_dict does not match"),
        ("version.pt", {"version": 99}, "version"),
    ):
        torch.save({**data, **change}, tmp_path / name)
        with pytest.raises(PolicyFileError, match=rf"{name}.*{msg}"):
            load_policy(tmp_path / name)
    with pytest.raises(FileNotFoundError, match="gone.pt"):
        load_policy(tmp_path / "gone.pt")


@pytest.mark.parametrize("name", ["mlp_actor", "lstm_actor", "mlp_gaussian_actor", "lstm_gaussian_actor"])
def test_policy_file_with_an_old_builder_path_still_loads(tmp_path, name):
    # Files written before the factories moved to plume_rl.modules name them "plume_rl.models:<name>".
    kwargs = {"obs_dim": 9}
    torch.manual_seed(0)
    module = getattr(modules, name)(**kwargs)
    path = save_policy(
        tmp_path / "p.pt", module, builder=f"plume_rl.modules:{name}", builder_kwargs=kwargs, transforms={}
    )
    torch.save({**torch.load(path, weights_only=True), "builder": f"plume_rl.models:{name}"}, tmp_path / "old.pt")
    loaded, _, _ = load_policy(tmp_path / "old.pt")
    assert type(loaded) is type(module)
    for k, v in module.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v)


def test_trained_policy_evaluates_through_the_same_path(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_dir = tmp_path / "runs" / "train" / "mlp-h2"
    module = trained(in_key="history", in_dim=2 * 10)  # history of 2 (o, a) pairs: 2 · (9 + 1)
    save_policy(
        run_dir / "policy.pt", module, builder="_policy_builders:mlp_policy",
        builder_kwargs={"in_key": "history", "in_dim": 20, "hidden": 8}, transforms={"history": 2},
    )  # fmt: skip
    write_log(run_dir / "episodes.csv", ["lost"] * 20 + ["found"] * 100)
    spec = resolve_policy(run_dir)
    assert spec.name == "mlp-h2" and spec.transforms == {"history": 2} and spec.source == run_dir / "policy.pt"

    assert main(["evaluate", str(run_dir), str(run_dir / "policy.pt"), "upflow", *CLI, "--out", "cmp"]) == 0
    stdout = capsys.readouterr().out
    assert "| | mlp-h2 | mlp-h2-2 | upflow |" in stdout
    row = next(ln for ln in stdout.splitlines() if ln.startswith("| Convergent episodes"))
    c = convergence_from_log(run_dir / "episodes.csv")
    assert c == 68 and row == f"| Convergent episodes | {c} | {c} | / |"  # m_t >= 0.95 from 48 of 50 found
    summary = json.loads((tmp_path / "cmp" / "mlp-h2" / "summary.json").read_text())
    assert summary["config"]["transforms"] == {"history": 2}
    assert summary["config"]["policy_source"] == str(run_dir / "policy.pt")
    a = (tmp_path / "cmp" / "mlp-h2" / "episodes.csv").read_text()
    assert a == (tmp_path / "cmp" / "mlp-h2-2" / "episodes.csv").read_text()  # deterministic policy, same episodes
    # the same episodes as the built-in policy
    starts_of = [ln.split(",")[-4:] for ln in a.splitlines()]
    upflow = (tmp_path / "cmp" / "upflow" / "episodes.csv").read_text()
    assert starts_of == [ln.split(",")[-4:] for ln in upflow.splitlines()]

    junk = tmp_path / "junk.pt"
    junk.write_text("junk")
    assert main(["evaluate", str(junk), *CLI]) == 2
    assert "junk.pt" in capsys.readouterr().err
    (tmp_path / "emptyrun").mkdir()
    assert main(["evaluate", str(tmp_path / "emptyrun"), *CLI]) == 2
    assert "policy.pt" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------- registry
def test_registry_builtins():
    from plume_rl import make_env
    from plume_rl.transforms import standard_transforms

    env = standard_transforms(make_env(SCENARIO, 2, spare_plumes=0, **OVER))
    up = resolve_policy("upflow")
    assert up.name == "upflow" and up.transforms == {} and isinstance(up.build(env), UpflowPolicy)
    a = resolve_policy("random", seed=5).build(env)
    b = resolve_policy("random", seed=5).build(env)
    td = env.reset()
    assert torch.equal(a(td.clone())["action"], b(td.clone())["action"])
    with pytest.raises(ValueError, match="unknown policy 'upflw'"):
        resolve_policy("upflw")
    with pytest.raises(FileNotFoundError, match="nothere.pt"):
        resolve_policy("nothere.pt")


@pytest.mark.parametrize("name", POLICY_NAMES)
def test_every_builtin_policy_runs_through_the_evaluation_path(name):
    from plume_rl.evaluation import evaluate

    report = evaluate(name, SCENARIO, episodes=4, seed=3, num_envs=4, overrides=OVER)
    assert report.policy == name and len(report.records) == 4
    s = report.summary
    assert 0.0 <= s["success_rate"] <= 1.0
    assert sum(s[f"frac_{o}"] for o in ("found", "lost", "out", "timeout")) == pytest.approx(1.0)
    assert all(1 <= r.steps <= OVER["max_steps"] for r in report.records)
