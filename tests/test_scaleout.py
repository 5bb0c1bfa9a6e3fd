"""Scale-out without Ray: seed ranges, grids, sweep specs, bad input, and the aggregated report by hand."""

import json
import math
import os
import statistics

import pytest
import yaml

from plume_rl.cli import main
from plume_rl.evaluation import wilson_interval
from plume_rl.scaleout import SweepError, SweepSpec, aggregate_runs, parse_grid, parse_seeds, summarise, write_report
from plume_rl.scaleout.engine import check_address, run_sweep
from plume_rl.scaleout.spec import check_trials, evaluation_layout


# ---------------------------------------------------------------------------------------------------------- specs
def test_seed_ranges():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,2,5") == [0, 2, 5]
    assert parse_seeds("0-2,7, 1") == [0, 1, 2, 7]
    assert parse_seeds("3") == [3]


@pytest.mark.parametrize("bad", ["4-0", "a", "", "-1", "0-", "1;2", "0..4"])
def test_a_bad_seed_range_names_itself(bad):
    with pytest.raises(SweepError, match="--seeds"):
        parse_seeds(bad)


def test_grid_items():
    assert parse_grid(["optim.lr_actor=1e-4,3e-4", "optim.tau=0.01"]) == {
        "optim.lr_actor": ["1e-4", "3e-4"],
        "optim.tau": ["0.01"],
    }
    for bad, why in [
        ("optim.tau", "KEY=V1"),
        ("optim.tau=", "KEY=V1"),
        ("optim.tau=1,,2", "KEY=V1"),
        ("seed=1,2", "--seeds"),
    ]:
        with pytest.raises(SweepError, match=why):
            parse_grid([bad])
    with pytest.raises(SweepError, match="twice"):
        parse_grid(["optim.tau=1", "optim.tau=2"])


def test_trials_are_every_configuration_times_every_seed():
    spec = SweepSpec("ddpg", (0, 1), ("collector.total_frames=128",), parse_grid(["optim.tau=0.01,0.02"]))
    trials = spec.trials()
    assert [(t.config, t.seed) for t in trials] == [
        ("optim.tau=0.01", 0),
        ("optim.tau=0.01", 1),
        ("optim.tau=0.02", 0),
        ("optim.tau=0.02", 1),
    ]
    assert trials[1].overrides == ("collector.total_frames=128", "optim.tau=0.01", "seed=1")
    assert len({t.trial_id for t in trials}) == 4
    spec.check()


def test_trainings_share_one_evaluation_layout_or_say_which_differ():
    same = SweepSpec("ddpg", (0, 1), (), parse_grid(["optim.tau=0.01,0.02"])).trials()
    assert evaluation_layout(same, check_trials(same)) == 100  # EvalConfig's default: the recipes' test episodes
    mixed = SweepSpec("ddpg", (0,), (), parse_grid(["eval.num_envs=100,64"])).trials()
    with pytest.raises(SweepError, match=r"64 \(eval.num_envs_64/seed0\), 100 \(eval.num_envs_100/seed0\)"):
        evaluation_layout(mixed, check_trials(mixed))


def test_a_bad_grid_key_or_value_is_an_error_naming_it():
    with pytest.raises(SweepError, match="optim.lrr"):
        SweepSpec("ddpg", (0,), (), {"optim.lrr": ["1"]}).check()
    with pytest.raises(SweepError, match="'optim.tau=abc'.*expected a number"):
        SweepSpec("ddpg", (0,), (), {"optim.tau": ["0.01", "abc"]}).check()
    with pytest.raises(SweepError, match="recipe 'nope'"):
        SweepSpec("nope", (0,)).check()
    with pytest.raises(SweepError, match="seed must be"):
        SweepSpec("ddpg", (2**41,)).check()


def test_the_spec_round_trips_through_its_folder(tmp_path):
    spec = SweepSpec("ddpg", (0, 3), ("optim.tau=0.01",), {"optim.gamma": ["0.9", "0.95"]})
    spec.save(tmp_path)
    assert SweepSpec.load(tmp_path) == spec
    with pytest.raises(SweepError, match="not a sweep folder"):
        SweepSpec.load(tmp_path / "elsewhere")
    (tmp_path / "sweep.json").write_text('{"format": "something else"}')
    with pytest.raises(SweepError, match="not a plume-rl sweep spec"):
        SweepSpec.load(tmp_path)


@pytest.mark.parametrize(
    "address, why",
    [("localhost:1", "nothing answers at localhost:1"), ("ray://", "expected auto"), ("http://x:1", "expected auto")],
)
def test_an_unreachable_or_malformed_address_is_an_error_naming_it(address, why):
    with pytest.raises(SweepError, match=why):
        check_address(address, timeout_s=1.0)


def test_bad_input_stops_a_sweep_before_any_folder_or_trial(tmp_path):
    spec = SweepSpec("ddpg", (0,), (), {"optim.lrr": ["1"]})
    with pytest.raises(SweepError, match="optim.lrr"):
        run_sweep(spec, tmp_path / "sweep")
    assert not (tmp_path / "sweep").exists()
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "mine.txt").write_text("keep")
    with pytest.raises(SweepError, match="not empty"):
        run_sweep(SweepSpec("ddpg", (0,)), taken)
    assert sorted(p.name for p in taken.iterdir()) == ["mine.txt"]
    with pytest.raises(SweepError, match="nothing answers"):
        run_sweep(SweepSpec("ddpg", (0,)), tmp_path / "s2", address="localhost:1")
    assert not (tmp_path / "s2").exists()
    assert main(["sweep", "ddpg", "--seeds", "2-1", "--out", str(tmp_path / "s3")]) == 2
    assert main(["sweep", "ddpg", "--grid", "optim.lrr=1", "--out", str(tmp_path / "s3")]) == 2
    assert main(["sweep", "--resume", str(tmp_path / "s3")]) == 2
    assert main(["sweep", "ddpg", "--cpus-per-trial", "999", "--out", str(tmp_path / "s3")]) == 2
    assert not (tmp_path / "s3").exists()
    # each trial would start 2 Ray collector actors beside its own CPU: 3 CPUs, on a 2-CPU instance
    actors = SweepSpec("ddpg", (0,), ("collector.workers=2", "collector.backend=ray"))
    with pytest.raises(SweepError, match=r"--cpus-per-trial 1 plus 2 Ray collector actors .* needs 3 CPUs"):
        run_sweep(actors, tmp_path / "s4", num_cpus=2)
    assert not (tmp_path / "s4").exists()


# -------------------------------------------------------------------------------------------------------- reports
def _fake_run(folder, *, seed, lr, found, episodes=200, steps=50.0, frames=1000, wall=10.0):
    """A finished run folder as the recipes write it, with chosen figures."""
    folder.mkdir(parents=True)
    cfg = {"name": "ddpg", "seed": seed, "optim": {"lr_actor": lr, "tau": 0.005}}
    (folder / "config.yaml").write_text(yaml.safe_dump(cfg))
    low, high = wilson_interval(found, episodes)
    summary = {
        "success_rate": found / episodes,
        "success_ci_low": low,
        "success_ci_high": high,
        "episodes": episodes,
        "mean_steps": steps,
    }
    (folder / "eval").mkdir()
    (folder / "eval" / "summary.json").write_text(json.dumps({"summary": summary}))
    (folder / "training.json").write_text(json.dumps({"frames": frames, "wall_s": wall, "frames_per_s": frames / wall}))
    rows = ["episode,outcome,steps,reward"] + [f"{i},{'found' if i % 3 else 'lost'},10,1.0" for i in range(1, 151)]
    (folder / "episodes.csv").write_text("\n".join(rows) + "\n")


def test_the_aggregate_matches_a_hand_computation(tmp_path):
    found = {0: 180, 1: 190, 2: 200}
    for seed, k in found.items():
        _fake_run(tmp_path / f"a{seed}", seed=seed, lr=1e-4, found=k, steps=40.0 + seed, frames=1000 * (seed + 1))
    _fake_run(tmp_path / "b0", seed=0, lr=3e-4, found=100, wall=20.0)
    results = aggregate_runs([tmp_path])
    summaries = {s.config: s for s in summarise(results)}
    assert set(summaries) == {"optim.lr_actor=0.0001", "optim.lr_actor=0.0003"}
    a = summaries["optim.lr_actor=0.0001"]
    rates = [0.9, 0.95, 1.0]
    assert a.seeds == [0, 1, 2] and a.success == pytest.approx(rates)
    assert a.mean == pytest.approx(0.95) and a.std == pytest.approx(0.05)
    assert a.std == pytest.approx(statistics.stdev(rates))
    assert (a.worst, a.worst_seed) == (pytest.approx(0.9), 0)
    lows, highs = zip(*(wilson_interval(k, 200) for k in found.values()), strict=True)
    assert a.mean_ci_low == pytest.approx(sum(lows) / 3) and a.mean_ci_high == pytest.approx(sum(highs) / 3)
    assert a.mean_steps == pytest.approx(41.0) and a.frames == pytest.approx(2000.0)
    assert a.wall_s == pytest.approx(10.0) and a.frames_per_s == pytest.approx(200.0)
    b = summaries["optim.lr_actor=0.0003"]
    assert b.std is None and b.worst_seed == 0 and b.frames_per_s == pytest.approx(50.0)


def test_the_report_files_and_the_cli(tmp_path, capsys):
    for seed, k in enumerate([190, 196]):
        _fake_run(tmp_path / "runs" / f"s{seed}", seed=seed, lr=1e-4, found=k)
    files = write_report(aggregate_runs([tmp_path / "runs"]), tmp_path / "out")
    table = files["markdown"].read_text()
    assert "| ddpg | 0, 1 | 95.0 / 98.0 % | 96.50 ± 2.12 % | 95.00 % (seed 0) |" in table
    data = json.loads(files["json"].read_text())
    assert data["format"] == "plume-rl/report" and len(data["runs"]) == 2
    assert data["configurations"][0]["std"] == pytest.approx(math.sqrt(0.00045))
    assert files["png"].read_bytes()[:4] == b"\x89PNG"
    # the CLI writes the same report into the first folder; a second run replaces its own report
    assert main(["aggregate", str(tmp_path / "runs")]) == 0
    assert main(["aggregate", str(tmp_path / "runs")]) == 0
    assert "96.50 ± 2.12 %" in capsys.readouterr().out
    assert (tmp_path / "runs" / "report.json").is_file()


def test_the_report_never_replaces_a_users_file(tmp_path):
    _fake_run(tmp_path / "runs" / "s0", seed=0, lr=1e-4, found=190)
    (tmp_path / "runs" / "report.md").write_text("my notes")
    assert main(["aggregate", str(tmp_path / "runs")]) == 2
    assert (tmp_path / "runs" / "report.md").read_text() == "my notes"


def test_aggregate_of_nothing_names_the_folder(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["aggregate", str(tmp_path / "empty")]) == 2
    assert "no finished run folder" in capsys.readouterr().err
    assert main(["aggregate", str(tmp_path / "missing")]) == 2


def test_jobs_share_the_cores_and_trial_ids_are_unique(tmp_path):
    from plume_rl.scaleout import Trial
    from plume_rl.scaleout.engine import run_trials, trial_resources

    cores = os.cpu_count() or 1
    assert trial_resources(1) == (cores, cores)
    assert trial_resources(2)[0] == max(1, cores // 2)
    assert trial_resources(2, address="auto")[1] is None
    for bad in (0, -1, 1.5, True):
        with pytest.raises(SweepError, match="--jobs"):
            trial_resources(bad)
    twice = [Trial("ddpg", "ddpg", 0, ("seed=0",), "ddpg")] * 2
    with pytest.raises(SweepError, match="share an id"):
        run_trials(twice, tmp_path / "sweep")
    with pytest.raises(SweepError, match="--cpus-per-trial"):
        run_trials(twice[:1], tmp_path / "sweep", cpus_per_trial=cores + 1)
    assert not (tmp_path / "sweep").exists()
