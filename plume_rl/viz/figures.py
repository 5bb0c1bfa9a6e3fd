"""The paper's figures as PNG files (matplotlib, no display needed).

============================  ===========================================================================
function                      figure of Hu, Song & Chen (2019)
============================  ===========================================================================
:func:`plume_shapes`          Fig. 6: the plume of one source at an early and a late moment
:func:`trajectory_figure`     Fig. 7 (the DP expert's paths) and Fig. 9 (learned policies after training)
:func:`learning_curves`       Figs. 8, 10 and 11: the moving return and success rate of training runs
:func:`paper_figures`         all of them from a ``plume-rl reproduce`` report's runs
============================  ===========================================================================

Every figure is written atomically (a partial file never appears under the final name) and the functions return
its path. Positions are in metres with +y up, as in the scenario.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

__all__ = [
    "PathRecorder",
    "learning_curves",
    "new_figure",
    "paper_figures",
    "plot_learning_curve",
    "plume_shapes",
    "save_png",
    "trajectory_figure",
]


_PATH_COLORS = ("tab:purple", "tab:green", "tab:orange", "tab:brown", "tab:pink", "tab:olive")


def new_figure(nrows: int, ncols: int, size: tuple[float, float]) -> tuple[Any, np.ndarray]:
    """A matplotlib figure of ``nrows × ncols`` axes (``size`` in inches), drawn off-screen; axes as a 2-D array."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).reshape(nrows, ncols)
    return fig, axes


def save_png(fig: Any, out: str | os.PathLike) -> Path:
    """Writes ``fig`` to ``out`` as a PNG, atomically (replacing an older figure); returns ``out``."""
    from plume_rl.files import atomic_write

    return atomic_write(Path(out), lambda f: fig.savefig(f, format="png", dpi=110))


def _field(model: Any, state: TensorDictBase, scenario: Any, n: int = 121) -> tuple[np.ndarray, list[float]]:
    """Noise-free concentration of plume 0 on an ``n × n`` grid over the region, and its imshow extent."""
    from plume_rl.envs.record import grid_points

    pts = grid_points(scenario, (n, n))[0].unsqueeze(0)
    with torch.no_grad():
        c = torch.cat([model.concentration(state[:1], pts[:, i : i + 4096])[0] for i in range(0, n * n, 4096)])
    r = scenario.rect
    return c.reshape(n, n).numpy(), [r.x_min, r.x_max, r.y_min, r.y_max]


def _draw_plume(ax: Any, model: Any, state: TensorDictBase, scenario: Any, threshold: float | None = None) -> None:
    c, extent = _field(model, state, scenario)
    rect = scenario.rect
    floor = max(float(c.max()) * 1e-4, 1e-12)
    ax.imshow(np.log10(np.maximum(c, floor)), origin="lower", extent=extent, cmap="Greys", alpha=0.55)
    if threshold is not None and float(c.max()) > threshold:
        ax.contour(c, levels=[threshold], origin="lower", extent=extent, colors="tab:green", linewidths=0.8)
    keys = state.keys()
    if "pos" in keys and "active" in keys:
        live = state.get("active")[0].bool()
        pos = state.get("pos")[0][live].numpy()
        age = state.get("age")[0][live].numpy()
        ax.scatter(pos[:, 0], pos[:, 1], s=1.5, c=age, cmap="viridis_r", alpha=0.6, linewidths=0)
    ax.set_xlim(rect.x_min, rect.x_max)
    ax.set_ylim(rect.y_min, rect.y_max)
    ax.set_aspect("equal")


def plume_shapes(
    scenario: str | os.PathLike = "paper",
    *,
    out: str | os.PathLike,
    moments: tuple[float, float] = (40.0, 400.0),
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
) -> Path:
    """Fig. 6: one source's plume ``moments`` seconds after it starts releasing (filaments coloured by age).

    Args:
        scenario: A scenario with a simulated plume (``plume.model: filaments``).
        out: The PNG to write.
        moments: The early and the late moment (s after the release starts; no spin-up).
        seed: Seed of the source, the flow realisation and the filaments.
        overrides: Scenario values to replace.

    Raises:
        ValueError: If the scenario replays a recorded plume, or the moments are not increasing and positive.
    """
    from plume_rl.envs.record import simulate
    from plume_rl.envs.scenario import load_scenario

    sc = load_scenario(scenario, **(overrides or {}))
    if sc.plume.model != "filaments":
        raise ValueError(f"scenario '{sc.name}' replays a recorded plume; Fig. 6 needs a simulated one")
    if not 0 < moments[0] < moments[1]:
        raise ValueError(f"moments must be increasing and > 0, got {moments}")
    frames = [max(1, round(m / sc.dt)) for m in moments]
    fig, axes = new_figure(1, 2, (10, 4.6))
    panels = iter(zip(axes[0], frames, "ab", strict=True))
    ax, frame, tag = next(panels)
    with torch.no_grad():
        for k, (model, state) in enumerate(simulate(sc, steps=frames[1], seed=seed, spin_up=False)):
            if k == 0:
                source = model.source(state)[0].tolist()
            if k == frame:
                _draw_plume(ax, model, state, sc, sc.sensor.threshold)
                ax.plot(*source, marker="*", color="crimson", ms=12, ls="none")
                ax.set_title(f"({tag}) t = {k * sc.dt:.0f} s after the release starts")
                ax.set_xlabel("x (m)")
                ax, frame, tag = next(panels, (None, -1, ""))
    axes[0, 0].set_ylabel("y (m)")
    fig.suptitle(f"Plume shapes at an early and a late moment ('{sc.name}', seed {seed})")
    return save_png(fig, out)


@dataclass
class PathRecorder:
    """An evaluation observer that keeps each row's path and the plume it ended in (for trajectory plots).

    Attributes:
        paths: Per row of wave 0, the positions ``(steps + 1, 2)`` (m), filled in by :meth:`~Evaluation.run`.
        plumes: Per row, a copy of its plume's state on the step its episode ended.
        sources: The true sources ``(B, 2)`` (m).
    """

    paths: list[list[np.ndarray]] = field(default_factory=list)
    plumes: dict[int, TensorDictBase] = field(default_factory=dict)
    sources: np.ndarray | None = None

    def on_reset(self, wave: int, env: Any, policy: Any, td: TensorDictBase) -> None:  # noqa: D102
        if wave != 0:
            return
        self.base = getattr(env, "base_env", env)
        pos = td.get("position").cpu().numpy()
        self.paths = [[p] for p in pos]
        self.sources = td.get(("truth", "source")).cpu().numpy()

    def on_step(self, wave: int, step: int, td: TensorDictBase, active: torch.Tensor) -> None:  # noqa: D102
        if wave != 0:
            return
        nxt = td.get("next")
        pos = nxt.get("position").cpu().numpy()
        done = nxt.get("done").reshape(-1).cpu()
        k = self.base.vehicles_per_plume
        for row in active.nonzero().flatten().tolist():
            self.paths[row].append(pos[row])
            if bool(done[row]):
                self.plumes[row] = self.base.plume_state[row // k : row // k + 1].clone()


def _record_paths(
    policy: Any, scenario: str | os.PathLike, *, episodes: int, seed: int, overrides: dict[str, Any]
) -> tuple[PathRecorder, Any, Any]:
    from plume_rl.evaluation import prepare_evaluation

    prepared = prepare_evaluation(
        policy, scenario, episodes=episodes, seed=seed, num_envs=episodes, overrides=overrides
    )
    recorder = PathRecorder()
    report = prepared.run(observer=recorder)
    return recorder, report, prepared.env


def trajectory_figure(
    policies: Mapping[str, Any],
    scenario: str | os.PathLike = "paper",
    *,
    out: str | os.PathLike,
    plumes: int = 2,
    per_plume: int = 2,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    title: str = "Plume-tracing paths",
) -> Path:
    """Figs. 7 and 9: each policy's paths, ``per_plume`` vehicles in each of ``plumes`` plume realisations.

    A panel per (policy, plume), the plume as it was when the panel's last episode ended; blue hollow circles mark
    the starts, red hollow circles the ends, the star the true source. The episodes are the evaluation protocol's
    (``vehicles_per_plume = per_plume``), so every policy meets the same plumes.

    Args:
        policies: Labels → policies (names, files or run folders, as for :func:`~plume_rl.evaluation.evaluate`).
        scenario: The scenario.
        out: The PNG to write.
        plumes: Plume realisations (columns).
        per_plume: Vehicles per plume.
        seed: The evaluation seed.
        overrides: Scenario values to replace.
        title: The figure's title.
    """
    if not policies:
        raise ValueError("give at least one policy")
    if plumes < 1 or per_plume < 1:
        raise ValueError(f"plumes and per_plume must be >= 1, got {plumes}, {per_plume}")
    over = {**(overrides or {}), "vehicles_per_plume": per_plume}
    fig, axes = new_figure(len(policies), plumes, (4.6 * plumes, 4.4 * len(policies)))
    for i, (label, policy) in enumerate(policies.items()):
        rec, report, env = _record_paths(policy, scenario, episodes=plumes * per_plume, seed=seed, overrides=over)
        base = getattr(env, "base_env", env)
        for j in range(plumes):
            ax = axes[i, j]
            rows = list(range(j * per_plume, (j + 1) * per_plume))
            last = max(rows, key=lambda r: len(rec.paths[r]))
            _draw_plume(ax, base.model, rec.plumes[last], base.scenario)
            for n, r in enumerate(rows):
                path = np.asarray(rec.paths[r])
                ax.plot(path[:, 0], path[:, 1], lw=1.4, color=_PATH_COLORS[n % len(_PATH_COLORS)])
                ax.plot(*path[0], marker="o", mfc="none", mec="tab:blue", ms=9, mew=1.8)
                ax.plot(*path[-1], marker="o", mfc="none", mec="tab:red", ms=9, mew=1.8)
            src = rec.sources[rows[0]]
            ax.plot(src[0], src[1], marker="*", color="crimson", ms=12, ls="none")
            found = sum(report.records[r].outcome == "found" for r in rows)
            ax.set_title(
                f"{label}, plume {j + 1}: {found}/{per_plume} found\nsource at ({src[0]:.1f}, {src[1]:.1f}) m",
                fontsize=10,
            )
            ax.set_xlabel("x (m)")
        axes[i, 0].set_ylabel("y (m)")
    fig.suptitle(title)
    return save_png(fig, out)


def learning_curves(
    logs: Mapping[str, str | os.PathLike],
    *,
    out: str | os.PathLike,
    window: int = 50,
    title: str = "Learning curves",
) -> Path:
    """Figs. 8, 10, 11: the return and success rate of training runs against the episode number.

    Args:
        logs: Labels → training logs (``episodes.csv`` of a run, or the run folder).
        out: The PNG to write.
        window: Moving-average window (episodes).
        title: The figure's title.

    Raises:
        ValueError: On an empty ``logs`` or ``window < 1``.
        FileNotFoundError: If a log does not exist.
    """
    from plume_rl.evaluation import read_training_log
    from plume_rl.evaluation.metrics import moving_average

    if not logs:
        raise ValueError("give at least one training log")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    fig, axes = new_figure(2, 1, (7.5, 5.5))
    ax1, ax2 = axes[0, 0], axes[1, 0]
    for i, (label, path) in enumerate(logs.items()):
        p = Path(path)
        log = read_training_log(p / "episodes.csv" if p.is_dir() else p)
        ep = np.asarray(log.episode, dtype=float)
        if not len(ep):
            continue
        reward = np.asarray(log.reward, dtype=float)
        ax1.plot(ep, 100 * moving_average(np.asarray(log.success, dtype=float), window), color=f"C{i}", label=label)
        if len(logs) == 1:
            ax2.plot(ep, reward, color=f"C{i}", alpha=0.25, lw=0.8, label="episode")
        ax2.plot(
            ep, moving_average(reward, window), color=f"C{i}", label=label if len(logs) > 1 else f"mean of {window}"
        )
    ax1.set_ylabel(f"success rate (%, last {window})")
    ax1.set_ylim(-2, 102)
    ax1.grid(alpha=0.3)
    ax1.legend(loc="lower right")
    ax2.set_ylabel(f"return (mean of {window})" if len(logs) > 1 else "return")
    ax2.set_xlabel("episode")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="lower right")
    ax1.set_title(title)
    return save_png(fig, out)


def plot_learning_curve(episodes_csv: str | os.PathLike, out_png: str | os.PathLike, *, window: int = 50) -> Path:
    """Plots a training run's moving success rate and return against the episode number, as a PNG (atomically).

    One run's :func:`learning_curves`, titled with the run folder's name.

    Args:
        episodes_csv: A training log (:func:`plume_rl.runs.logs.read_training_log`).
        out_png: The image to write (replaced if it exists).
        window: Moving-average window (episodes).

    Returns:
        ``out_png``.
    """
    name = Path(episodes_csv).parent.name or "training run"
    return learning_curves({name: episodes_csv}, out=out_png, window=window, title=name)


def paper_figures(
    runs: Mapping[str, str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    scenario: str | os.PathLike = "paper",
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
) -> list[Path]:
    """Figs. 6–11 into ``out_dir`` from training runs, by recipe name (any missing recipe's figures are skipped).

    ``runs`` maps ``ddpg``, ``lstm_ddpg``, ``lstm_ddpg_supervised`` and ``ppo`` to run folders (``plume-rl
    reproduce`` passes its first seed's). Files: ``fig6_plume_shapes.png``, ``fig7_dp_trajectories.png``,
    ``fig8_learning_ddpg_lstm_ddpg.png``, ``fig9_trajectories_after_training.png``,
    ``fig10_learning_supervised.png``, ``fig11_learning_lstm_ddpg_ppo.png``.

    Returns:
        The figures written.
    """
    from plume_rl.envs.scenario import load_scenario

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    over = dict(overrides or {})
    labels = {
        "ddpg": "DDPG",
        "lstm_ddpg": "LSTM-DPG",
        "lstm_ddpg_supervised": "supervised LSTM-DPG",
        "ppo": "PPO",
    }
    have = {k: Path(v) for k, v in runs.items() if (Path(v) / "episodes.csv").is_file()}
    written = []
    if load_scenario(scenario, **over).plume.model == "filaments":
        written.append(plume_shapes(scenario, out=out / "fig6_plume_shapes.png", seed=seed, overrides=over))
    written.append(
        trajectory_figure(
            {"DP": "dp"},
            scenario,
            out=out / "fig7_dp_trajectories.png",
            seed=seed,
            overrides=over,
            title="Fig. 7: the DP expert's paths (blue: start, red: end)",
        )
    )
    for name, keys, title in (
        ("fig8_learning_ddpg_lstm_ddpg.png", ("ddpg", "lstm_ddpg"), "Fig. 8: DDPG and LSTM-based DPG"),
        ("fig10_learning_supervised.png", ("lstm_ddpg", "lstm_ddpg_supervised"), "Fig. 10: (un)supervised LSTM-DPG"),
        ("fig11_learning_lstm_ddpg_ppo.png", ("lstm_ddpg", "ppo"), "Fig. 11: LSTM-based DPG and PPO"),
    ):
        logs = {labels[k]: have[k] for k in keys if k in have}
        if logs:
            written.append(learning_curves(logs, out=out / name, title=title))
    learned = {labels[k]: have[k] for k in ("ddpg", "lstm_ddpg", "lstm_ddpg_supervised") if k in have}
    if learned:
        written.append(
            trajectory_figure(
                learned,
                scenario,
                out=out / "fig9_trajectories_after_training.png",
                seed=seed,
                overrides=over,
                title="Fig. 9: paths of the trained policies (blue: start, red: end)",
            )
        )
    return written
