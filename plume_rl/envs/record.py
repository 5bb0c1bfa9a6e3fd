"""Record a simulated plume to a file that ``plume.model: recorded`` scenarios replay.

    plume-rl record --scenario paper --steps 300 --grid 101 101 --seed 0 --out plume.npz

One plume of the scenario is drawn (source, flow realisation) from ``seed`` and spun up; then the noise-free
concentration and flow are sampled on a regular ``nx × ny`` grid over the scenario's region, once after the spin-up
(frame 0) and after every one of ``steps`` env steps, so the file holds ``steps + 1`` frames ``dt`` apart. The file
format is described in :mod:`plume_rl.physics.recorded` and ``docs/recorded-plumes.md``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from plume_rl.envs.scenario import Scenario, build_plume_model, load_scenario
from plume_rl.physics import PlumeModel, Recording, draw_sources, save_recording
from plume_rl.progress import progress_bar

__all__ = ["grid_points", "record", "record_plume", "simulate"]

# Largest points x filaments block evaluated at once (keeps memory near 100 MB for any grid size).
_BLOCK = 1 << 22


def grid_points(
    scenario: Scenario, grid: tuple[int, int]
) -> tuple[torch.Tensor, tuple[float, float], tuple[float, float]]:
    """The nodes of a regular grid over the scenario's region.

    Args:
        scenario: The scenario.
        grid: Nodes ``(nx, ny)``, each at least 2.

    Returns:
        ``(points, origin, spacing)``: points of shape ``(ny * nx, 2)`` in row-major ``[j, i]`` order (node ``[j, i]``
        at ``origin + (i * dx, j * dy)``), the origin ``(x_min, y_min)`` and the spacing ``(dx, dy)`` (m).
    """
    nx, ny = (int(n) for n in grid)
    if nx < 2 or ny < 2:
        raise ValueError(f"grid needs at least 2 x 2 nodes, got {nx} x {ny}")
    r = scenario.rect
    xs = torch.linspace(r.x_min, r.x_max, nx, dtype=torch.float64)
    ys = torch.linspace(r.y_min, r.y_max, ny, dtype=torch.float64)
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    points = torch.stack([xx.reshape(-1), yy.reshape(-1)], dim=-1).to(torch.float32)
    return points, (r.x_min, r.y_min), (r.width / (nx - 1), r.height / (ny - 1))


def simulate(
    scenario: str | os.PathLike | Scenario = "paper",
    *,
    steps: int,
    seed: int = 0,
    spin_up: bool = True,
    **overrides: Any,
) -> Iterator[tuple[PlumeModel, TensorDict]]:
    """Runs one simulated plume of a scenario and yields it after the spin-up and after each step.

    Args:
        scenario: A built-in name, a YAML path or a :class:`Scenario` (with ``plume.model: filaments``).
        steps: Env steps to run after the spin-up.
        seed: Seed of the source position, the flow realisation and the filament noise.
        spin_up: Spin the plume up for the scenario's ``plume.spin_up`` seconds first; if false, frame 0 is the
            moment the source starts releasing (no filaments yet).
        **overrides: Scenario overrides, as for :func:`plume_rl.make_env`.

    Yields:
        ``(model, state)`` ``steps + 1`` times: frame ``k`` is the plume ``k * dt`` seconds after the spin-up. The
        state is a batch of one plume; query it with ``model.concentration(state, points)`` and
        ``model.velocity(state, points)``, points of shape ``(1, N, 2)``.
    """
    sc = load_scenario(scenario, **overrides)
    if sc.plume.model != "filaments":
        raise ValueError(f"scenario '{sc.name}' replays a recorded plume; only simulated plumes can be recorded")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    model = build_plume_model(sc)
    gen = torch.Generator().manual_seed(seed)
    source = draw_sources(1, sc.source.x, sc.source.y, generator=gen)
    state = model.reset(1, dt=sc.dt, generator=gen, device=torch.device("cpu"), source=source, spin_up=spin_up)
    yield model, state
    for _ in range(steps):
        state = model.step(state, sc.dt, generator=gen)
        yield model, state


def record(
    scenario: str | os.PathLike | Scenario = "paper",
    *,
    steps: int,
    grid: tuple[int, int] = (101, 101),
    seed: int = 0,
    **overrides: Any,
) -> Recording:
    """Simulates one plume and samples it on a grid at every step (see the module docstring).

    Args:
        scenario: A built-in name, a YAML path or a :class:`Scenario` (with ``plume.model: filaments``).
        steps: Env steps recorded after the spin-up; the recording has ``steps + 1`` frames.
        grid: Nodes ``(nx, ny)`` over the scenario's region.
        seed: Seed of the plume realisation.
        **overrides: Scenario overrides, as for :func:`plume_rl.make_env`.

    Returns:
        The recording (float32 fields, the scenario's ``dt``, the plume's source).
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    sc = load_scenario(scenario, **overrides)
    points, origin, spacing = grid_points(sc, grid)
    nx, ny = (int(n) for n in grid)
    c = np.empty((steps + 1, ny, nx), dtype=np.float32)
    u = np.empty_like(c)
    v = np.empty_like(c)
    source = (0.0, 0.0)
    with torch.no_grad(), progress_bar(steps + 1, unit="frame", desc="recording") as bar:
        for k, (model, state) in enumerate(simulate(sc, steps=steps, seed=seed)):
            bar.update()
            if k == 0:
                src = model.source(state)[0]
                source = (float(src[0]), float(src[1]))
            live = _live_filaments(state)
            n_filaments = int(live["pos"].shape[1]) if "pos" in live.keys() else 1
            block = max(1, _BLOCK // max(n_filaments, 1))
            cs, uvs = [], []
            for s in range(0, points.shape[0], block):
                pts = points[s : s + block].unsqueeze(0)
                cs.append(model.concentration(live, pts)[0])
                uvs.append(model.velocity(live, pts)[0])
            c[k] = torch.cat(cs).reshape(ny, nx).numpy()
            uv = torch.cat(uvs).reshape(ny, nx, 2).numpy()
            u[k], v[k] = uv[..., 0], uv[..., 1]
    return Recording(c=c, u=u, v=v, origin=origin, spacing=spacing, dt=sc.dt, source=source)


def _live_filaments(state: TensorDict) -> TensorDict:
    """The state without its switched-off filament slots (they add exact zeros), to sample it faster.

    Applies to states with a per-filament ``active`` mask ``(1, N)`` (the filament plume); every top-level tensor whose
    leading dims are ``(1, N)`` is indexed alike. Other states are returned as they are.
    """
    active = state.get("active", None)
    if not isinstance(active, torch.Tensor) or active.ndim != 2 or active.shape[0] != 1:
        return state
    n = active.shape[1]
    idx = active[0].nonzero().squeeze(-1)
    out = state.clone(recurse=False)
    for key, value in state.items():
        if isinstance(value, torch.Tensor) and value.ndim >= 2 and tuple(value.shape[:2]) == (1, n):
            out[key] = value[:, idx]
    return out


def record_plume(
    scenario: str | os.PathLike | Scenario = "paper",
    *,
    steps: int,
    grid: tuple[int, int] = (101, 101),
    seed: int = 0,
    path: str | os.PathLike,
    **overrides: Any,
) -> Path:
    """Records one simulated plume of a scenario to an ``.npz`` file (see :func:`record`).

    Args:
        scenario: A built-in name, a YAML path or a :class:`Scenario` (with ``plume.model: filaments``).
        steps: Env steps recorded after the spin-up; the file has ``steps + 1`` frames.
        grid: Nodes ``(nx, ny)`` over the scenario's region.
        seed: Seed of the plume realisation.
        path: Destination ``.npz``; it must not exist (checked before simulating, and again when writing).
        **overrides: Scenario overrides, as for :func:`plume_rl.make_env`.

    Returns:
        The path written.

    Raises:
        FileExistsError: If ``path`` exists.
        ValueError: If the path does not end in ``.npz``, the scenario is a recorded one, or an argument is invalid.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"recorded plume files end in .npz, got {path}")
    if path.exists():
        raise FileExistsError(f"{path} exists; refusing to overwrite it")
    rec = record(scenario, steps=steps, grid=grid, seed=seed, **overrides)
    return save_recording(path, rec)
