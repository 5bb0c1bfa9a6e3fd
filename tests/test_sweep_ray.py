"""Sweeps on a real local Ray instance, with tiny budgets: end to end, a failing trial, a killed driver resumed."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from plume_rl.scaleout import SweepSpec, parse_grid
from plume_rl.scaleout.engine import finished_run, run_sweep

ray = pytest.importorskip("ray", reason="the scale-out extra (pip install -e '.[scale]') is not installed")

TINY = (
    "scenario=steady",
    "env.num_envs=4",
    "env.overrides.max_steps=30",
    "collector.frames_per_batch=64",
    "collector.total_frames=128",
    "collector.checkpoint_every=1",
    "optim.updates_per_batch=2",
    "optim.batch_size=8",
    "replay.capacity=2000",
    "eval.episodes=8",
    "eval.num_envs=8",
)


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for the module's in-process sweeps (run_sweep joins it instead of starting its own)."""
    ray.init(num_cpus=2, include_dashboard=False, configure_logging=False, log_to_driver=False)
    yield
    ray.shutdown()


def _mtimes(run_dir):
    return {p.name: p.stat().st_mtime_ns for p in run_dir.iterdir() if p.is_file()}


def test_a_two_trial_sweep_end_to_end_and_again(local_ray, tmp_path):
    spec = SweepSpec("ddpg", (0, 1), TINY)
    out = tmp_path / "sweep"
    outcome, files = run_sweep(spec, out)
    assert not outcome.failed and sorted(outcome.finished) == ["ddpg/seed0", "ddpg/seed1"]
    for trial_id, run in outcome.finished.items():  # ordinary run folders, where the layout says
        assert run.parent == out / "runs" / trial_id
        assert {"config.yaml", "policy.pt", "training.json", "episodes.csv"} <= {p.name for p in run.iterdir()}
        assert json.loads((run / "training.json").read_text())["frames"] == 128
    table = files["markdown"].read_text()
    assert "| ddpg | 0, 1 |" in table
    report = json.loads(files["json"].read_text())
    assert [c["seeds"] for c in report["configurations"]] == [[0, 1]]
    assert outcome.overhead_s is not None and outcome.overhead_s >= 0
    # a finished sweep resumed runs nothing again and changes no file of its trials
    before = {t: _mtimes(r) for t, r in outcome.finished.items()}
    again, _ = run_sweep(spec, out, resume=True)
    assert sorted(again.skipped) == ["ddpg/seed0", "ddpg/seed1"] and not again.failed
    assert {t: _mtimes(r) for t, r in again.finished.items()} == before
    # the spec is the saved one; another is refused
    with pytest.raises(ValueError, match="spec differs"):
        run_sweep(SweepSpec("ddpg", (0, 1, 2), TINY), out, resume=True)


def test_a_failing_trial_does_not_stop_the_others(local_ray, tmp_path):
    bad = tmp_path / "broken-demos"
    bad.mkdir()
    (bad / "demos.json").write_text("{}")  # passes the check at load (the folder is there), fails when read
    spec = SweepSpec("ddpg", (0,), TINY, parse_grid([f"pretrain.demos=null,{bad}"]))
    out = tmp_path / "sweep"
    outcome, files = run_sweep(spec, out)
    assert len(outcome.finished) == 1 and len(outcome.failed) == 1
    ((failed_id, error),) = outcome.failed.items()
    assert failed_id.startswith("pretrain.demos_") and error
    assert json.loads((out / "failures.json").read_text()) == outcome.failed
    assert "| pretrain.demos=null | 0 |" in files["markdown"].read_text()


def test_a_trial_collecting_on_ray_actors_gets_their_cpus(local_ray, tmp_path):
    # the trial's RayCollector actor runs in the trial's placement group, which holds one more CPU for it (1 + 1 on
    # this 2-CPU instance); without that bundle, Tune refuses to start the actor and the trial fails
    spec = SweepSpec("ddpg", (0,), (*TINY, "collector.backend=ray"))
    outcome, _ = run_sweep(spec, tmp_path / "sweep", num_cpus=2)
    assert not outcome.failed and list(outcome.finished) == ["ddpg/seed0"]
    run = outcome.finished["ddpg/seed0"]
    assert json.loads((run / "training.json").read_text())["frames"] == 128


def _sweep_cli(*args):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "plume_rl.cli", "sweep", *args]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)


def _kill_session(sid):
    """SIGKILLs every process of session ``sid``: the driver, Ray's services and its trial workers."""
    for _ in range(10):  # again, for any process started while the others were being killed
        found = 0
        for entry in os.listdir("/proc"):
            try:
                if entry.isdigit() and os.getsid(int(entry)) == sid:
                    os.kill(int(entry), signal.SIGKILL)
                    found += 1
            except (ProcessLookupError, PermissionError):
                pass
        if not found:
            return
        time.sleep(0.2)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the sweep's processes through /proc")
def test_a_driver_killed_mid_sweep_resumes_without_rerunning_finished_trials(tmp_path):
    out = tmp_path / "sweep"
    # a short trial and a long one, side by side: the sweep is killed once the short one has finished. With only the
    # driver killed, CI once found the long trial finished at the resume (it was not at the kill): a trial worker
    # outlived its driver. So the driver goes down with every process of its session, as when its job is killed
    driver = _sweep_cli("ddpg", *TINY, "--grid", "collector.total_frames=128,4096", "--out", str(out))
    short = out / "runs" / "collector.total_frames_128" / "seed0"
    long_ = out / "runs" / "collector.total_frames_4096" / "seed0"
    deadline = time.monotonic() + 240
    while finished_run(short) is None:
        assert driver.poll() is None, driver.stdout.read().decode()
        assert time.monotonic() < deadline, "the short trial did not finish in time"
        time.sleep(0.5)
    _kill_session(driver.pid)  # the driver was started in a session of its own
    driver.wait()
    time.sleep(3)  # nothing of that sweep is left to finish the long trial
    assert finished_run(long_) is None  # the long trial was cut off
    kept = _mtimes(finished_run(short))
    resumed = _sweep_cli("--resume", str(out))
    log = resumed.communicate(timeout=300)[0].decode()
    assert resumed.returncode == 0, log
    assert "1 trials had finished before and were not run again" in log
    assert _mtimes(finished_run(short)) == kept
    assert json.loads((finished_run(long_) / "training.json").read_text())["frames"] == 4096
    report = json.loads((out / "report.json").read_text())
    assert sorted(c["config"] for c in report["configurations"]) == [
        "collector.total_frames=128",
        "collector.total_frames=4096",
    ]
