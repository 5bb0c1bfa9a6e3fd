import csv
import os
import random
import threading

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler, SliceSampler

from plume_rl.config import ConfigError
from plume_rl.evaluation import read_training_log
from plume_rl.files import default_file_mode
from plume_rl.runs import (
    LOCK_FILE,
    Checkpointer,
    MetricLogger,
    ProgressBar,
    RunDirBusy,
    create_run_dir,
    finished_episodes,
    hold_run_dir,
    load_config,
    load_replay_buffer,
    open_run_dir,
    save_config,
    save_replay_buffer,
)
from plume_rl.runs import checkpoint as runs
from plume_rl.viz.figures import plot_learning_curve


# ---------------------------------------------------------------------------------------------------- run folders
def test_create_run_dir_unique(tmp_path):
    a = create_run_dir("sac dense", root=tmp_path / "train")
    b = create_run_dir("sac dense", root=tmp_path / "train")
    assert a.name == "sac_dense" and b.name == "sac_dense-1" and a.is_dir() and b.is_dir()


def test_create_run_dir_race_safe(tmp_path):
    out, lock = [], threading.Lock()

    def make():
        d = create_run_dir("r", root=tmp_path)
        with lock:
            out.append(d)

    threads = [threading.Thread(target=make) for _ in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(out)) == 16


def test_open_run_dir(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope"):
        open_run_dir(tmp_path / "nope")
    d = create_run_dir("r", root=tmp_path)
    with pytest.raises(FileNotFoundError, match="config.yaml"):
        open_run_dir(d)
    save_config(d, {"a": 1})
    assert open_run_dir(d) == d


@pytest.mark.skipif(os.name != "posix", reason="the lock is fcntl's")
def test_a_held_run_dir_is_refused_to_a_second_holder_and_free_again_after(tmp_path):
    d = create_run_dir("r", root=tmp_path)
    with hold_run_dir(d) as held:
        assert held == d
        note = (d / LOCK_FILE).read_text()
        assert f"pid {os.getpid()}" in note
        with pytest.raises(RunDirBusy, match=rf"{d}.*pid {os.getpid()}"):  # another open of the file: refused
            with hold_run_dir(d):
                pass
        assert (d / LOCK_FILE).read_text() == note  # the refusal changed nothing
    with hold_run_dir(d):  # released at the end of the block, or by an error in it
        with pytest.raises(RunDirBusy):
            with hold_run_dir(d):
                pass
    with pytest.raises(ValueError), hold_run_dir(d):
        raise ValueError("the training failed")
    with hold_run_dir(d):
        pass


@pytest.mark.skipif(os.name != "posix", reason="the lock is fcntl's")
def test_a_filesystem_without_locks_warns_and_trains_unguarded(tmp_path, monkeypatch):
    import errno

    from plume_rl.runs import dirs

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(dirs.fcntl, "flock", no_locks)
    d = create_run_dir("r", root=tmp_path)
    ran = False
    with pytest.warns(UserWarning, match="gives no lock"), hold_run_dir(d):
        ran = True
    assert ran


def test_config_save_and_refuse_overwrite(tmp_path):
    cfg = {"algo": "sac", "lr": 3e-4, "sizes": (64, 64), "env": {"num_envs": 8}}
    save_config(tmp_path, cfg)
    assert load_config(tmp_path) == {"algo": "sac", "lr": 3e-4, "sizes": [64, 64], "env": {"num_envs": 8}}
    save_config(tmp_path, cfg)  # identical: fine
    before = (tmp_path / "config.yaml").read_text()
    with pytest.raises(ConfigError, match=r"env\.num_envs"):
        save_config(tmp_path, {**cfg, "env": {"num_envs": 16}})
    assert (tmp_path / "config.yaml").read_text() == before


# ------------------------------------------------------------------------------------------------------ checkpoints
def _draws(gen):
    return (random.random(), float(np.random.rand()), torch.rand(3).tolist(), torch.rand(2, generator=gen).tolist())


def _train_step(model, opt):
    loss = model(torch.randn(4, 3)).pow(2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 2)
    target = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    gen = torch.Generator().manual_seed(7)
    for _ in range(3):
        _train_step(model, opt)
    ck = Checkpointer(tmp_path)
    assert ck.load_last() is None
    state = ck.capture({"model": model, "target": target, "opt": opt}, {"frames": 300, "episodes": 4}, {"g": gen})
    ck.save(state, 300)
    expected = _draws(gen)
    _train_step(model, opt)
    expected_params = [p.detach().clone() for p in model.parameters()]

    torch.manual_seed(123)
    random.seed(5)
    np.random.seed(5)
    model2, target2 = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    opt2 = torch.optim.Adam(model2.parameters(), lr=1e-2)
    gen2 = torch.Generator().manual_seed(99)
    loaded = Checkpointer(tmp_path).load_last()
    assert loaded["step"] == 300
    counters = Checkpointer.restore(loaded, {"model": model2, "target": target2, "opt": opt2}, {"g": gen2})
    assert counters == {"frames": 300, "episodes": 4}
    assert torch.equal(target2.weight, target.weight)
    assert _draws(gen2) == expected
    _train_step(model2, opt2)  # same data, same Adam moments -> same parameters
    for p, q in zip(model2.parameters(), expected_params, strict=True):
        assert torch.equal(p, q)
    with pytest.raises(KeyError, match="critic"):
        Checkpointer.restore(loaded, {"critic": model2})


def test_checkpoint_atomic_on_failure(tmp_path, monkeypatch):
    ck = Checkpointer(tmp_path)
    ck.save({"x": torch.ones(2)}, 10)

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(runs.torch, "save", boom)
    with pytest.raises(OSError, match="disk full"):
        ck.save({"x": torch.zeros(2)}, 20)
    monkeypatch.undo()
    assert sorted(p.name for p in ck.dir.iterdir()) == ["last", "step-10.pt"]  # no partial or temp file
    assert ck.last_step() == 10
    assert torch.equal(ck.load_last()["x"], torch.ones(2))


def test_checkpoint_pruning(tmp_path):
    ck = Checkpointer(tmp_path, keep=2)
    for step in (100, 200, 300, 400):
        ck.save({"s": step}, step)
    assert ck.steps() == [300, 400]
    assert ck.load_last()["s"] == 400
    with pytest.raises(ValueError):
        Checkpointer(tmp_path, keep=0)


# ---------------------------------------------------------------------------------------------------- replay buffers
def _rb(storage, slice_sampler):
    sampler = SliceSampler(num_slices=2, traj_key="traj") if slice_sampler else RandomSampler()
    return TensorDictReplayBuffer(storage=storage(40), sampler=sampler, batch_size=8)


def _data(n, offset=0):
    return TensorDict(
        {"obs": torch.randn(n, 3), "traj": (torch.arange(n) + offset) // 10, "next": {"r": torch.randn(n, 1)}}, [n]
    )


@pytest.mark.parametrize("storage", [LazyTensorStorage, LazyMemmapStorage])
@pytest.mark.parametrize("slice_sampler", [False, True])
def test_replay_buffer_round_trip(tmp_path, storage, slice_sampler):
    rb = _rb(storage, slice_sampler)
    rb.extend(_data(30))
    rb.extend(_data(20, offset=30))  # wraps around capacity 40
    save_replay_buffer(rb, tmp_path / "rb")
    save_replay_buffer(rb, tmp_path / "rb")  # replaces its own earlier save
    rb2 = load_replay_buffer(_rb(storage, slice_sampler), tmp_path / "rb")
    assert len(rb2) == len(rb) == 40
    assert (rb2[:] == rb[:]).all()
    torch.manual_seed(0)
    a = rb.sample()
    torch.manual_seed(0)
    b = rb2.sample()
    assert (a == b).all()
    more = _data(5)
    rb.extend(more)
    rb2.extend(more)  # same writer cursor
    assert (rb2[:] == rb[:]).all()


def test_replay_buffer_empty_and_refusals(tmp_path):
    save_replay_buffer(_rb(LazyTensorStorage, False), tmp_path / "rb")
    assert len(load_replay_buffer(_rb(LazyTensorStorage, False), tmp_path / "rb")) == 0
    (tmp_path / "mine").mkdir()
    with pytest.raises(FileExistsError, match="mine"):
        save_replay_buffer(_rb(LazyTensorStorage, False), tmp_path / "mine")
    with pytest.raises(FileNotFoundError):
        load_replay_buffer(_rb(LazyTensorStorage, False), tmp_path / "mine")
    # a crash between the two renames of a save leaves only the previous copy, set aside: it still loads
    rb = _rb(LazyTensorStorage, False)
    rb.extend(_data(5))
    save_replay_buffer(rb, tmp_path / "rb2")
    (tmp_path / "rb2").rename(tmp_path / ".rb2.old-1-abc")
    assert len(load_replay_buffer(_rb(LazyTensorStorage, False), tmp_path / "rb2")) == 5


def test_checkpoint_with_replay_buffer(tmp_path):
    ck = Checkpointer(tmp_path, keep=2)
    rb = _rb(LazyTensorStorage, False)
    for step in (1, 2, 3):
        rb.extend(_data(5))
        ck.save({"s": step}, step, replay_buffers={"main": rb})
    assert [p.name for p in ck.dir.glob("*.replay")] == ["step-3.replay"]
    rb2 = _rb(LazyTensorStorage, False)
    assert ck.load_last(replay_buffers={"main": rb2})["s"] == 3
    assert (rb2[:] == rb[:]).all()


# ---------------------------------------------------------------------------------------------------------- metrics
def _metric_rows(path):
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_metric_namespaces(tmp_path):
    with MetricLogger(tmp_path, tensorboard=False) as log:
        log.log({"train/loss_actor": 1.0, "eval/success_rate": 0.5, "time/fps": 100, "pretrain/bc": 0.1}, 1)
        for bad in ("loss", "debug/x", "train/", "train/a b"):
            with pytest.raises(ValueError, match="metric key"):
                log.log({bad: 1.0}, 2)
        with pytest.raises(ValueError, match="train/x"):
            log.log({"train/x": "abc"}, 2)
    assert len(_metric_rows(tmp_path / "metrics.csv")) == 4


def test_metrics_append_truncate_and_tensorboard(tmp_path):
    with MetricLogger(tmp_path) as log:
        for step in (10, 20, 30):
            log.log({"train/loss": step / 10, "time/fps": 5.0}, step)
    assert list((tmp_path / "tb").iterdir())  # events written
    with MetricLogger(tmp_path) as log:  # resume: append
        log.truncate_after(20)
        log.log({"train/loss": 9.0}, 30)
    rows = _metric_rows(tmp_path / "metrics.csv")
    assert [(int(r["step"]), r["key"]) for r in rows] == [
        (10, "train/loss"),
        (10, "time/fps"),
        (20, "train/loss"),
        (20, "time/fps"),
        (30, "train/loss"),
    ]
    assert float(rows[-1]["value"]) == 9.0


def test_episodes_csv_readable_by_evaluation(tmp_path):
    log = MetricLogger(tmp_path, tensorboard=False)
    log.log_episodes([{"episode": 0, "outcome": "found", "steps": 12, "reward": 3.5, "frame": 12}])
    log.close()
    log = MetricLogger(tmp_path, tensorboard=False)  # reopened: appends
    log.log_episodes(
        [
            {"episode": 1, "outcome": 2, "steps": 40, "reward": -1.25, "frame": 52},
            {"episode": 2, "outcome": "timeout", "steps": 100, "reward": torch.tensor(0.5)},
            {"episode": 3, "outcome": "out", "steps": 7, "reward": -2.0, "frame": 159},
        ]
    )
    with pytest.raises(ValueError, match="bad outcome"):
        log.log_episodes([{"episode": 4, "outcome": "won", "steps": 1, "reward": 0.0}])
    with pytest.raises(ValueError, match="seed"):
        log.log_episodes([{"episode": 4, "outcome": "found", "steps": 1, "reward": 0.0, "seed": 3}])
    log.truncate_after(1000, episode=2)
    log.close()
    tl = read_training_log(tmp_path / "episodes.csv")
    assert tl.episode == (0, 1, 2)
    assert tl.outcome == ("found", "lost", "timeout")
    assert tl.steps == (12, 40, 100)
    assert tl.reward == (3.5, -1.25, 0.5)


# ---------------------------------------------------------------------------------------------- progress and plots
def test_progress_bar():
    with ProgressBar(100, initial=10, disable=True) as bar:
        bar.update(30, episodes=2, success_rate=0.5)
        bar.update(20, episodes=1)
        assert bar.episodes == 3 and bar.success_rate == 0.5
    with ProgressBar(100, disable=False) as bar:
        bar.update(5, episodes=1, success_rate=1.0)
        assert bar.n == 5


def test_plot_learning_curve(tmp_path):
    rng = np.random.default_rng(0)
    with MetricLogger(tmp_path, tensorboard=False) as log:
        log.log_episodes(
            {"episode": i, "outcome": "found" if rng.random() < i / 200 else "lost", "steps": 50, "reward": i / 10}
            for i in range(200)
        )
    out = plot_learning_curve(tmp_path / "episodes.csv", tmp_path / "plots" / "curve.png", window=20)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["curve.png"]
    # written atomically, yet with the permissions of any file the user makes (not the temporary file's 0o600)
    assert out.stat().st_mode & 0o777 == default_file_mode()


def test_finished_episodes_in_the_order_they_ended():
    # two env rows x 4 steps: row 0 ends at step 3 (found), row 1 at steps 1 (lost) and 4 (timeout)
    done = torch.tensor([[0, 0, 1, 0], [1, 0, 0, 1]], dtype=torch.bool).unsqueeze(-1)
    outcome = torch.tensor([[0, 0, 1, 0], [2, 0, 0, 4]]).unsqueeze(-1)
    time = torch.tensor([[1.0, 2.0, 3.0, 1.0], [1.0, 1.0, 2.0, 3.0]]).unsqueeze(-1) * 0.5
    reward = torch.tensor([[0.0, 1.0, 101.0, 0.0], [-100.0, 0.0, 1.0, 2.0]]).unsqueeze(-1)
    nxt = TensorDict({"done": done, "outcome": outcome, "time": time, "episode_reward": reward}, [2, 4])
    rows = finished_episodes(TensorDict({"next": nxt}, [2, 4]), dt=0.5, first_episode=10)
    assert rows == [
        {"episode": 11, "outcome": "lost", "steps": 1, "reward": -100.0},
        {"episode": 12, "outcome": "found", "steps": 3, "reward": 101.0},
        {"episode": 13, "outcome": "timeout", "steps": 3, "reward": 2.0},
    ]
    none = TensorDict({"next": nxt.apply(torch.zeros_like)}, [2, 4])
    assert finished_episodes(none, dt=0.5) == []
