"""Episodes as rerun recordings: the plume, the flow, the vehicle and what the expert believed, step by step.

:class:`RerunEpisodeLogger` is an observer of :meth:`plume_rl.evaluation.Evaluation.run`: it logs the first
``episodes`` episodes of the evaluation's first wave to a :class:`rerun.RecordingStream` (a file, a viewer or memory).
:func:`record_episodes` runs a policy and saves an ``.rrd`` file; ``plume-rl record POLICY --out FILE.rrd`` calls it.
Nothing here runs unless asked for: an evaluation without an observer pays one ``is None`` test per step.

**Entities** (episode ``e``, ``P = /episode_{e:03d}``; ``step`` and ``sim_time`` timelines):

===============================  ==============  =============================================================
entity                           archetype       what
===============================  ==============  =============================================================
``P/world/map``                  Transform3D     a y-flip, so that +y points up (rerun's 2-D views are y-down)
``P/world/map/region``           LineStrips2D    the search region (static)
``P/world/map/source``           Points2D        the true source and ``P/world/map/success_radius`` its circle
``P/world/map/filaments``        Points2D        the plume's filaments, coloured by age (young: yellow)
``P/world/map/flow``             Arrows2D        the flow on a grid, every ``flow_every`` steps
``P/world/map/path``             LineStrips2D    the vehicle's path so far
``P/world/map/vehicle``          Points2D        the vehicle; ``P/world/map/heading`` its heading (Arrows2D)
``P/world/map/detections``       Points2D        where the vehicle detected the plume
``P/world/map/expert/pi``        Image           the DP expert's source probability ``π`` (if the policy has one)
``P/world/map/expert/alpha``     Image           the DP expert's plume likelihood ``α``
``P/metrics/<name>``             Scalars         ``reward``, ``concentration``, ``detection``, ``time_since_detection``
===============================  ==============  =============================================================

Positions are in metres, in the scenario's frame; the default blueprint shows each episode in a tab, the map beside
its time series.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import torch
from tensordict import TensorDictBase

from plume_rl.config import check
from plume_rl.envs.plume_tracing import OUTCOMES

__all__ = [
    "METRICS",
    "RecordSummary",
    "RerunEpisodeLogger",
    "check_rrd_path",
    "episode_path",
    "record_episodes",
    "rrd_file",
]

#: The scalar series logged per episode under ``P/metrics``.
METRICS: tuple[str, ...] = ("reward", "concentration", "detection", "time_since_detection")

_AGE_COLORS = np.array([[253, 231, 37], [94, 201, 98], [33, 145, 140], [59, 82, 139], [68, 1, 84]], dtype=np.float32)


def episode_path(episode: int) -> str:
    """The entity path of episode ``episode``'s subtree, e.g. ``/episode_003``."""
    return f"/episode_{episode:03d}"


def _episode_ids(ids: Sequence[int]) -> tuple[int, ...]:
    """``ids`` checked (integers >= 0, at least one, none twice) and sorted."""
    ids = tuple(ids)
    bad = [i for i in ids if isinstance(i, bool) or not isinstance(i, int) or i < 0]
    if not ids or bad:
        raise ValueError(f"episode_ids must be one or more episode indices (integers >= 0), got {list(ids)}")
    twice = sorted({i for i in ids if ids.count(i) > 1})
    if twice:
        raise ValueError(f"episode_ids names episodes {twice} more than once")
    return tuple(sorted(ids))


def _age_colors(age: np.ndarray, max_age: float) -> np.ndarray:
    """RGB colours ``(N, 3)`` uint8 from yellow (new) to purple (``max_age``), piecewise linear (viridis reversed)."""
    x = np.clip(age / max(max_age, 1e-9), 0.0, 1.0) * (len(_AGE_COLORS) - 1)
    i = np.minimum(x.astype(np.int64), len(_AGE_COLORS) - 2)
    f = (x - i)[:, None]
    return ((1 - f) * _AGE_COLORS[i] + f * _AGE_COLORS[i + 1]).astype(np.uint8)


def _map_image(values: np.ndarray) -> np.ndarray:
    """A probability map ``(ny, nx)`` as an RGBA image scaled to its maximum (transparent where it is ~0)."""
    top = float(values.max())
    x = values / top if top > 0 else np.zeros_like(values)
    rgba = np.empty((*values.shape, 4), dtype=np.uint8)
    rgba[..., 0] = 255
    rgba[..., 1] = (140 * (1 - x)).astype(np.uint8)
    rgba[..., 2] = 0
    rgba[..., 3] = (200 * np.sqrt(x)).astype(np.uint8)
    return rgba


def _circle(center: Sequence[float], radius: float, n: int = 48) -> np.ndarray:
    t = np.linspace(0.0, 2 * math.pi, n + 1)
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)], axis=-1)


class RerunEpisodeLogger:
    """Logs episodes of an evaluation wave to rerun (an observer of :meth:`~plume_rl.evaluation.Evaluation.run`).

    Args:
        recording: Where to log (e.g. ``rr.RecordingStream("plume-rl")`` with ``save`` or ``memory_recording``).
        episodes: Log the first ``episodes`` rows of wave 0 (the evaluation's episodes ``0 … episodes - 1``).
        episode_ids: Log these episodes of the evaluation instead, in whichever wave they fall (episode ``i`` is row
            ``i mod B`` of wave ``i // B``, ``B`` the vehicles per wave), each under its own index: for instance
            the episodes a paired comparison names (:func:`~plume_rl.evaluation.discordant_episodes`).
        flow_grid: ``(nx, ny)`` arrows of the flow field.
        flow_every: Log the flow field every this many steps (it changes slowly).
        max_filaments: At most this many filaments per step (evenly spaced over the live ones).

    Raises:
        ValueError: On a non-positive ``episodes``, ``flow_every`` or ``max_filaments``, a bad ``flow_grid``, or
            ``episode_ids`` empty, repeated or negative.
    """

    def __init__(
        self,
        recording: rr.RecordingStream,
        *,
        episodes: int = 4,
        episode_ids: Sequence[int] | None = None,
        flow_grid: tuple[int, int] = (12, 12),
        flow_every: int = 5,
        max_filaments: int = 3000,
    ) -> None:
        for name, value in (("episodes", episodes), ("flow_every", flow_every), ("max_filaments", max_filaments)):
            check(name, value, ge=1, integer=True)
        if len(flow_grid) != 2 or min(flow_grid) < 1:
            raise ValueError(f"flow_grid must be two integers >= 1, got {flow_grid!r}")
        self.rec = recording
        self.episodes = episodes
        self.episode_ids = None if episode_ids is None else _episode_ids(episode_ids)
        self.logged: list[int] = []  # the episodes logged so far, in order
        self._episode: dict[int, int] = {}  # row of the current wave -> its episode
        self.flow_grid = (int(flow_grid[0]), int(flow_grid[1]))
        self.flow_every = flow_every
        self.max_filaments = max_filaments
        self.rows: list[int] = []
        self._paths: dict[int, list[np.ndarray]] = {}
        self._detections: dict[int, list[np.ndarray]] = {}
        self._since: dict[int, float] = {}

    # ------------------------------------------------------------------ observer hooks
    def on_reset(self, wave: int, env: Any, policy: Any, td: TensorDictBase) -> None:
        """Logs the static layers and step 0 of this wave's rows to log (if it has any)."""
        b = env.batch_size[0]
        if self.episode_ids is None:
            self._episode = {row: row for row in range(min(self.episodes, b))} if wave == 0 else {}
        else:
            self._episode = {i - wave * b: i for i in self.episode_ids if wave * b <= i < (wave + 1) * b}
        self.rows = list(self._episode)
        if not self.rows:
            return
        self.logged += [self._episode[row] for row in self.rows]
        self.policy = policy
        self.base = getattr(env, "base_env", env)
        sc = self.base.scenario
        self.dt, self.max_age = sc.dt, float(getattr(getattr(self.base.model, "params", None), "max_age", 150.0))
        r = sc.rect
        xs = np.linspace(r.x_min, r.x_max, self.flow_grid[0] + 2)[1:-1]
        ys = np.linspace(r.y_min, r.y_max, self.flow_grid[1] + 2)[1:-1]
        gx, gy = np.meshgrid(xs, ys)
        self._grid = np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32)
        self._arrow_scale = (
            0.6 * min(r.width / self.flow_grid[0], r.height / self.flow_grid[1]) / max(sc.flow.speed, 1e-6)
        )
        source = td.get(("truth", "source")).cpu().numpy()
        region = np.array([[r.x_min, r.y_min], [r.x_max, r.y_min], [r.x_max, r.y_max], [r.x_min, r.y_max]])
        region = np.vstack([region, region[:1]])
        rec = self.rec
        for row in self.rows:
            p = episode_path(self._episode[row])
            rec.log(f"{p}/world/map", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
            rec.log(
                f"{p}/world/map/region", rr.LineStrips2D([region], colors=[[128, 128, 128]], radii=0.2), static=True
            )
            rec.log(
                f"{p}/world/map/source",
                rr.Points2D([source[row]], colors=[[220, 20, 60]], radii=1.0, labels=["source"]),
                static=True,
            )
            rec.log(
                f"{p}/world/map/success_radius",
                rr.LineStrips2D([_circle(source[row], sc.success_radius)], colors=[[220, 20, 60]], radii=0.15),
                static=True,
            )
            for name in METRICS:
                rec.log(f"{p}/metrics/{name}", rr.SeriesLines(names=name), static=True)
            grid = getattr(policy, "grid", None)
            if grid is not None:
                for name in ("pi", "alpha"):
                    # pixel (i, j) covers block (i, j): origin at the region's corner, one block per pixel, rows
                    # along +y (the map's flip shows row 0 at the bottom)
                    g = grid.region
                    rec.log(
                        f"{p}/world/map/expert/{name}",
                        rr.Transform3D(translation=[g.x_min, g.y_min, 0.0], scale=[grid.dx, grid.dy, 1.0]),
                        static=True,
                    )
            self._paths[row] = []
            self._detections[row] = []
            self._since[row] = 0.0
        self._log_step(0, td, td, np.ones(len(self.rows), dtype=bool), reward=None)

    def on_step(self, wave: int, step: int, td: TensorDictBase, active: torch.Tensor) -> None:
        """Logs step ``step`` (the state after it) of the rows to log that were running during it."""
        if not self.rows:
            return
        act = active.cpu().numpy()[self.rows]
        if not act.any():
            return
        nxt = td.get("next")
        self._log_step(step, nxt, td, act, reward=nxt.get("reward").reshape(-1).cpu().numpy())

    # ------------------------------------------------------------------ logging
    def _log_step(
        self, step: int, obs: TensorDictBase, before: TensorDictBase, act: np.ndarray, reward: np.ndarray | None
    ) -> None:
        rec = self.rec
        rec.set_time("step", sequence=step)
        rec.set_time("sim_time", duration=step * self.dt)
        pos = obs.get("position").cpu().numpy()
        heading = obs.get("heading").reshape(-1).cpu().numpy()
        conc = obs.get("concentration").reshape(-1).cpu().numpy()
        det = obs.get("detection").reshape(-1).cpu().numpy() > 0.5
        state = self.base.plume_state
        k = self.base.vehicles_per_plume
        flow = None
        if step % self.flow_every == 0:
            pts = torch.as_tensor(self._grid).expand(self.base.num_plumes, -1, -1)
            flow = self.base.flow_at(pts).cpu().numpy()
        maps = self._expert_maps()
        for j, row in enumerate(self.rows):
            if not act[j]:
                continue
            e = self._episode[row]
            p = f"{episode_path(e)}/world/map"
            self._paths[row].append(pos[row])
            rec.log(f"{p}/path", rr.LineStrips2D([np.asarray(self._paths[row])], colors=[[30, 30, 30]], radii=0.25))
            rec.log(f"{p}/vehicle", rr.Points2D([pos[row]], colors=[[0, 90, 200]], radii=0.9))
            d = [math.cos(heading[row]) * 3.0, math.sin(heading[row]) * 3.0]
            rec.log(f"{p}/heading", rr.Arrows2D(origins=[pos[row]], vectors=[d], colors=[[0, 90, 200]], radii=0.2))
            if det[row]:
                self._detections[row].append(pos[row])
                rec.log(
                    f"{p}/detections", rr.Points2D(np.asarray(self._detections[row]), colors=[[255, 140, 0]], radii=0.5)
                )
            if state is not None and "pos" in state.keys() and "age" in state.keys():
                self._log_filaments(p, state, row // k)
            if flow is not None:
                rec.log(
                    f"{p}/flow",
                    rr.Arrows2D(
                        origins=self._grid,
                        vectors=flow[row // k] * self._arrow_scale,
                        colors=[[90, 160, 220]],
                        radii=0.12,
                    ),
                )
            if maps is not None:
                self._log_maps(p, maps, row)
            self._since[row] = 0.0 if det[row] else self._since[row] + (self.dt if step > 0 else 0.0)
            m = f"{episode_path(e)}/metrics"
            if reward is not None:
                rec.log(f"{m}/reward", rr.Scalars(float(reward[row])))
            rec.log(f"{m}/concentration", rr.Scalars(float(conc[row])))
            rec.log(f"{m}/detection", rr.Scalars(float(det[row])))
            rec.log(f"{m}/time_since_detection", rr.Scalars(self._since[row]))
            if reward is not None and bool(before.get(("next", "done")).reshape(-1)[row]):
                outcome = OUTCOMES[int(before.get(("next", "outcome")).reshape(-1)[row])]
                rec.log(f"{episode_path(e)}/outcome", rr.TextLog(f"{outcome} after {step} steps"))

    def _log_filaments(self, p: str, state: TensorDictBase, plume: int) -> None:
        live = state.get("active")[plume].nonzero().squeeze(-1)
        if live.numel() > self.max_filaments:
            live = live[torch.linspace(0, live.numel() - 1, self.max_filaments).long()]
        fpos = state.get("pos")[plume, live].cpu().numpy()
        age = state.get("age")[plume, live].cpu().numpy()
        self.rec.log(f"{p}/filaments", rr.Points2D(fpos, colors=_age_colors(age, self.max_age), radii=0.3))

    def _expert_maps(self) -> dict[str, np.ndarray] | None:
        grid = getattr(self.policy, "grid", None)
        if grid is None or not hasattr(self.policy, "pi") or not hasattr(self.policy, "alpha"):
            return None
        shape = (-1, grid.ny, grid.nx)
        return {
            "pi": self.policy.pi.reshape(shape).cpu().numpy(),
            "alpha": self.policy.alpha.reshape(shape).cpu().numpy(),
        }

    def _log_maps(self, p: str, maps: dict[str, np.ndarray], row: int) -> None:
        for name in ("pi", "alpha"):
            self.rec.log(f"{p}/expert/{name}", rr.Image(_map_image(maps[name][row]), color_model="RGBA"))

    # ------------------------------------------------------------------ blueprint
    def blueprint(self) -> rrb.Blueprint:
        """The default layout: one tab per episode, the map (without ``α``) beside the time series (and ``α``).

        The time series get a plot per scale: the reward (±100 at the end of an episode), the readings (concentration
        and detection, order one) and the time since the last detection (seconds). The ``α`` map is shown only for a
        policy that has one (the DP expert).
        """
        tabs = []
        policy = getattr(self, "policy", None)  # set by the first on_reset
        maps = hasattr(policy, "pi") and hasattr(policy, "alpha")
        default = self.episode_ids if self.episode_ids is not None else range(self.episodes)
        for row in self.logged or default:
            p, m = episode_path(row), f"{episode_path(row)}/metrics"
            side: list[Any] = [
                rrb.TimeSeriesView(origin=m, contents=[f"+ {m}/reward"], name="reward"),
                rrb.TimeSeriesView(origin=m, contents=[f"+ {m}/concentration", f"+ {m}/detection"], name="readings"),
                rrb.TimeSeriesView(origin=m, contents=[f"+ {m}/time_since_detection"], name="time since detection"),
            ]
            if maps:
                side.append(
                    rrb.Spatial2DView(
                        origin=f"{p}/world",
                        contents=[f"+ {p}/world/map", f"+ {p}/world/map/expert/alpha", f"+ {p}/world/map/region"],
                        name="expert α",
                    )
                )
            side.append(rrb.TextLogView(origin=p, name="outcome"))
            tabs.append(
                rrb.Horizontal(
                    rrb.Spatial2DView(
                        origin=f"{p}/world", contents=["+ $origin/**", f"- {p}/world/map/expert/alpha"], name="map"
                    ),
                    rrb.Vertical(*side, row_shares=[2, 2, 2, 3, 1] if maps else [2, 2, 2, 1]),
                    column_shares=[3, 2],
                    name=f"episode {row}",
                )
            )
        return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=True)


@dataclass(frozen=True)
class RecordSummary:
    """What :func:`record_episodes` wrote.

    Attributes:
        path: The ``.rrd`` file.
        policy: The policy's name.
        episodes: One ``(outcome, steps)`` per recorded episode.
        indices: The recorded episodes' indices in the evaluation, in the same order.
    """

    path: Path
    policy: str
    episodes: tuple[tuple[str, int], ...]
    indices: tuple[int, ...] = ()


def check_rrd_path(out: str | os.PathLike) -> Path:
    """``out`` as a new ``.rrd`` file's path, checked before any work starts.

    Raises:
        ValueError: If it does not end in ``.rrd``.
        FileExistsError: If it exists (recordings are never overwritten).
        FileNotFoundError: If its folder does not exist.
    """
    path = Path(out)
    if path.suffix != ".rrd":
        raise ValueError(f"a rerun recording must end in .rrd, got '{path}'")
    if path.exists():
        raise FileExistsError(f"'{path}' exists; choose another name (recordings are never overwritten)")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"the folder of '{path}' does not exist")
    return path


@contextmanager
def rrd_file(
    out: str | os.PathLike, *, recording_id: str | None = None, **logger_args: Any
) -> Iterator[RerunEpisodeLogger]:
    """A :class:`RerunEpisodeLogger` that writes ``out``; the file appears, complete, when the block ends.

    The recording goes to a hidden partial file next to ``out`` that is linked to ``out`` at the end (never over an
    existing file) and removed if the block raises.

    Args:
        out: The ``.rrd`` file (see :func:`check_rrd_path`).
        recording_id: The recording's id (default: random).
        **logger_args: :class:`RerunEpisodeLogger` options (``episodes``, ``flow_grid``, ...).
    """
    path = check_rrd_path(out)
    rec = rr.RecordingStream("plume-rl", recording_id=recording_id)
    logger = RerunEpisodeLogger(rec, **logger_args)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    rec.save(tmp)
    try:
        yield logger
        rec.send_blueprint(logger.blueprint())  # at the end: the layout depends on the policy (maps or none)
        rec.flush()
        rec.disconnect()
        os.link(tmp, path)  # fails rather than overwrite a file made meanwhile
    finally:
        tmp.unlink(missing_ok=True)


def record_episodes(
    policy: Any,
    scenario: str | os.PathLike = "paper",
    *,
    out: str | os.PathLike,
    episodes: int | None = None,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    flow_grid: tuple[int, int] = (12, 12),
    flow_every: int = 5,
    max_filaments: int = 3000,
    episode_ids: Sequence[int] | None = None,
    num_envs: int | None = None,
) -> RecordSummary:
    """Runs ``policy`` for ``episodes`` evaluation episodes and saves them as a rerun recording.

    The episodes are the evaluation protocol's (:func:`~plume_rl.evaluation.evaluate` with ``num_envs = episodes``):
    episode ``i`` here is episode ``i`` of ``plume-rl evaluate POLICY --seed S --num-envs N --episodes N``. With
    ``episode_ids`` and ``num_envs``, it records those episodes of ``plume-rl evaluate POLICY --seed S --num-envs
    NUM_ENVS`` instead (the waves up to the last of them run; only the named episodes are logged), such as the ones
    a paired comparison lists as found by only one of two policies.

    Args:
        policy: A policy name, a trained policy's file or run folder, or a :class:`~plume_rl.policies.PolicySpec`.
        scenario: A built-in scenario name or a YAML path.
        out: The ``.rrd`` file to write; it must not exist.
        episodes: Episodes to record (>= 1; default 4); not with ``episode_ids``.
        seed: The evaluation seed.
        overrides: Scenario values to replace.
        flow_grid: ``(nx, ny)`` arrows of the flow field.
        flow_every: Steps between flow-field frames.
        max_filaments: Filaments per frame, at most.
        episode_ids: The protocol's episodes to record (indices at ``num_envs`` vehicles per wave).
        num_envs: The vehicles per wave that ``episode_ids`` refer to; only with them (it is required then: the
            same index is another episode at another wave size).

    Returns:
        The file, the policy's name and the recorded episodes' indices and outcomes.

    Raises:
        ValueError: If ``out`` does not end in ``.rrd``, ``episode_ids`` are bad or come without ``num_envs`` (or
            ``num_envs`` without them), or on any bad evaluation input.
        FileExistsError: If ``out`` exists.
        FileNotFoundError: If ``out``'s folder, the scenario file or the policy path does not exist.
    """
    from plume_rl.evaluation import prepare_evaluation

    path = check_rrd_path(out)
    if episode_ids is None:
        if num_envs is not None:
            raise ValueError("num_envs goes with episode_ids (the wave size their indices refer to)")
        episodes = 4 if episodes is None else episodes
        check("episodes", episodes, ge=1, integer=True)
        ids, b, total = tuple(range(episodes)), episodes, episodes
    else:
        if episodes is not None:
            raise ValueError("give episodes or episode_ids, not both")
        if num_envs is None:
            raise ValueError(
                "episode_ids need num_envs: an episode's index depends on the vehicles per wave of the evaluation "
                "that named it (plume-rl evaluate's --num-envs)"
            )
        ids = _episode_ids(episode_ids)
        check("num_envs", num_envs, ge=1, integer=True)
        b, total = num_envs, (ids[-1] // num_envs + 1) * num_envs
    prepared = prepare_evaluation(policy, scenario, episodes=total, seed=seed, num_envs=b, overrides=overrides)
    options = {"flow_grid": flow_grid, "flow_every": flow_every, "max_filaments": max_filaments}
    if episode_ids is None:
        options["episodes"] = len(ids)
    else:
        options["episode_ids"] = ids
    with rrd_file(path, **options) as logger:
        report = prepared.run(observer=logger)
    return RecordSummary(
        path=path,
        policy=prepared.policy_name,
        episodes=tuple((report.records[i].outcome, report.records[i].steps) for i in ids),
        indices=ids,
    )
