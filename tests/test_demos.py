"""Expert demonstrations in TorchRL memmap storage: writing, reopening, slicing, mixing with online data, atomicity."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import TrajCounter, TransformedEnv

from plume_rl.demos import (
    DEMO_FORMAT,
    METADATA_FILE,
    collect_demonstrations,
    extend_buffer,
    load_demonstrations,
    read_demonstrations,
    read_metadata,
)
from plume_rl.envs import OUTCOMES, make_env
from plume_rl.policies import UpflowPolicy
from plume_rl.transforms import standard_transforms

# A cheap steady plume: short episodes, few filaments, a short spin-up.
OVERRIDES = {"max_steps": 60, "plume": {"release_rate": 2.0, "spin_up": 20.0, "max_age": 60.0}}
SMALL = dict(episodes=12, num_envs=8, overrides=OVERRIDES)


class DownstreamPolicy(TensorDictModuleBase):
    """Heads with the flow (+x): never finds the source."""

    in_keys = ["flow"]
    out_keys = ["action"]

    def forward(self, td):
        td.set("action", torch.zeros(td.batch_size[0], 1))
        return td


class FailingPolicy(UpflowPolicy):
    """Upflow for ``after`` calls, then raises."""

    def __init__(self, after: int) -> None:
        super().__init__()
        self.after, self.calls = after, 0

    def forward(self, td):
        self.calls += 1
        if self.calls > self.after:
            raise RuntimeError("policy failed on purpose")
        return super().forward(td)


def _listing(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def _runs(ids: torch.Tensor) -> list[tuple[int, int, int]]:
    """``(id, start, stop)`` of every run of equal consecutive ids."""
    cut = (torch.nonzero(ids[1:] != ids[:-1]).flatten() + 1).tolist()
    bounds = [0, *cut, len(ids)]
    return [(int(ids[a]), a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def _slices(sample: TensorDict) -> list[TensorDict]:
    """Splits a flat SliceSampler sample at its slice starts (``is_init``, set by the sampler on each first step)."""
    starts = torch.nonzero(sample["is_init"].reshape(-1)).flatten().tolist() + [sample.shape[0]]
    assert starts[0] == 0
    return [sample[a:b] for a, b in zip(starts[:-1], starts[1:], strict=True)]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """12 upflow episodes on the cheap steady plume, with a 2-pair history, written by a policy factory."""
    seen = []

    def factory(env):
        seen.append(env)
        return UpflowPolicy()

    path = tmp_path_factory.mktemp("demos") / "upflow"
    info = collect_demonstrations(factory, "steady", path, history=2, expert_name="upflow", seed=3, **SMALL)
    assert len(seen) == 1 and isinstance(seen[0], TransformedEnv) and "observation" in seen[0].observation_spec.keys()
    return path, info


def test_layout_ids_and_trajectories(demo):
    path, info = demo
    data, meta = read_demonstrations(path)
    n = data.shape[0]
    assert n == info.steps == meta["steps"] == meta["storage"]["max_size"]  # exactly as many slots as steps
    ids = data["episode"]
    assert ids.dtype == torch.int64 and ids.shape == (n,)
    runs = _runs(ids)
    # one contiguous run per episode, ids -1, -2, ... in finishing (= storage) order
    assert [r[0] for r in runs] == list(range(-1, -info.episodes - 1, -1))
    assert info.id_range == (-12, -1) and meta["id_range"] == [-12, -1]
    done, term, trunc = (data["next", k].reshape(n) for k in ("done", "terminated", "truncated"))
    init = data["is_init"].reshape(n)
    outcome = data["next", "outcome"].reshape(n)
    counts = dict.fromkeys(OUTCOMES[1:], 0)
    for _, a, b in runs:
        assert done[b - 1] and not done[a : b - 1].any()  # done exactly on the last step
        assert init[a] and not init[a + 1 : b].any()  # is_init exactly on the first step
        name = OUTCOMES[int(outcome[b - 1])]
        counts[name] += 1
        assert bool(trunc[b - 1]) == (name == "timeout") and bool(term[b - 1]) == (name != "timeout")
        assert (data["time"][a:b].reshape(-1) == torch.arange(b - a, dtype=torch.float32)).all()
        # TorchRL layout: ("next", obs) at t is obs at t + 1 within an episode
        assert torch.equal(data["next", "observation"][a : b - 1], data["observation"][a + 1 : b])
        assert torch.equal(data["next", "history"][a : b - 1], data["history"][a + 1 : b])
    assert counts == info.outcome_counts == meta["outcome_counts"]
    assert not data["done"].any() and data["action"].shape == (n, 1) and data["history"].shape == (n, 20)


def test_metadata(demo):
    path, info = demo
    meta = json.loads((path / METADATA_FILE).read_text())
    assert meta == info.metadata == read_metadata(path)
    assert meta["format"] == DEMO_FORMAT and meta["version"] == 1
    assert (meta["expert"], meta["scenario"], meta["seed"], meta["num_envs"]) == ("upflow", "steady", 3, 8)
    assert meta["transforms"] == {"stack": "standard_transforms", "history": 2, "window": 5, "normalize": True}
    assert meta["episodes"] == meta["episodes_run"] == 12 and sum(meta["outcome_counts"].values()) == 12
    assert meta["success_rate"] == pytest.approx(meta["outcome_counts"]["found"] / 12)
    assert meta["overrides"] == OVERRIDES and meta["max_steps"] == 60
    data, _ = read_demonstrations(path)
    table = {tuple(row["key"]): row for row in meta["keys"]}
    assert set(table) == {k if isinstance(k, tuple) else (k,) for k in data.keys(True, True)}
    for key, row in table.items():
        leaf = data.get(key)
        assert list(leaf.shape[1:]) == row["shape"] and str(leaf.dtype) == f"torch.{row['dtype']}"
    assert table[("episode",)]["shape"] == [] and table[("observation",)]["shape"] == [9]
    assert "plume_rl" in meta["versions"] and "torchrl" in meta["versions"]


def test_round_trip_in_fresh_process(demo):
    path, info = demo
    script = textwrap.dedent(
        f"""
        import json, torch
        from tensordict.memmap import MemoryMappedTensor
        from plume_rl.demos import load_demonstrations
        rb, meta = load_demonstrations({str(path)!r}, batch_size=32, slice_len=4)
        data = rb.storage[:]
        out = {{
            "len": len(rb),
            "memmap": isinstance(rb.storage._storage["observation"], MemoryMappedTensor),
            "file": str(rb.storage._storage["observation"].filename),
            "ids": torch.unique_consecutive(data["episode"]).tolist(),
            "obs_sum": float(data["observation"].double().sum()),
            "steps": meta["steps"],
        }}
        s = rb.sample()
        out["sample_ids"] = s["episode"].tolist()
        try:
            rb.extend(data[:2])
            out["extend"] = "allowed"
        except RuntimeError:
            out["extend"] = "refused"
        print("RESULT" + json.dumps(out))
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.split("RESULT", 1)[1])
    data, _ = read_demonstrations(path)
    assert out["len"] == out["steps"] == info.steps
    assert out["memmap"] and Path(out["file"]).parent == path / "storage"
    assert out["ids"] == list(range(-1, -13, -1))
    assert out["obs_sum"] == pytest.approx(float(data["observation"].double().sum()))
    assert all(i < 0 for i in out["sample_ids"]) and 0 < len(out["sample_ids"]) <= 32
    assert out["extend"] == "refused"  # the loaded buffer never writes into the user's files


def test_slice_sampler_stays_inside_trajectories(demo):
    path, _ = demo
    rb, meta = load_demonstrations(path, batch_size=40, slice_len=5)
    assert isinstance(rb.sampler, SliceSampler)
    data = rb.storage[:]
    for _ in range(10):
        sample = rb.sample()
        assert sample.shape[0] <= 40
        for sl in _slices(sample):
            assert sl.shape[0] <= 5 and (sl["episode"] == sl["episode"][0]).all()
            idx = sl["index"].reshape(-1)
            assert (idx[1:] - idx[:-1] == 1).all()  # consecutive steps
            assert torch.equal(sl["observation"], data["observation"][idx])
            assert sl["next", "truncated"][-1].all() or sl["next", "done"][-1].all()  # the sampler marks slice ends
    rb_random, _ = load_demonstrations(path, batch_size=7)
    assert rb_random.sample().shape == (7,)
    with pytest.raises(ValueError, match="multiple of slice_len"):
        load_demonstrations(path, batch_size=10, slice_len=4)
    with pytest.raises(ValueError, match="not both"):
        load_demonstrations(path, slice_len=4, sampler=SliceSampler(slice_len=4))


def test_mixing_with_online_data_keeps_trajectories_apart(demo):
    path, info = demo
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(4000),
        sampler=SliceSampler(slice_len=6, traj_key="episode", strict_length=False),
        batch_size=96,
    )
    assert extend_buffer(rb, path, chunk_size=100) == info.steps  # several chunks, episodes never split
    n_demo = len(rb)
    assert torch.equal(rb.storage[:n_demo]["episode"], read_demonstrations(path)[0]["episode"])
    # online data from the same transform stack, ids from TrajCounter: 0, 1, ... (what a collector would give too)
    env = standard_transforms(make_env("steady", 8, seed=11, **OVERRIDES), history=2)
    env.append_transform(TrajCounter())
    online = env.rollout(50, UpflowPolicy(), break_when_any_done=False).reshape(-1)
    online.set("episode", online.get("traj_count").reshape(-1))
    online = online.exclude("traj_count", ("next", "traj_count"))
    assert int(online["episode"].min()) == 0
    rb.extend(online)
    seen = set()
    for _ in range(15):
        for sl in _slices(rb.sample()):
            ids, idx = sl["episode"], sl["index"].reshape(-1)
            assert (ids == ids[0]).all() and (idx[1:] - idx[:-1] == 1).all()
            assert (idx < n_demo).all() == bool(ids[0] < 0) and (idx < n_demo).any() == bool(ids[0] < 0)
            seen.add(bool(ids[0] < 0))
    assert seen == {True, False}
    # a buffer keyed by the collector's id key gets the ids there too
    rb2 = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
    extend_buffer(rb2, path, traj_key=("collector", "traj_ids"))
    assert torch.equal(rb2.storage[:]["collector", "traj_ids"], rb2.storage[:]["episode"])
    with pytest.raises(ValueError, match="overwrite"):
        extend_buffer(TensorDictReplayBuffer(storage=LazyTensorStorage(10)), path)


def test_only_successful_stores_found_episodes(tmp_path):
    info = collect_demonstrations(UpflowPolicy(), "steady", tmp_path / "found", only_successful=True, seed=0, **SMALL)
    data, meta = read_demonstrations(tmp_path / "found")
    k = info.outcome_counts["found"]
    assert k >= 1 and info.episodes == k and info.episodes_run == 12 and meta["only_successful"]
    assert meta["stored_outcome_counts"] == {"found": k, "lost": 0, "out": 0, "timeout": 0}
    runs = _runs(data["episode"])
    assert [r[0] for r in runs] == list(range(-1, -k - 1, -1))
    last = [b - 1 for _, _, b in runs]
    assert (data["next", "outcome"].reshape(-1)[last] == OUTCOMES.index("found")).all()
    assert data["next", "terminated"].reshape(-1)[last].all()


def test_no_successful_episode_is_an_error_and_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError, match="no episode to store"):
        collect_demonstrations(DownstreamPolicy(), "steady", tmp_path / "none", only_successful=True, **SMALL)
    assert list(tmp_path.iterdir()) == []


def test_existing_path_is_refused_and_untouched(tmp_path):
    target = tmp_path / "mine"
    target.mkdir()
    (target / "notes.txt").write_text("keep me")
    before = _listing(target)
    policy = FailingPolicy(after=0)  # would raise if it were ever called
    with pytest.raises(FileExistsError, match="mine"):
        collect_demonstrations(policy, "steady", target, **SMALL)
    assert policy.calls == 0 and _listing(target) == before and list(tmp_path.iterdir()) == [target]
    (tmp_path / "afile").write_text("x")
    with pytest.raises(FileExistsError, match="afile"):
        collect_demonstrations(policy, "steady", tmp_path / "afile", **SMALL)


def test_failure_midway_leaves_no_partial_directory(tmp_path):
    policy = FailingPolicy(after=30)
    with pytest.raises(RuntimeError, match="on purpose"):
        collect_demonstrations(policy, "steady", tmp_path / "demo", **SMALL)
    assert policy.calls == 31 and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"episodes": 0}, ValueError, "episodes"),
        ({"episodes": 4, "num_envs": 0}, ValueError, "num_envs"),
        ({"episodes": 4, "window": 0}, ValueError, "window"),
        ({"episodes": 4, "history": -1}, ValueError, "history"),
        ({"episodes": 4, "scenario": "no-such-scenario"}, FileNotFoundError, "no-such-scenario"),
        ({"episodes": 4, "policy": 42}, TypeError, "42"),
        ({"episodes": 4, "policy": lambda env: 42}, TypeError, "42"),
    ],
    ids=["episodes", "num_envs", "window", "history", "scenario", "policy", "factory"],
)
def test_invalid_arguments_fail_before_work(tmp_path, kwargs, error, match):
    scenario = kwargs.pop("scenario", "steady")
    policy = kwargs.pop("policy", FailingPolicy(after=0))
    with pytest.raises(error, match=match):
        collect_demonstrations(policy, scenario, tmp_path / "demo", num_envs=kwargs.pop("num_envs", 8), **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_load_errors_name_the_problem(tmp_path, demo):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_demonstrations(tmp_path / "nowhere")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="demos.json"):
        load_demonstrations(empty)
    (empty / METADATA_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_demonstrations(empty)
    (empty / METADATA_FILE).write_text(json.dumps({"format": "something-else", "version": 1}))
    with pytest.raises(ValueError, match="something-else"):
        load_demonstrations(empty)
    meta = dict(demo[1].metadata)
    (empty / METADATA_FILE).write_text(json.dumps({**meta, "version": 99}))
    with pytest.raises(ValueError, match="version 99"):
        load_demonstrations(empty)
    (empty / METADATA_FILE).write_text(json.dumps(meta))
    with pytest.raises(FileNotFoundError, match="storage"):
        load_demonstrations(empty)


def test_loaded_buffer_is_read_only(demo):
    path, _ = demo
    before = _listing(path)
    rb, _ = load_demonstrations(path, batch_size=8)
    with pytest.raises(RuntimeError):
        rb.extend(rb.storage[:4])
    rb.sample()
    del rb
    assert _listing(path) == before


def test_dp_expert_demonstrations(tmp_path):
    dp = pytest.importorskip("plume_rl.policies.dp_expert")
    info = collect_demonstrations(
        dp.DPExpert, "steady", tmp_path / "dp", episodes=4, num_envs=4, overrides=OVERRIDES, seed=1
    )
    data, meta = read_demonstrations(tmp_path / "dp")
    assert meta["expert"] == "DPExpert" and info.episodes == 4 and info.steps == data.shape[0]
    assert [r[0] for r in _runs(data["episode"])] == [-1, -2, -3, -4]
    assert torch.isfinite(data["action"]).all() and (data["action"].abs() <= math.pi + 1e-5).all()
    assert os.path.isdir(tmp_path / "dp" / "storage")


def test_demos_cli(tmp_path, capsys):
    from plume_rl.cli import main

    out = tmp_path / "cli-demos"
    args = ["demos", "upflow", "--scenario", "steady", "--episodes", "4", "--num-envs", "4"]
    args += ["--set", "max_steps=40", "--set", "plume.spin_up=20", "--out", str(out)]
    assert main(args) == 0
    assert "4 episodes" in capsys.readouterr().out
    rb, meta = load_demonstrations(out)
    assert meta["episodes"] == 4 and len(rb) == meta["steps"]
    assert main(args) == 2  # never overwritten
    assert "exists" in capsys.readouterr().err
    # demonstrations are training data: evaluation seeds are refused
    assert main(["demos", "upflow", "--seed", str(1 << 40), "--out", str(tmp_path / "x")]) == 2
    assert "seed" in capsys.readouterr().err
    assert main(["demos", "no-such-expert", "--out", str(tmp_path / "y")]) == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    # an extra observation feature: recorded in the stack, and in the observation; an unknown one is refused first
    extra = tmp_path / "extra"
    assert main([*args[:-1], str(extra), "--extra-features", "ever_detected"]) == 0
    rb, meta = load_demonstrations(extra)
    assert meta["transforms"]["extra_features"] == ["ever_detected"] and rb[:]["observation"].shape[-1] == 10
    capsys.readouterr()
    assert main([*args[:-1], str(tmp_path / "z"), "--extra-features", "ever_detcted"]) == 2
    assert "ever_detcted" in capsys.readouterr().err and not (tmp_path / "z").exists()
