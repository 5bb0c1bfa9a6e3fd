"""The paper's figures: each is a PNG that shows something, drawn from real rollouts and logs; bad input fails."""

import csv

import numpy as np
import pytest
from matplotlib.image import imread

from plume_rl.viz.figures import PathRecorder, learning_curves, plume_shapes, trajectory_figure

pytestmark = pytest.mark.usefixtures("one_thread")

SHORT = {"max_steps": 25}


def _drawn(path):
    """The PNG's pixels vary (something was drawn, not a blank canvas)."""
    assert path.read_bytes()[:4] == b"\x89PNG"
    img = imread(path)
    assert img.shape[0] > 200 and img.shape[1] > 200
    return float(np.std(img[..., :3]))


def test_plume_shapes_grow_from_early_to_late(tmp_path):
    out = plume_shapes("paper", out=tmp_path / "f6.png", moments=(10.0, 60.0))
    assert _drawn(out) > 0.01
    with pytest.raises(ValueError, match="moments"):
        plume_shapes("paper", out=tmp_path / "x.png", moments=(60.0, 10.0))


def test_path_recorder_keeps_every_position_and_trajectory_figure(tmp_path):
    from plume_rl.evaluation import prepare_evaluation

    prep = prepare_evaluation("upflow", "paper", episodes=4, num_envs=4, overrides=SHORT)
    rec = PathRecorder()
    report = prep.run(observer=rec)
    for r, path in zip(report.records, rec.paths, strict=True):
        assert len(path) == r.steps + 1  # the start and one position per step
        steps = np.linalg.norm(np.diff(np.asarray(path), axis=0), axis=-1)
        assert np.all(steps <= prep.env.scenario.vehicle_speed * prep.env.scenario.dt * 1.001)
        assert np.isclose(steps.sum(), r.path_length, rtol=1e-4)
    assert set(rec.plumes) == set(range(4))  # each row's plume on its last step
    out = trajectory_figure({"upflow": "upflow"}, "paper", out=tmp_path / "f7.png", plumes=2, overrides=SHORT)
    assert _drawn(out) > 0.01
    with pytest.raises(ValueError, match="policy"):
        trajectory_figure({}, out=tmp_path / "y.png")


def test_learning_curves_from_training_logs(tmp_path):
    rng = np.random.default_rng(0)
    logs = {}
    for name in ("a", "b"):
        path = tmp_path / f"{name}.csv"
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["episode", "outcome", "steps", "reward"])
            for e in range(1, 301):
                ok = rng.random() < e / 300
                w.writerow([e, "found" if ok else "lost", 40, 100.0 if ok else -100.0])
        logs[name] = path
    out = learning_curves(logs, out=tmp_path / "f8.png", window=20)
    assert _drawn(out) > 0.01
    with pytest.raises(FileNotFoundError):
        learning_curves({"x": tmp_path / "missing.csv"}, out=tmp_path / "z.png")
    with pytest.raises(ValueError, match="window"):
        learning_curves(logs, out=tmp_path / "z.png", window=0)
    assert not (tmp_path / "z.png").exists()
