"""Evaluation waves in worker processes (``workers``): the same records as one process, and loud refusals."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time

import pytest
import torch

from plume_rl import modules
from plume_rl.cli import main
from plume_rl.envs import load_scenario
from plume_rl.evaluation import evaluate, prepare_evaluation, workers
from plume_rl.training.sections import EvalConfig

SCENARIO = "steady"
OVER = {"max_steps": 60}
CLI = ["--scenario", SCENARIO, "--set", "max_steps=60", "--episodes", "10", "--num-envs", "4"]

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module", autouse=True)
def _no_pool_left():
    workers.shutdown_pool()
    yield
    workers.shutdown_pool()


def _same(a, b):
    """Records equal field by field, floats to the bit (``repr``; NaN equal to NaN, unlike ``==`` on records)."""
    return [repr(dataclasses.astuple(r)) for r in a.records] == [repr(dataclasses.astuple(r)) for r in b.records]


def _lstm_actor():
    torch.manual_seed(0)
    return modules.lstm_actor(obs_dim=9)  # stateful: its state must restart at every wave, in any process


@pytest.mark.parametrize("policy", ["surge-cast", "upflow", "lstm"])
def test_workers_give_the_records_of_one_process(policy):
    policy = _lstm_actor() if policy == "lstm" else policy
    kwargs = {"episodes": 10, "num_envs": 4, "overrides": OVER}  # three waves, the last one partly used
    here = evaluate(policy, SCENARIO, **kwargs)
    there = evaluate(policy, SCENARIO, **kwargs, workers=2)
    assert _same(here, there) and here.vehicle_steps == there.vehicle_steps and there.waves == 3
    assert len(there.records) == 10 and [r.index for r in there.records] == list(range(10))
    assert len({r.outcome for r in here.records} | {r.steps for r in here.records}) > 2  # not all alike
    # a Scenario object travels to the workers too
    scenario = load_scenario(SCENARIO, **OVER)
    assert _same(here, evaluate(policy, scenario, episodes=10, num_envs=4, workers=2))


@pytest.mark.parametrize("name", ["random", "infotaxis", "dp"])
def test_policies_with_their_own_env_or_generator_are_refused_before_any_work(name):
    workers.shutdown_pool()
    with pytest.raises(ValueError, match=rf"policy '{name}' .*workers=1, not 2"):
        prepare_evaluation(name, SCENARIO, episodes=4, num_envs=4, overrides=OVER, workers=2)
    assert not workers._POOL  # no worker was started


def test_a_single_wave_runs_here():
    workers.shutdown_pool()
    report = evaluate("upflow", SCENARIO, episodes=4, num_envs=4, overrides=OVER, workers=2)
    assert report.waves == 1 and len(report.records) == 4 and not workers._POOL


def test_an_observer_needs_the_waves_in_this_process():
    workers.shutdown_pool()
    ev = prepare_evaluation("upflow", SCENARIO, episodes=4, num_envs=4, overrides=OVER, workers=2)
    with pytest.raises(ValueError, match="observer.*use workers=1, not 2"):
        ev.run(observer=object())
    assert not workers._POOL


def test_the_pool_is_kept_replaced_and_stopped():
    pool = workers.wave_pool(2)
    assert workers.wave_pool(2) is pool
    other = workers.wave_pool(3)
    assert other is not pool and list(workers._POOL) == [3]
    with pytest.raises(RuntimeError):  # the replaced pool is shut down
        pool.submit(int)
    workers.shutdown_pool()
    assert not workers._POOL
    with pytest.raises(ValueError, match="workers must be an integer >= 2, got 1"):
        workers.wave_pool(1)


def test_bad_worker_counts_fail_loudly(capsys, tmp_path):
    with pytest.raises(ValueError, match="workers must be an integer >= 1, got 0"):
        evaluate("upflow", SCENARIO, episodes=4, num_envs=4, overrides=OVER, workers=0)
    with pytest.raises(ValueError, match="workers must be an integer >= 1, got 0"):
        EvalConfig(workers=0)
    assert main(["evaluate", "upflow", *CLI, "--workers", "0"]) == 2
    assert "--workers: must be >= 1, got 0" in capsys.readouterr().err
    assert main(["evaluate", "upflow", *CLI, "--workers", "2", "--rerun", str(tmp_path / "a.rrd")]) == 2
    assert "--rerun records in this process: give --workers 1, not 2" in capsys.readouterr().err
    assert not (tmp_path / "a.rrd").exists()


def test_cli_workers_write_the_same_episodes(tmp_path, capsys):
    assert main(["evaluate", "surge-cast", *CLI, "--out", str(tmp_path / "one")]) == 0
    assert main(["evaluate", "surge-cast", *CLI, "--workers", "2", "--out", str(tmp_path / "two")]) == 0
    capsys.readouterr()
    one = (tmp_path / "one" / "episodes.csv").read_text()
    assert one == (tmp_path / "two" / "episodes.csv").read_text() and one.count("\n") == 11


def test_a_recipe_run_with_workers_is_the_run_without(tmp_path):
    from test_recipe_ddpg import TINY

    from plume_rl.training.runner import train

    keep = ["eval.every_frames=128", "eval.interim_episodes=8", "eval.keep_best=true", "eval.finalists=2"]
    runs = {}
    workers.shutdown_pool()
    for n in (1, 2):
        over = [*TINY, "replay.slice_len=8", *keep, "eval.finalist_episodes=8", "eval.num_envs=4"]  # 2 waves each
        over.append(f"eval.workers={n}")
        run_dir, _ = train("lstm_ddpg", over, root=tmp_path / f"w{n}")
        training = json.loads((run_dir / "training.json").read_text())
        evals = [ln for ln in (run_dir / "metrics.csv").read_text().splitlines() if ",eval/" in ln]
        runs[n] = ((run_dir / "eval" / "episodes.csv").read_text(), training["finalists"], evals)
        assert bool(workers._POOL) == (n == 2)  # the run with workers did use them
    assert runs[1] == runs[2] and len(runs[1][1]) == 2 and len(runs[1][2]) >= 3


_CALLER = """
import os, time
from plume_rl.evaluation import workers
if __name__ == "__main__":
    pool = workers.wave_pool(2)
    print(*sorted({f.result() for f in [pool.submit(os.getpid) for _ in range(8)]}), flush=True)
    time.sleep(600)
"""


@pytest.mark.skipif(os.name != "posix", reason="SIGKILL")
def test_workers_exit_when_their_caller_is_killed():
    caller = subprocess.Popen([sys.executable, "-c", _CALLER], stdout=subprocess.PIPE)
    try:
        pids = [int(p) for p in caller.stdout.readline().split()]
        assert pids and caller.pid not in pids
    finally:
        caller.kill()  # SIGKILL: no clean-up runs in the caller
        caller.wait()

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True

    deadline = time.monotonic() + 20
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(alive(p) for p in pids)
