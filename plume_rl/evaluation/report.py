"""An evaluation's report: the episodes, the summary, ``summary.json`` + ``episodes.csv``, and the Markdown table."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch

from plume_rl.config import to_jsonable
from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.evaluation.metrics import summarize
from plume_rl.evaluation.rollout import EpisodeRecord
from plume_rl.evaluation.seeds import evaluation_seed
from plume_rl.files import atomic_directory, safe_name

__all__ = ["EvaluationReport", "default_out_dir", "markdown_table", "read_episodes", "write_report"]

_NAN = float("nan")


@dataclass(frozen=True)
class EvaluationReport:
    """The result of :func:`evaluate`: the episodes, how they were run, and their metrics.

    Attributes:
        policy: The policy's name.
        scenario: The scenario's name.
        seed: The evaluation seed.
        episodes: Number of episodes.
        num_envs: Parallel vehicles ``B`` (the wave size).
        records: The episodes, by index.
        wall_time_s: Wall time of the rollouts (s), env construction excluded.
        vehicle_steps: Vehicle steps simulated, ignored steps of finished rows included (``B`` per env step).
        waves: Number of waves.
        device: Torch device the env ran on.
        scenario_source: The scenario as given (name or file).
        overrides: Scenario overrides.
        transforms: Keyword arguments of ``standard_transforms`` the policy ran with.
        policy_source: The policy file of a trained policy, else ``None``.
        convergent_episode: The convergent episode of the policy's training run, when known (see
            :func:`convergent_episode`).
    """

    policy: str
    scenario: str
    seed: int
    episodes: int
    num_envs: int
    records: tuple[EpisodeRecord, ...]
    wall_time_s: float
    vehicle_steps: int
    waves: int
    device: str = "cpu"
    scenario_source: str = ""
    overrides: dict[str, Any] = field(default_factory=dict)
    transforms: dict[str, Any] = field(default_factory=dict)
    policy_source: str | None = None
    convergent_episode: int | None = None

    @property
    def summary(self) -> dict[str, float]:
        """:func:`summarize` of the episodes, plus ``wall_time_s`` and ``steps_per_s`` (vehicle steps per second)."""
        s = summarize(self.records)
        s["wall_time_s"] = self.wall_time_s
        s["steps_per_s"] = self.vehicle_steps / self.wall_time_s if self.wall_time_s > 0 else _NAN
        return s

    def config(self) -> dict[str, Any]:
        """How the episodes were run: enough to run them again."""
        import torchrl

        import plume_rl

        return {
            "policy": self.policy,
            "policy_source": self.policy_source,
            "transforms": dict(self.transforms),
            "scenario": self.scenario,
            "scenario_source": self.scenario_source,
            "overrides": dict(self.overrides),
            "seed": self.seed,
            "episodes": self.episodes,
            "num_envs": self.num_envs,
            "waves": self.waves,
            "evaluation_seeds": [evaluation_seed(self.seed, w) for w in range(self.waves)],
            "device": self.device,
            "plume_rl_version": plume_rl.__version__,
            "torch_version": torch.__version__,
            "torchrl_version": torchrl.__version__,
        }


_COUNT_KEYS = ("episodes", *OUTCOMES[1:])


def _summary_json(report: EvaluationReport) -> str:
    summary = report.summary
    for k in _COUNT_KEYS:
        summary[k] = int(summary[k])
    data = {
        "config": report.config(),
        "summary": summary,
        "convergent_episode": report.convergent_episode,
    }
    return json.dumps(to_jsonable(data, finite=True), indent=2, allow_nan=False) + "\n"


def _episodes_csv(records: Sequence[EpisodeRecord]) -> str:
    names = [f.name for f in fields(EpisodeRecord)]
    order = ["index", "wave", "row", *[n for n in names if n not in ("index", "wave", "row")]]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(order)
    for r in records:
        d = asdict(r)
        w.writerow([repr(d[k]) if isinstance(d[k], float) else d[k] for k in order])
    return buf.getvalue()


#: The integer columns of ``episodes.csv``; ``outcome`` is text and the rest are floats.
_INT_COLUMNS = ("index", "wave", "row", "steps")


def read_episodes(path: str | os.PathLike) -> tuple[EpisodeRecord, ...]:
    """The episodes of an ``episodes.csv`` that :func:`write_report` wrote (an evaluation's, a run's ``eval/``).

    Args:
        path: The file, or the report folder holding it.

    Returns:
        The records, in the file's order.

    Raises:
        FileNotFoundError: If there is no such file.
        ValueError: If a column is missing or a value is not a number or an outcome, naming the file, line and column.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "episodes.csv"
    names = [f.name for f in fields(EpisodeRecord)]
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [n for n in names if n not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: not an evaluation's episodes.csv, missing column(s) {missing}")
        out = []
        for line, row in enumerate(reader, start=2):
            if row["outcome"] not in OUTCOMES:
                raise ValueError(f"{path}, line {line}: outcome {row['outcome']!r} is not one of {list(OUTCOMES)}")
            values: dict[str, Any] = {"outcome": row["outcome"]}
            for n in (n for n in names if n != "outcome"):
                try:
                    values[n] = int(row[n]) if n in _INT_COLUMNS else float(row[n])
                except (TypeError, ValueError):  # TypeError: a short line leaves the column None
                    raise ValueError(f"{path}, line {line}: column {n!r} holds {row[n]!r}, not a number") from None
            out.append(EpisodeRecord(**values))
    return tuple(out)


def write_report(report: EvaluationReport, out_dir: str | os.PathLike) -> Path:
    """Writes ``summary.json`` (config and metrics) and ``episodes.csv`` (one row per episode) into ``out_dir``.

    The folder appears complete or not at all: the files are written into a temporary sibling folder that is then
    renamed to ``out_dir``. Nothing is overwritten: ``out_dir`` must not exist, or be an empty folder.

    Args:
        report: The report.
        out_dir: The destination folder.

    Returns:
        ``out_dir``.

    Raises:
        FileExistsError: If ``out_dir`` exists and is not an empty folder.
    """
    out = Path(out_dir)
    with atomic_directory(out, allow_empty=True) as tmp:
        (tmp / "summary.json").write_text(_summary_json(report))
        (tmp / "episodes.csv").write_text(_episodes_csv(report.records))
    return out


def default_out_dir(policy: str, scenario: str, seed: int, root: str | os.PathLike = "runs/eval") -> Path:
    """A report folder that does not exist yet: ``root/<policy>-<scenario>-seed<S>``, then ``-1``, ``-2``, ...

    Args:
        policy: Policy name.
        scenario: Scenario name.
        seed: Evaluation seed.
        root: Parent folder.

    Returns:
        The first of the candidates that does not exist.
    """
    base = Path(root) / f"{safe_name(policy, 'policy')}-{safe_name(scenario, 'policy')}-seed{seed}"
    if not base.exists():
        return base
    i = 1
    while (cand := base.with_name(f"{base.name}-{i}")).exists():
        i += 1
    return cand


def _fmt(value: float | None, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "/"
    return format(value, spec)


def _table_rows(report: EvaluationReport) -> list[tuple[str, str]]:
    s = report.summary
    counts = " / ".join(str(int(s[o])) for o in OUTCOMES[1:])
    tts = s["time_to_source_median"]
    tts_text = "/" if math.isnan(tts) else (f"{tts:.1f} [{s['time_to_source_q1']:.1f}, {s['time_to_source_q3']:.1f}]")
    return [
        ("Min reward", _fmt(s["min_reward"], ".1f")),
        ("Max reward", _fmt(s["max_reward"], ".1f")),
        ("Average reward", _fmt(s["mean_reward"], ".1f")),
        ("Average steps", _fmt(s["mean_steps"], ".1f")),
        ("Reward per step", _fmt(s["reward_per_step"], ".4f")),
        ("Convergent episodes", _fmt(report.convergent_episode, "d")),
        (
            "Success rate [95% CI]",
            f"{s['success_rate']:.2%} [{s['success_ci_low']:.1%}, {s['success_ci_high']:.1%}]",
        ),
        ("Found / lost / out / timeout", counts),
        (
            "Path efficiency, mean / median",
            "/"
            if math.isnan(s["path_efficiency_mean"])
            else f"{s['path_efficiency_mean']:.3f} / {s['path_efficiency_median']:.3f}",
        ),
        ("Time to source (s), median [Q1, Q3]", tts_text),
        ("Time to source (s), 90th percentile", _fmt(s["time_to_source_p90"], ".1f")),
        ("Episodes", str(int(s["episodes"]))),
        ("Wall time (s)", _fmt(s["wall_time_s"], ".1f")),
        ("Vehicle steps/s", _fmt(s["steps_per_s"], ".0f")),
    ]


def markdown_table(reports: Sequence[EvaluationReport]) -> str:
    """Table I as a Markdown table: one row per metric, one column per policy.

    Args:
        reports: The reports to compare (normally the same scenario, seed and episodes).

    Returns:
        The table, one line per row, ending with a newline.
    """
    if not reports:
        raise ValueError("markdown_table needs at least one report")
    columns = [_table_rows(r) for r in reports]
    names = [r.policy.replace("|", "\\|") for r in reports]
    lines = ["| | " + " | ".join(names) + " |", "|---|" + "---:|" * len(reports)]
    for i, (label, _) in enumerate(columns[0]):
        lines.append(f"| {label} | " + " | ".join(col[i][1] for col in columns) + " |")
    return "\n".join(lines) + "\n"
