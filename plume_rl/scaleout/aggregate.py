"""One report over many run folders: per configuration, every seed's success, mean ± std, the worst seed, and more.

A run folder (``plume-rl train``, a sweep's trial, a ``reproduce`` run) holds ``config.yaml``, ``eval/summary.json``
(the evaluation protocol's figures of its final policy), ``training.json`` (frames, wall time, frames/s) and
``episodes.csv`` (the training episodes). Runs whose configs are equal but for ``seed`` form one configuration; a
configuration is labelled by the config keys whose values differ between configurations (``optim.lr_actor=0.001``),
or by the recipe's name when there is only one.

:func:`aggregate_runs` reads the folders, :func:`write_report` writes ``report.md``, ``report.json`` and
``learning_curves.png`` (every seed's 100-episode moving training success, with the median and interquartile band of
the seeds).
"""

from __future__ import annotations

import json
import math
import os
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plume_rl.training.runner import TRAINING_FILE

__all__ = [
    "ConfigSummary",
    "RunResult",
    "aggregate_runs",
    "find_run_dirs",
    "read_run",
    "summarise",
    "write_report",
]

#: The format tag of ``report.json``: a report without it in a folder is the user's, and is never replaced.
REPORT_FORMAT = "plume-rl/report"
#: Moving window of the learning curves (episodes), as in :func:`plume_rl.evaluation.episodes_to_success`.
CURVE_WINDOW = 100


@dataclass(frozen=True)
class RunResult:
    """One run's final figures.

    Attributes:
        run_dir: The run folder.
        config: The label of its configuration.
        seed: Its training seed.
        success: Success rate on the test episodes (0-1).
        ci_low: Lower end of the 95 % Wilson interval of ``success``.
        ci_high: Upper end of that interval.
        episodes: Test episodes.
        mean_steps: Mean episode length (steps).
        frames: Frames trained (``None`` if the run has no ``training.json``).
        wall_s: Wall time of the training (s).
        frames_per_s: Frames per second of the training loop.
    """

    run_dir: Path
    config: str
    seed: int
    success: float
    ci_low: float
    ci_high: float
    episodes: int
    mean_steps: float
    frames: int | None = None
    wall_s: float | None = None
    frames_per_s: float | None = None


@dataclass(frozen=True)
class ConfigSummary:
    """The seeds of one configuration, together.

    Attributes:
        config: The configuration's label.
        seeds: Training seeds, in order.
        success: Success rate of each seed (0-1), in the order of ``seeds``.
        mean: Mean success rate.
        std: Sample standard deviation of the success rates (``None`` for one seed).
        worst: The lowest success rate.
        worst_seed: The seed that has it.
        mean_ci_low: Mean of the seeds' 95 % Wilson lower ends.
        mean_ci_high: Mean of their upper ends.
        mean_steps: Mean of the seeds' mean episode lengths (steps).
        frames: Mean frames trained (``None`` if no run says).
        wall_s: Mean training wall time (s).
        frames_per_s: Mean training-loop frames per second.
        run_dirs: The run folders, in the order of ``seeds``.
    """

    config: str
    seeds: list[int]
    success: list[float]
    mean: float
    std: float | None
    worst: float
    worst_seed: int
    mean_ci_low: float
    mean_ci_high: float
    mean_steps: float
    frames: float | None
    wall_s: float | None
    frames_per_s: float | None
    run_dirs: list[str]


def _is_run_dir(path: Path) -> bool:
    return (path / "config.yaml").is_file() and (path / "eval" / "summary.json").is_file()


def find_run_dirs(paths: Iterable[str | os.PathLike]) -> list[Path]:
    """The finished run folders in ``paths``: each path is a run folder, or a folder searched below for them.

    Raises:
        FileNotFoundError: If a path does not exist, or holds no finished run folder (one with ``config.yaml`` and
            ``eval/summary.json``).
    """
    found: list[Path] = []
    for item in paths:
        path = Path(item)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such file or folder")
        if _is_run_dir(path):
            runs = [path]
        else:
            runs = sorted(p.parent.parent for p in path.rglob("eval/summary.json") if _is_run_dir(p.parent.parent))
        if not runs:
            raise FileNotFoundError(f"{path}: no finished run folder (config.yaml and eval/summary.json) in it")
        found += [r for r in runs if r not in found]
    return found


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out or {prefix[:-1]: {}}
    return {prefix[:-1]: value}


def _labels(configs: Mapping[Path, Mapping[str, Any]]) -> dict[Path, str]:
    """A label per run: the recipe name, plus the keys whose values differ between configurations (seed aside)."""
    flat = {run: {k: v for k, v in _flatten(c).items() if k != "seed"} for run, c in configs.items()}
    keys = sorted({k for f in flat.values() for k in f})
    varying = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True) for f in flat.values()}) > 1]
    out = {}
    for run, f in flat.items():
        parts = [f"{k}={f.get(k)}" for k in varying if k != "name"]
        name = str(f.get("name", run.name))
        out[run] = ", ".join(parts) if parts and "name" not in varying else ", ".join([name, *parts])
    return out


def read_run(run_dir: str | os.PathLike, config: str | None = None) -> RunResult:
    """Reads one finished run folder.

    Args:
        run_dir: The run folder.
        config: Its configuration's label (default: the recipe name in its ``config.yaml``).

    Raises:
        FileNotFoundError: If ``eval/summary.json`` or ``config.yaml`` is missing.
        ValueError: If ``eval/summary.json`` lacks a figure, naming the file and the key.
    """
    from plume_rl.runs import load_config

    run = Path(run_dir)
    cfg = load_config(run)
    path = run / "eval" / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the run has no final evaluation")
    summary = json.loads(path.read_text(encoding="utf-8")).get("summary", {})
    missing = [
        k for k in ("success_rate", "success_ci_low", "success_ci_high", "episodes", "mean_steps") if k not in summary
    ]
    if missing:
        raise ValueError(f"{path}: no {', '.join(missing)} in its 'summary'")
    training_path = run / TRAINING_FILE
    training = json.loads(training_path.read_text(encoding="utf-8")) if training_path.is_file() else {}
    return RunResult(
        run_dir=run,
        config=config if config is not None else str(cfg.get("name", run.name)),
        seed=int(cfg.get("seed", 0)),
        success=float(summary["success_rate"]),
        ci_low=float(summary["success_ci_low"]),
        ci_high=float(summary["success_ci_high"]),
        episodes=int(summary["episodes"]),
        mean_steps=float(summary["mean_steps"]),
        frames=training.get("frames"),
        wall_s=training.get("wall_s"),
        frames_per_s=training.get("frames_per_s"),
    )


def aggregate_runs(paths: Iterable[str | os.PathLike], labels: Mapping[Path, str] | None = None) -> list[RunResult]:
    """Every finished run in ``paths`` (:func:`find_run_dirs`), labelled by configuration.

    Args:
        paths: Run folders, or folders holding them.
        labels: Run folder → configuration label, for runs whose label is known (a sweep's); the others are
            labelled from their configs.
    """
    from plume_rl.runs import load_config

    runs = find_run_dirs(paths)
    auto = _labels({r: load_config(r) for r in runs})
    given = {Path(k).resolve(): v for k, v in (labels or {}).items()}
    return [read_run(r, given.get(r.resolve(), auto[r])) for r in runs]


def _mean(values: Sequence[float | None]) -> float | None:
    real = [float(v) for v in values if v is not None]
    return statistics.fmean(real) if real else None


def summarise(results: Sequence[RunResult]) -> list[ConfigSummary]:
    """Groups ``results`` by configuration (in order of first appearance) and sorts each group's runs by seed."""
    groups: dict[str, list[RunResult]] = {}
    for r in results:
        groups.setdefault(r.config, []).append(r)
    out = []
    for config, runs in groups.items():
        runs = sorted(runs, key=lambda r: (r.seed, str(r.run_dir)))
        success = [r.success for r in runs]
        worst = min(range(len(runs)), key=lambda i: success[i])
        out.append(
            ConfigSummary(
                config=config,
                seeds=[r.seed for r in runs],
                success=success,
                mean=statistics.fmean(success),
                std=statistics.stdev(success) if len(runs) > 1 else None,
                worst=success[worst],
                worst_seed=runs[worst].seed,
                mean_ci_low=statistics.fmean(r.ci_low for r in runs),
                mean_ci_high=statistics.fmean(r.ci_high for r in runs),
                mean_steps=statistics.fmean(r.mean_steps for r in runs),
                frames=_mean([r.frames for r in runs]),
                wall_s=_mean([r.wall_s for r in runs]),
                frames_per_s=_mean([r.frames_per_s for r in runs]),
                run_dirs=[str(r.run_dir) for r in runs],
            )
        )
    return out


def _pct(x: float | None) -> str:
    return "/" if x is None else f"{100 * x:.2f} %"


def _num(x: float | None, spec: str) -> str:
    return "/" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def markdown(summaries: Sequence[ConfigSummary]) -> str:
    """The report as a Markdown table, one row per configuration."""
    lines = [
        "| configuration | seeds | success per seed | mean ± std | worst seed | mean 95 % Wilson interval | mean steps "
        "| frames | wall min | frames/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        per_seed = " / ".join(f"{100 * v:.1f}" for v in s.success) + " %"
        std = "" if s.std is None else f" ± {100 * s.std:.2f}"
        wall = None if s.wall_s is None else s.wall_s / 60
        lines.append(
            f"| {s.config} | {', '.join(map(str, s.seeds))} | {per_seed} | {100 * s.mean:.2f}{std} % "
            f"| {_pct(s.worst)} (seed {s.worst_seed}) | {_pct(s.mean_ci_low)} – {_pct(s.mean_ci_high)} "
            f"| {s.mean_steps:.1f} | {_num(s.frames, ',.0f')} | {_num(wall, '.1f')} | {_num(s.frames_per_s, ',.0f')} |"
        )
    return "\n".join(lines) + "\n"


def _curves_png(summaries: Sequence[ConfigSummary], out: Path) -> Path:
    """Every seed's moving training success, with the seeds' median and interquartile band, one panel per config."""
    from plume_rl.evaluation import read_training_log
    from plume_rl.evaluation.metrics import moving_average
    from plume_rl.viz.figures import new_figure, save_png

    fig, axes = new_figure(len(summaries), 1, (7.5, 2.6 * len(summaries) + 0.6))
    for ax, s in zip(axes[:, 0], summaries, strict=True):
        curves = []
        for seed, run in zip(s.seeds, s.run_dirs, strict=True):
            log_path = Path(run) / "episodes.csv"
            if not log_path.is_file():
                continue
            success = np.asarray(read_training_log(log_path).success, dtype=float)
            if not len(success):
                continue
            curve = 100 * moving_average(success, CURVE_WINDOW)
            curves.append(curve)
            ax.plot(np.arange(1, len(curve) + 1), curve, lw=0.8, alpha=0.55, label=f"seed {seed}")
        if len(curves) > 1:
            n = min(len(c) for c in curves)
            stack = np.stack([c[:n] for c in curves])
            q1, med, q3 = np.percentile(stack, [25, 50, 75], axis=0)
            x = np.arange(1, n + 1)
            ax.fill_between(x, q1, q3, color="k", alpha=0.15, lw=0, label="interquartile")
            ax.plot(x, med, color="k", lw=1.6, label="median")
        ax.set_title(s.config, fontsize=9)
        ax.set_ylabel(f"success (%, last {CURVE_WINDOW})")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        if curves:
            ax.legend(loc="lower right", fontsize=7)
    axes[-1, 0].set_xlabel("training episode")
    return save_png(fig, out)


def _check_replaceable(out: Path) -> None:
    names = [n for n in ("report.md", "report.json", "learning_curves.png") if (out / n).exists()]
    if not names:
        return
    try:
        ours = json.loads((out / "report.json").read_text(encoding="utf-8")).get("format") == REPORT_FORMAT
    except (OSError, ValueError, AttributeError):
        ours = False
    if not ours:
        raise FileExistsError(f"{out}: {', '.join(names)} exist and are not a plume-rl report; give another --out")


def write_report(results: Sequence[RunResult], out_dir: str | os.PathLike) -> dict[str, Path]:
    """Writes ``report.md``, ``report.json`` and ``learning_curves.png`` of ``results`` into ``out_dir``.

    Each file is written atomically. An earlier report of plume-rl's in ``out_dir`` is replaced (it is made from the
    run folders, which it never changes); files of those names that plume-rl did not write are never replaced.

    Returns:
        ``{"markdown": ..., "json": ..., "png": ...}``.

    Raises:
        FileExistsError: If ``out_dir`` holds a ``report.md``, ``report.json`` or ``learning_curves.png`` that is not
            an earlier report of plume-rl's.
    """
    from plume_rl.files import atomic_write_text

    if not results:
        raise ValueError("no runs to report")
    out = Path(out_dir)
    _check_replaceable(out)
    summaries = summarise(results)
    data = {
        "format": REPORT_FORMAT,
        "configurations": [asdict(s) for s in summaries],
        "runs": [{**asdict(r), "run_dir": str(r.run_dir)} for r in results],
    }
    return {
        "markdown": atomic_write_text(out / "report.md", markdown(summaries)),
        "json": atomic_write_text(out / "report.json", json.dumps(data, indent=1) + "\n"),
        "png": _curves_png(summaries, out / "learning_curves.png"),
    }
