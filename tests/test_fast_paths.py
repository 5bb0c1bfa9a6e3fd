"""The plume core's fast paths against their references: culled vs dense sums, planar vs interleaved grid advance,
the live-only noise's statistics, and the compiled kernels (slow tier: they compile first)."""

from __future__ import annotations

import math

import pytest
import torch

from plume_rl.physics.euler_maruyama import _advance_grid_planar, advance_on_grid
from plume_rl.physics.filaments import FilamentParams, FilamentPlume
from plume_rl.physics.flow import ColouredNoise, FarrellFlow, UniformFlow
from plume_rl.physics.gaussian_sum import culled_concentration, gaussian_concentration
from plume_rl.physics.grid import Rect

REGION = Rect(0.0, 100.0, 0.0, 100.0)
CPU = torch.device("cpu")


def _farrell_plume(**kw) -> FilamentPlume:
    flow = FarrellFlow(REGION, shape=(11, 11), speed=1.0, direction_deg=(-20.0, 20.0), noise=ColouredNoise(0.2))
    return FilamentPlume(flow, FilamentParams(release_rate=10.0, max_age=60.0), REGION, spin_up=40.0, **kw)


def _spun_up(model: FilamentPlume, b: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    src = torch.stack([torch.full((b,), 10.0), torch.linspace(30.0, 70.0, b)], dim=-1)
    return model.reset(b, dt=1.0, generator=g, device=CPU, source=src), g


def test_culled_concentration_equals_the_dense_sum():
    model = _farrell_plume()
    state, _ = _spun_up(model, b=4)
    p = model.params
    g = torch.Generator().manual_seed(3)
    points = torch.rand(4, 16, 2, generator=g) * torch.tensor([100.0, 100.0])
    points[:, :4] = state["source"].unsqueeze(1) + torch.tensor([5.0, 0.0])  # some points inside the plume
    var = p.initial_size**2 + p.growth_rate * state["age"]
    weight = state["active"].to(torch.float32) * p.amount
    dense = gaussian_concentration(points, state["pos"], var, weight)
    culled = culled_concentration(
        points, state["pos"], state["age"], state["active"], initial_size=p.initial_size,
        growth_rate=p.growth_rate, amount=p.amount, block=50,
    )  # fmt: skip
    assert (dense[:, :4] > 0).all()
    torch.testing.assert_close(culled, dense, rtol=1e-5, atol=1e-30)


def test_planar_grid_advance_equals_the_interleaved_one():
    model = _farrell_plume()
    state, g = _spun_up(model, b=3)
    b, n, _ = state["pos"].shape
    walk = torch.randn(b, n, 2, generator=g)
    fresh = torch.randn(b, 10, 2, generator=g)
    new_age = torch.arange(10, 0, -1, dtype=torch.float32) * 0.1
    bounds = (-5.0, 105.0, -5.0, 105.0)
    args = (
        state["pos"],
        state["age"],
        state["active"],
        state["flow"]["uv"],
        state["source"],
        walk,
        None,
        fresh,
        new_age,
    )
    consts = (1.0, 0.3, bounds, model.flow.origin, model.flow.spacing)
    ref = advance_on_grid(*args, *consts)
    planar = _advance_grid_planar(*args, *consts)
    for a, c in zip(ref, planar, strict=True):
        if a.dtype == torch.bool:
            assert torch.equal(a, c)
        else:
            torch.testing.assert_close(c, a, rtol=1e-5, atol=1e-4)


def test_live_only_noise_has_the_walks_statistics():
    # Still air: one step moves each live filament by sigma * sqrt(dt) * N(0, 1) per axis, with fast_noise too.
    flow = UniformFlow(speed=0.0)
    params = FilamentParams(release_rate=10.0, max_age=60.0, dispersion=0.4)
    model = FilamentPlume(flow, params, REGION, spin_up=0.0, fast_noise=True)
    b, n = 32, model.capacity
    g = torch.Generator().manual_seed(5)
    state = model.init(torch.full((b, 2), 50.0), generator=g)
    state["active"] = torch.rand(b, n, generator=g) < 0.6
    state["pos"] = torch.full((b, n, 2), 50.0)
    new = model.step(state, 0.5, generator=g)
    moved = state["active"] & new["active"]
    moved[:, :5] = False  # the step's releases overwrite slots 0-4
    d = (new["pos"][moved] - 50.0).double() / (0.4 * math.sqrt(0.5))
    assert d.shape[0] > 10_000
    assert abs(d.mean()) < 0.02 and abs(d.std() - 1.0) < 0.02
    assert abs(torch.corrcoef(d.T)[0, 1]) < 0.03


@pytest.mark.slow
def test_compiled_kernels_agree_with_eager():
    eager, compiled = _farrell_plume(), _farrell_plume(compile=True)
    compiled.compile_min_slots = 0
    state, _ = _spun_up(eager, b=8)
    a = eager.step(state, 1.0, generator=torch.Generator().manual_seed(1))
    c = compiled.step(state, 1.0, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a["active"], c["active"])
    torch.testing.assert_close(c["pos"], a["pos"], rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(c["flow"]["uv"], a["flow"]["uv"], rtol=1e-5, atol=1e-5)
    points = state["source"].unsqueeze(1) + torch.tensor([[4.0, 0.0], [8.0, 1.0]])
    torch.testing.assert_close(compiled.concentration(a, points), eager.concentration(a, points), rtol=1e-4, atol=1e-30)
