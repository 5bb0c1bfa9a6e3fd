"""The fused filament loops (plume_rl.physics.fused) against the eager torch kernels they replace."""

from __future__ import annotations

import math

import pytest
import torch

from plume_rl.physics import fused
from plume_rl.physics.filaments import FilamentParams, FilamentPlume
from plume_rl.physics.flow import ColouredNoise, FarrellFlow
from plume_rl.physics.gaussian_sum import filament_concentration
from plume_rl.physics.grid import Rect

pytestmark = pytest.mark.skipif(not fused.AVAILABLE, reason="needs numba (the fast extra)")

REGION = Rect(0.0, 100.0, 0.0, 100.0)
CPU = torch.device("cpu")


def _model(fused_on: bool, dispersion: float = 0.3) -> FilamentPlume:
    flow = FarrellFlow(REGION, shape=(11, 11), speed=1.0, direction_deg=(-20.0, 20.0), noise=ColouredNoise(0.2))
    params = FilamentParams(release_rate=10.0, max_age=40.0, dispersion=dispersion)
    return FilamentPlume(flow, params, REGION, spin_up=30.0, fused=fused_on)


def _spun_up(model: FilamentPlume, b: int = 6, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    src = torch.stack([torch.full((b,), 10.0), torch.linspace(30.0, 70.0, b)], dim=-1)
    return model.reset(b, dt=1.0, generator=g, device=CPU, source=src), g


def test_deterministic_part_agrees_with_the_eager_step():
    # With no dispersion the step is deterministic: advection, switching off, ageing and the releases' placement.
    eager, fast = _model(False, dispersion=0.0), _model(True, dispersion=0.0)
    state, _ = _spun_up(eager)
    state["pos"][0, :5] = torch.tensor([150.0, 50.0])  # a few filaments outside the region: switched off
    for seed in range(3):
        a = eager.step(state, 1.0, generator=torch.Generator().manual_seed(seed))
        b = fast.step(state, 1.0, generator=torch.Generator().manual_seed(seed))
        assert torch.equal(a["active"], b["active"]) and torch.equal(a["slot"], b["slot"])
        on = a["active"]  # switched-off slots' positions are never read again (the eager path moves them anyway)
        torch.testing.assert_close(b["pos"][on], a["pos"][on], rtol=0, atol=1e-4)
        torch.testing.assert_close(b["age"], a["age"], rtol=0, atol=1e-5)
        torch.testing.assert_close(b["flow"]["uv"], a["flow"]["uv"])  # the flow is stepped by the same code
        state = a


def test_the_input_state_is_not_modified():
    fast = _model(True)
    state, g = _spun_up(fast)
    before = state.clone()
    fast.step(state, 1.0, generator=g)
    assert (state == before).all()


def test_concentration_agrees_with_the_dense_sum():
    model = _model(True)
    state, _ = _spun_up(model, b=5)
    points = torch.rand(5, 7, 2, generator=torch.Generator().manual_seed(1)) * 100.0
    p = model.params
    dense = filament_concentration(points, state["pos"], state["age"], state["active"], p.initial_size**2,
                                   p.growth_rate, p.amount)  # fmt: skip
    fast = model.concentration(state, points)
    assert fast.shape == dense.shape and fast.dtype == dense.dtype
    torch.testing.assert_close(fast, dense, rtol=1e-4, atol=1e-30)
    assert (dense > 0).any()


def test_walk_normals_are_standard_and_independent():
    z = fused.walk_normals(12345, 64, 4096).reshape(-1, 2).double()
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01
    assert abs(torch.corrcoef(z.T)[0, 1]) < 0.01
    # the 4th moment of a standard normal is 3; tails present
    assert abs(z.pow(4).mean() - 3.0) < 0.05 and z.abs().max() > 4.0
    other = fused.walk_normals(12346, 64, 4096).reshape(-1, 2).double()
    assert abs(torch.corrcoef(torch.stack([z[:, 0], other[:, 0]]))[0, 1]) < 0.01
    assert torch.equal(fused.walk_normals(12345, 64, 4096), fused.walk_normals(12345, 64, 4096))


def test_the_random_walk_has_the_papers_variance():
    # Still air: one step moves each filament by sigma * sqrt(dt) * N(0, 1) per axis.
    model = _model(True, dispersion=0.3)
    b, n, dt = 64, 400, 0.5
    pos = torch.full((b, n, 2), 50.0)
    age = torch.zeros(b, n)
    active = torch.ones(b, n, dtype=torch.bool)
    uv = torch.zeros(b, 2, 11, 11)
    src = torch.full((b, 2), 10.0)
    slot = torch.zeros(b, dtype=torch.long)
    out, _, _ = fused.advance_on_grid_fused(
        pos, age, active, uv, src, slot, 7, dt=dt, sigma=0.3, bounds=(-5.0, 105.0, -5.0, 105.0),
        origin=model.flow.origin, spacing=model.flow.spacing, n_new=5,
    )  # fmt: skip
    d = (out[:, 5:] - 50.0).reshape(-1, 2).double() / (0.3 * math.sqrt(dt))
    assert abs(d.mean()) < 0.02 and abs(d.std() - 1.0) < 0.02


def test_runs_are_reproducible_and_independent_of_the_thread_count():
    numba = pytest.importorskip("numba")
    model = _model(True)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one, _ = _spun_up(model, seed=3)
        numba.set_num_threads(max(2, threads))
        two, _ = _spun_up(model, seed=3)
    finally:
        numba.set_num_threads(threads)
    assert torch.equal(one["pos"], two["pos"]) and torch.equal(one["active"], two["active"])
    three, _ = _spun_up(model, seed=4)
    assert not torch.equal(one["pos"], three["pos"])


def test_fused_plume_statistics_match_the_eager_plume():
    # Same model but for the random stream: the plumes' mean concentration field agrees within sampling noise.
    b = 48
    points = torch.stack(torch.meshgrid(torch.linspace(20, 90, 8), torch.linspace(20, 80, 7), indexing="xy"), -1)
    points = points.reshape(1, -1, 2).expand(b, -1, -1)
    means = []
    for f in (False, True):
        model = _model(f)
        state, _ = _spun_up(model, b=b, seed=11)
        means.append(model.concentration(state, points).mean(0))
        live = state["active"].float().mean()
        assert 0.3 < live < 1.0
    scale = means[0].max()
    assert (means[1] - means[0]).abs().max() < 0.25 * scale


def test_env_with_the_fused_plume_passes_its_specs():
    from torchrl.envs.utils import check_env_specs

    import plume_rl

    env = plume_rl.make_env("paper", 4, seed=0, plume={"fused": True, "spin_up": 10.0})
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", "concentration"].shape == (4, 5, 1)


def test_the_fused_loops_leave_torchs_thread_count_alone():
    # Numba's OpenMP layer sets the calling thread's OpenMP thread count, which torch reads: a one-thread process
    # (a Ray trial) ran torch on two threads after its first fused step. A fresh process: the layer's start counts too.
    import subprocess
    import sys

    code = (
        "import torch; torch.set_num_threads(1)\n"
        "from plume_rl.envs import make_env\n"
        "env = make_env('paper', 4, seed=0, plume={'fused': True, 'spin_up': 5.0})\n"
        "env.rollout(3); n1 = torch.get_num_threads()\n"
        "torch.set_num_threads(2); env.rollout(3); n2 = torch.get_num_threads()\n"
        "print(n1, n2)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.split() == ["1", "2"]
