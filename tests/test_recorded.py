"""Recorded plumes: the record command, the .npz format, and the env replaying a recording."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch
import yaml
from torchrl.envs.utils import check_env_specs

from plume_rl import make_env
from plume_rl.cli import main
from plume_rl.config import ConfigError
from plume_rl.envs.record import record, record_plume, simulate
from plume_rl.envs.scenario import load_scenario
from plume_rl.physics import Recording, load_recording, save_recording
from plume_rl.policies import UpflowPolicy

# A short, cheap simulated plume: 'steady' with a short spin-up and a small filament ring.
QUICK = {"plume": {"spin_up": 10.0, "max_age": 25.0}}

# A smooth plume (large filaments) in a meandering Farrell flow on a 50 m x 30 m region. The flow grid (11 x 7, 5 m)
# is aligned with the 1 m recording grid, so the recorded flow reproduces the simulator's bilinear flow exactly.
SMOOTH_STEPS = 12
SMOOTH = {
    "region": [0.0, 50.0, 35.0, 65.0],
    "max_steps": SMOOTH_STEPS,
    "flow": {"grid": [11, 7]},
    "source": {"x": [10.0, 12.0], "y": [48.0, 52.0]},
    "plume": {"initial_size": 3.0, "max_age": 40.0, "spin_up": 40.0},
}


def _write_yaml(path, **data):
    path.write_text(yaml.safe_dump(data))
    return path


def _interp(rec: Recording, t: float, x: float, y: float) -> np.ndarray:
    """(c, u, v) of a recording at record time t and point (x, y), in float64: linear in time, bilinear in space,
    constant outside the grid and the record."""
    T, ny, nx = rec.c.shape
    f = min(max(t / rec.dt, 0.0), T - 1.0)
    k0 = min(math.floor(f), T - 2)
    w = f - k0
    fx = min(max((x - rec.origin[0]) / rec.spacing[0], 0.0), nx - 1.0)
    fy = min(max((y - rec.origin[1]) / rec.spacing[1], 0.0), ny - 1.0)
    i0, j0 = min(math.floor(fx), nx - 2), min(math.floor(fy), ny - 2)
    wx, wy = fx - i0, fy - j0
    out = []
    for field in (rec.c, rec.u, rec.v):
        frame = field[k0].astype(np.float64) * (1 - w) + field[k0 + 1].astype(np.float64) * w
        cell = frame[j0 : j0 + 2, i0 : i0 + 2]
        out.append(
            (cell[0, 0] * (1 - wx) + cell[0, 1] * wx) * (1 - wy) + (cell[1, 0] * (1 - wx) + cell[1, 1] * wx) * wy
        )
    return np.array(out)


# ---------------------------------------------------------------------------------------------------- (a) round trip
def test_record_round_trip(tmp_path):
    rec = record("steady", steps=40, grid=(51, 51), seed=4, **QUICK)
    assert rec.c.shape == rec.u.shape == rec.v.shape == (41, 51, 51)
    assert rec.c.dtype == np.float32
    assert rec.origin == (0.0, 0.0) and rec.spacing == (2.0, 2.0) and rec.dt == 1.0
    assert 15.0 <= rec.source[0] <= 45.0 and 30.0 <= rec.source[1] <= 70.0
    assert rec.c.max() > 0.1 and rec.c.min() >= 0.0
    np.testing.assert_array_equal(rec.u, 1.0)  # the steady scenario's uniform flow along +x
    np.testing.assert_array_equal(rec.v, 0.0)

    path = save_recording(tmp_path / "plume.npz", rec)
    back = load_recording(path)
    for key in ("c", "u", "v"):
        np.testing.assert_array_equal(getattr(back, key), getattr(rec, key))
    assert (back.origin, back.spacing, back.dt, back.source) == (rec.origin, rec.spacing, rec.dt, rec.source)
    assert back.duration == 40.0
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left behind

    # record_plume writes what record gives (same seed) and refuses to overwrite.
    again = record_plume("steady", steps=5, grid=(21, 11), seed=4, path=tmp_path / "again.npz", **QUICK)
    np.testing.assert_array_equal(load_recording(again).c, record("steady", steps=5, grid=(21, 11), seed=4, **QUICK).c)
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        record_plume("steady", steps=40, path=again)


def test_recorded_frames_match_the_simulator():
    """Frame k of a recording is the simulated plume k steps after the spin-up, sampled at the grid nodes."""
    rec = record("steady", steps=3, grid=(6, 11), seed=2, **QUICK)
    nodes = torch.tensor([[0.0, 0.0], [40.0, 50.0], [100.0, 100.0]])  # grid nodes [0,0], [5,2], [10,5]
    idx = [(0, 0), (5, 2), (10, 5)]
    for k, (model, state) in enumerate(simulate("steady", steps=3, seed=2, **QUICK)):
        c = model.concentration(state, nodes.unsqueeze(0))[0].numpy()
        np.testing.assert_allclose([rec.c[k, j, i] for j, i in idx], c, rtol=1e-5, atol=1e-7)


def test_record_command_line(tmp_path, capsys):
    out = tmp_path / "cli.npz"
    argv = ["record", "--scenario", "steady", "--steps", "3", "--grid", "5", "4", "--seed", "1", "--out", str(out)]
    assert main(argv) == 0
    assert "wrote" in capsys.readouterr().out
    rec = load_recording(out)
    assert rec.c.shape == (4, 4, 5)
    assert rec.spacing == (25.0, 100.0 / 3)
    assert main(argv) == 2  # refuses to overwrite
    assert "refusing to overwrite" in capsys.readouterr().err


def test_record_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="grid"):
        record("steady", steps=2, grid=(1, 5), **QUICK)
    with pytest.raises(ValueError, match="steps"):
        record("steady", steps=0, **QUICK)
    with pytest.raises(ValueError, match=".npz"):
        record_plume("steady", steps=2, path=tmp_path / "plume.txt")
    src = save_recording(tmp_path / "src.npz", _synthetic())
    yml = _write_yaml(tmp_path / "rec.yaml", plume={"model": "recorded", "path": src.name})
    with pytest.raises(ValueError, match="only simulated plumes"):
        record(yml, steps=2)


# ---------------------------------------------------------------------------------------------------- (b) replaying
def _synthetic(seed: int = 0, frames: int = 40) -> Recording:
    """Random fields on a grid a little larger than the default region, with frames 0.7 s apart."""
    g = np.random.default_rng(seed)
    shape = (frames, 13, 11)
    return Recording(
        c=g.uniform(0.0, 1.0, shape).astype(np.float32),
        u=(1.0 + 0.3 * g.standard_normal(shape)).astype(np.float32),
        v=(0.3 * g.standard_normal(shape)).astype(np.float32),
        origin=(-5.0, -5.0),
        spacing=(11.0, 9.0),
        dt=0.7,
        source=(30.0, 50.0),
    )


def test_env_replays_a_recording(tmp_path):
    rec = _synthetic()
    save_recording(tmp_path / "synthetic.npz", rec)
    yml = _write_yaml(
        tmp_path / "replay.yaml",
        name="replay",
        max_steps=10,
        lost_after=1000.0,
        plume={"model": "recorded", "path": "synthetic.npz"},  # relative to the YAML's folder
        sensor={"threshold": 0.5},
    )
    env = make_env(yml, 4, seed=0)
    check_env_specs(env)

    env.set_seed(0)
    td = env.reset()
    offset = env.plume_state["offset"].numpy().astype(np.float64)
    assert offset.shape == (4,)
    assert np.all((offset >= 0) & (offset <= rec.duration - 10.0)) and len(set(offset)) == 4
    np.testing.assert_array_equal(td["truth", "source"].numpy(), np.tile([30.0, 50.0], (4, 1)))
    g = torch.Generator().manual_seed(1)
    for step in range(11):
        if step:
            td["action"] = (torch.rand(4, 1, generator=g) * 2 - 1) * math.pi
            td = env.step(td)["next"]
        pos, t = td["position"].numpy().astype(np.float64), td["time"].numpy()[:, 0].astype(np.float64)
        np.testing.assert_allclose(env.plume_state["time"].numpy(), t, rtol=0, atol=1e-5)
        expected = np.stack([_interp(rec, offset[b] + t[b], *pos[b]) for b in range(4)])
        np.testing.assert_allclose(td["concentration"].numpy()[:, 0], expected[:, 0], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(td["flow"].numpy(), expected[:, 1:], rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(td["detection"].numpy()[:, 0], (td["concentration"].numpy()[:, 0] >= 0.5))
    assert td["truncated"].all() or td["terminated"].any()


def test_recorded_plume_agrees_with_the_simulator(tmp_path):
    """A vehicle on the recording of a smooth simulated plume reads what the simulator gives at its point and time."""
    seed = 3
    rec = record("paper", steps=SMOOTH_STEPS, grid=(51, 31), seed=seed, **SMOOTH)
    save_recording(tmp_path / "smooth.npz", rec)
    yml = _write_yaml(
        tmp_path / "smooth.yaml",
        region=SMOOTH["region"],
        max_steps=SMOOTH_STEPS,  # the episode spans the whole record, so every episode starts at record time 0
        lost_after=1000.0,
        plume={"model": "recorded", "path": str(tmp_path / "smooth.npz")},
        start={"downstream": [20.0, 30.0], "crosswind": [-2.0, 2.0]},
    )
    env = make_env(yml, 4, seed=0)
    td = env.reset()
    np.testing.assert_array_equal(env.plume_state["offset"].numpy(), 0.0)
    sim = list(simulate("paper", steps=SMOOTH_STEPS, seed=seed, **SMOOTH))
    np.testing.assert_allclose(td["truth", "source"][0].numpy(), sim[0][0].source(sim[0][1])[0].numpy())
    peak = float(rec.c.max())
    seen = []
    for k in range(SMOOTH_STEPS + 1):
        if k:
            td["action"] = torch.full((4, 1), math.pi)  # upstream, along the plume
            td = env.step(td)["next"]
        model, state = sim[k]
        pts = td["position"].unsqueeze(0)
        c_sim = model.concentration(state, pts)[0]
        # Bilinear interpolation of Gaussians of std >= 3 m on a 1 m grid: error below ~1/36 of the peak.
        torch.testing.assert_close(td["concentration"][:, 0], c_sim, rtol=0.0, atol=0.03 * peak)
        torch.testing.assert_close(td["flow"], model.velocity(state, pts)[0], rtol=0.0, atol=1e-4)
        seen.append(c_sim)
    assert torch.stack(seen).max() > 0.25 * peak  # the vehicles were in the plume: the check is not vacuous
    assert (td["outcome"] == 4).all()  # timeout


# ---------------------------------------------------------------------------------------------------- (c) bad files
def _arrays(**changes):
    a = np.zeros((3, 4, 5), dtype=np.float32)
    data = {"c": a, "u": a, "v": a, "origin": np.zeros(2), "spacing": np.ones(2), "dt": np.array(1.0)}
    data["source"] = np.array([1.0, 2.0])
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    return data


BAD = {
    "missing": ({"dt": None}, r"missing key\(s\) \['dt'\]"),
    "missing_u": ({"u": None}, r"missing key\(s\) \['u'\]"),
    "shape": ({"u": np.zeros((3, 4, 6), dtype=np.float32)}, "key 'u' must be a float array of shape"),
    "ndim": ({"c": np.zeros((4, 5), dtype=np.float32)}, "key 'c'"),
    "int": ({"v": np.zeros((3, 4, 5), dtype=np.int32)}, "key 'v' must be a float array"),
    "nan": ({"v": np.full((3, 4, 5), np.nan, dtype=np.float32)}, "key 'v' contains NaN"),
    "inf": ({"c": np.full((3, 4, 5), np.inf, dtype=np.float32)}, "key 'c' contains NaN or inf"),
    "one_frame": ({k: np.zeros((1, 4, 5), np.float32) for k in "cuv"}, "key 'c' needs at least 2 frames"),
    "dt_zero": ({"dt": np.array(0.0)}, "key 'dt' must be one number > 0"),
    "dt_negative": ({"dt": np.array(-1.0)}, "key 'dt' must be one number > 0"),
    "dt_nan": ({"dt": np.array(np.nan)}, "key 'dt' must be one number > 0"),
    "dt_two": ({"dt": np.array([1.0, 2.0])}, "key 'dt'"),
    "spacing_zero": ({"spacing": np.array([0.0, 1.0])}, "key 'spacing' must be > 0"),
    "spacing_negative": ({"spacing": np.array([1.0, -2.0])}, "key 'spacing' must be > 0"),
    "spacing_shape": ({"spacing": np.ones(3)}, "key 'spacing' must be 2 finite numbers"),
    "origin_nan": ({"origin": np.array([np.nan, 0.0])}, "key 'origin' must be 2 finite numbers"),
    "source_shape": ({"source": np.array(1.0)}, "key 'source' must be 2 finite numbers"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_files_are_rejected(tmp_path, case):
    changes, message = BAD[case]
    path = tmp_path / f"{case}.npz"
    np.savez(path, **_arrays(**changes))
    with pytest.raises(ValueError, match=message) as err:
        load_recording(path)
    assert str(path) in str(err.value)


def test_valid_file_loads(tmp_path):
    np.savez(tmp_path / "ok.npz", **_arrays(c=np.ones((3, 4, 5), dtype=np.float64)))
    rec = load_recording(tmp_path / "ok.npz")
    assert rec.c.dtype == np.float32 and rec.region.x_max == 4.0 and rec.region.y_max == 3.0 and rec.duration == 2.0


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_recording(tmp_path / "nope.npz")
    yml = _write_yaml(tmp_path / "s.yaml", plume={"model": "recorded", "path": "nope.npz"})
    with pytest.raises(FileNotFoundError, match=re.escape(str(tmp_path / "nope.npz"))):
        make_env(yml, 1)


def test_bad_file_through_a_scenario(tmp_path):
    np.savez(tmp_path / "bad.npz", **_arrays(spacing=np.array([1.0, 0.0])))
    yml = _write_yaml(tmp_path / "s.yaml", plume={"model": "recorded", "path": "bad.npz"})
    with pytest.raises(ValueError, match="bad.npz: key 'spacing'"):
        make_env(yml, 1)


def test_save_refuses_to_overwrite(tmp_path):
    path = save_recording(tmp_path / "r.npz", _synthetic(frames=3))
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        save_recording(path, _synthetic(seed=1, frames=3))
    assert path.read_bytes() == before
    with pytest.raises(ValueError, match=r"\.npz"):
        save_recording(tmp_path / "r.npy", _synthetic(frames=3))


@pytest.mark.parametrize("case", ["garbage", "npy", "dt_text", "origin_text", "dt_inf"])
def test_unreadable_files_name_the_file(tmp_path, case):
    path = tmp_path / f"{case}.npz"
    if case == "garbage":
        path.write_bytes(b"not a zip archive")
    elif case == "npy":
        with open(path, "wb") as f:
            np.save(f, np.zeros(3))
    elif case == "dt_text":
        np.savez(path, **_arrays(dt=np.array("one")))
    elif case == "origin_text":
        np.savez(path, **_arrays(origin=np.array(["a", "b"])))
    else:
        np.savez(path, **_arrays(dt=np.array(np.inf)))
    with pytest.raises(ValueError) as err:
        load_recording(path)
    assert str(path) in str(err.value)


def test_recorded_flow_carries_simulated_filaments_like_the_same_analytic_flow(tmp_path):
    # A recorded uniform flow must give the same plume as UniformFlow with that velocity.
    frames, n = 200, 6
    u = np.full((frames, n, n), 0.8, np.float32)
    np.savez(
        tmp_path / "flow.npz", u=u, v=np.zeros_like(u), origin=np.zeros(2), spacing=np.full(2, 20.0), dt=np.array(1.0)
    )
    common = {
        "plume": {"dispersion": 0.0, "spin_up": 40.0, "max_age": 60.0},
        "source": {"x": [30.0, 30.0], "y": [50.0, 50.0]},
        "start": {"downstream": [15.0, 15.0], "crosswind": [1.0, 1.0]},
        "lost_after": 500.0,
        "max_steps": 50,
    }
    (tmp_path / "rec.yaml").write_text(yaml.safe_dump({**common, "flow": {"kind": "recorded", "path": "flow.npz"}}))
    rec = make_env(tmp_path / "rec.yaml", 2, seed=0, spare_plumes=0)
    ana = make_env(
        "steady",
        2,
        seed=0,
        spare_plumes=0,
        flow={"kind": "uniform", "speed": 0.8, "direction_deg": [0.0, 0.0]},
        **common,
    )
    a = rec.rollout(20, UpflowPolicy(), break_when_any_done=False)
    b = ana.rollout(20, UpflowPolicy(), break_when_any_done=False)
    torch.testing.assert_close(a["next", "flow"], b["next", "flow"])
    torch.testing.assert_close(a["next", "concentration"], b["next", "concentration"], rtol=1e-4, atol=1e-6)
    assert a["next", "detection"].any()


def test_recorded_flow_needs_a_path_and_a_flow_file(tmp_path):
    (tmp_path / "a.yaml").write_text(yaml.safe_dump({"flow": {"kind": "recorded"}}))
    with pytest.raises(ConfigError, match="flow.path"):
        load_scenario(tmp_path / "a.yaml")
    np.savez(tmp_path / "f.npz", u=np.zeros((3, 2, 2)), origin=np.zeros(2), spacing=np.ones(2), dt=np.array(1.0))
    with pytest.raises(ValueError, match=r"f\.npz.*missing key.*'v'"):
        load_recording(tmp_path / "f.npz", flow_only=True)
