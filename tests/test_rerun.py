"""Rerun recordings: every stream is in the file with the right row counts, logging changes no episode, the CLI."""

from collections import Counter, defaultdict

import numpy as np
import pytest
from rerun.chunk import RrdReader

from plume_rl.cli import main
from plume_rl.evaluation import prepare_evaluation
from plume_rl.viz.rerun_log import METRICS, RerunEpisodeLogger, episode_path, record_episodes, rrd_file

pytestmark = pytest.mark.usefixtures("one_thread")

SHORT = {"max_steps": 40}


def _read(path):
    """Rows per entity and the values of each scalar series, from the file."""
    rows: Counter = Counter()
    scalars: dict[str, list[float]] = defaultdict(list)
    components: dict[str, set[str]] = defaultdict(set)
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        rows[chunk.entity_path] += batch.num_rows
        components[chunk.entity_path] |= set(batch.schema.names)
        if "Scalars:scalars" in batch.schema.names:
            scalars[chunk.entity_path] += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
    return rows, scalars, components


def test_recording_holds_every_stream_of_every_step(tmp_path):
    out = tmp_path / "dp.rrd"
    summary = record_episodes("dp", "paper", out=out, episodes=2, overrides=SHORT, flow_every=4)
    assert out.is_file() and not list(tmp_path.glob(".*partial"))
    rows, scalars, components = _read(out)
    assert len(summary.episodes) == 2
    for e, (_, steps) in enumerate(summary.episodes):
        p = episode_path(e)
        frames = steps + 1  # the reset, then one frame per step
        for name in ("vehicle", "heading", "path", "filaments"):
            assert rows[f"{p}/world/map/{name}"] == frames, name
        for name in ("expert/pi", "expert/alpha"):  # an image per frame, placed on the blocks by a static transform
            assert rows[f"{p}/world/map/{name}"] == frames + 1, name
            assert {"Image:buffer", "Transform3D:translation"} <= components[f"{p}/world/map/{name}"]
        assert rows[f"{p}/world/map/flow"] == len(range(0, frames, 4))
        for name in ("region", "source", "success_radius"):
            assert rows[f"{p}/world/map/{name}"] == 1, name  # static
        # a y-flip on the map, so that +y points up in rerun's y-down 2-D view
        assert "Transform3D:scale" in components[f"{p}/world/map"]
        # scalar series: one value per frame (reward: per step), after the static series style
        for name in METRICS:
            assert len(scalars[f"{p}/metrics/{name}"]) == (steps if name == "reward" else frames), name
        detections = int(sum(scalars[f"{p}/metrics/detection"]))
        assert rows[f"{p}/world/map/detections"] == detections
        assert rows[f"{p}/outcome"] == 1
    assert RrdReader(out).blueprints(), "the file carries a default blueprint"


def test_policies_without_maps_log_no_maps_and_recorded_episodes_are_the_evaluations(tmp_path):
    out = tmp_path / "sc.rrd"
    summary = record_episodes("surge-cast", "paper", out=out, episodes=3, overrides=SHORT)
    rows, _, _ = _read(out)
    assert not any("expert" in e for e in rows)
    assert sorted({e.split("/")[1] for e in rows if e.startswith("/episode")}) == [
        "episode_000",
        "episode_001",
        "episode_002",
    ]
    plain = prepare_evaluation("surge-cast", "paper", episodes=3, num_envs=3, overrides=SHORT).run()
    assert summary.episodes == tuple((r.outcome, r.steps) for r in plain.records)


def test_named_episodes_of_later_waves_are_recorded_under_their_own_index_as_the_evaluation_ran_them(tmp_path):
    # episodes 1 and 7 of an evaluation at 3 vehicles per wave: row 1 of wave 0 and row 1 of wave 2
    out = tmp_path / "ids.rrd"
    summary = record_episodes("surge-cast", "paper", out=out, episode_ids=[7, 1], num_envs=3, overrides=SHORT)
    plain = prepare_evaluation("surge-cast", "paper", episodes=9, num_envs=3, overrides=SHORT).run()
    assert summary.indices == (1, 7)
    assert summary.episodes == tuple((plain.records[i].outcome, plain.records[i].steps) for i in (1, 7))
    rows, scalars, _ = _read(out)
    assert sorted({e.split("/")[1] for e in rows if e.startswith("/episode")}) == ["episode_001", "episode_007"]
    for i in (1, 7):
        p, steps = episode_path(i), plain.records[i].steps
        assert rows[f"{p}/world/map/vehicle"] == steps + 1  # its own episode's frames, no other row's
        assert len(scalars[f"{p}/metrics/reward"]) == steps
        assert sum(scalars[f"{p}/metrics/reward"]) == pytest.approx(plain.records[i].reward)
    with rrd_file(tmp_path / "tabs.rrd", episode_ids=[7, 1]) as logger:  # the layout: a tab per named episode
        prepare_evaluation("surge-cast", "paper", episodes=9, num_envs=3, overrides=SHORT).run(observer=logger)
    assert [t.name for t in logger.blueprint().root_container.contents] == ["episode 1", "episode 7"]
    # the index means nothing without the wave size, and a repeated or negative one is refused, before any work
    for kwargs, match in (
        ({"episode_ids": [1]}, "need num_envs"),
        ({"episode_ids": [1, 1], "num_envs": 3}, r"episodes \[1\] more than once"),
        ({"episode_ids": [-1], "num_envs": 3}, "integers >= 0"),
        ({"episode_ids": [1], "num_envs": 3, "episodes": 2}, "not both"),
        ({"num_envs": 3}, "goes with episode_ids"),
    ):
        with pytest.raises(ValueError, match=match):
            record_episodes("surge-cast", "paper", out=tmp_path / "bad.rrd", overrides=SHORT, **kwargs)
    assert not (tmp_path / "bad.rrd").exists()


def test_logging_changes_no_episode(tmp_path):
    """The observer only reads: the same evaluation with and without it gives the same records."""
    kw = {"episodes": 6, "num_envs": 3, "overrides": SHORT}
    plain = prepare_evaluation("dp", "paper", **kw).run()
    with rrd_file(tmp_path / "x.rrd", episodes=2) as logger:
        observed = prepare_evaluation("dp", "paper", **kw).run(observer=logger)
    strip = [(r.outcome, r.steps, r.reward, r.path_length) for r in plain.records]
    assert strip == [(r.outcome, r.steps, r.reward, r.path_length) for r in observed.records]
    rows, _, _ = _read(tmp_path / "x.rrd")
    assert {e.split("/")[1] for e in rows if e.startswith("/episode")} == {"episode_000", "episode_001"}


def test_a_failed_recording_leaves_no_file(tmp_path):
    with pytest.raises(RuntimeError, match="boom"), rrd_file(tmp_path / "f.rrd", episodes=1):
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_bad_logger_options():
    import rerun as rr

    rec = rr.RecordingStream("t")
    with pytest.raises(ValueError, match="episodes"):
        RerunEpisodeLogger(rec, episodes=0)
    with pytest.raises(ValueError, match="flow_grid"):
        RerunEpisodeLogger(rec, flow_grid=(0, 3))


def test_record_view_and_evaluate_cli(tmp_path, capsys):
    rrd = tmp_path / "a.rrd"
    assert main(["record", "upflow", "--episodes", "2", "--set", "max_steps=20", "--out", str(rrd)]) == 0
    assert "plume-rl view" in capsys.readouterr().out
    size = rrd.stat().st_size
    # never overwritten; wrong suffix; options of the other mode
    assert main(["record", "upflow", "--out", str(rrd)]) == 2
    assert "exists" in capsys.readouterr().err and rrd.stat().st_size == size
    assert main(["record", "upflow", "--out", str(tmp_path / "a.mp4")]) == 2
    assert "'" + str(tmp_path / "a.mp4") + "'" in capsys.readouterr().err
    assert main(["record", "dp", "--out", str(tmp_path / "p.npz")]) == 2
    assert "POLICY" in capsys.readouterr().err
    assert main(["record", "--out", str(tmp_path / "missing" / "b.rrd")]) == 2
    assert "folder" in capsys.readouterr().err
    # named episodes of the evaluation at a wave size; the index alone is refused
    ids = ["record", "upflow", "--episode-ids", "5,2", "--set", "max_steps=20", "--out", str(tmp_path / "ids.rrd")]
    assert main(ids) == 2 and "--num-envs" in capsys.readouterr().err and not (tmp_path / "ids.rrd").exists()
    assert main([*ids, "--num-envs", "4"]) == 0
    printed = capsys.readouterr().out
    assert "2 episodes of 'upflow': 2: " in printed and ", 5: " in printed
    assert main([*ids[:-1], str(tmp_path / "x.rrd"), "--num-envs", "4", "--episodes", "2"]) == 2
    assert "not both" in capsys.readouterr().err
    # the plume mode still writes a recorded-plume file
    assert main(["record", "--steps", "2", "--grid", "5", "5", "--out", str(tmp_path / "p.npz")]) == 0
    assert np.load(tmp_path / "p.npz")["c"].shape[1:] == (5, 5)
    # view
    assert main(["view", str(rrd), "--print-command"]) == 0
    assert capsys.readouterr().out.strip().endswith(str(rrd))
    assert main(["view", str(tmp_path / "nope.rrd")]) == 2
    # evaluate --rerun: one file per policy, checked before any episode runs
    ev = ["evaluate", "upflow", "random", "--episodes", "4", "--num-envs", "4", "--set", "max_steps=20"]
    assert main([*ev, "--out", str(tmp_path / "ev"), "--rerun", str(tmp_path / "ev.rrd"), "--rerun-episodes", "2"]) == 0
    assert (tmp_path / "ev-upflow.rrd").is_file() and (tmp_path / "ev-random.rrd").is_file()
    assert main([*ev, "--out", str(tmp_path / "ev2"), "--rerun", str(tmp_path / "ev.txt")]) == 2
    assert not (tmp_path / "ev2").exists()


def _views(blueprint):
    """``{name: contents}`` of every view in a blueprint (containers walked)."""
    out, todo = {}, [blueprint.root_container]
    while todo:
        node = todo.pop()
        if hasattr(node, "origin"):
            out[node.name] = node.contents
        else:
            todo += list(node.contents)
    return out


@pytest.mark.parametrize(("maps", "alpha_panel"), [(False, False), (True, True)])
def test_the_layout_plots_each_scale_apart_and_shows_alpha_only_for_maps(maps, alpha_panel):
    import rerun as rr

    class Policy:  # stands for a policy with or without the DP expert's maps
        pass

    policy = Policy()
    if maps:
        policy.pi = policy.alpha = np.zeros(4)
    logger = RerunEpisodeLogger(rr.RecordingStream("plume-rl-test"), episodes=1)
    logger.policy = policy
    views = _views(logger.blueprint())
    m = f"{episode_path(0)}/metrics"
    assert views["reward"] == [f"+ {m}/reward"]  # ±100 on its own axis
    assert views["readings"] == [f"+ {m}/concentration", f"+ {m}/detection"]
    assert views["time since detection"] == [f"+ {m}/time_since_detection"]
    assert ("expert α" in views) is alpha_panel
