"""Comparing policies: several evaluations on the same fixed episodes, their reports and one table.

:func:`prepare_comparison` checks every input and builds every env and policy before any episode runs (a bad
policy, scenario key or output folder fails in a second, not after an hour of episodes); :meth:`Comparison.run` then
evaluates the policies one after the other, writes each report and the table. ``plume-rl evaluate`` is this use
case with a command line around it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plume_rl.envs.scenario import Scenario, load_scenario
from plume_rl.evaluation.metrics import convergence_from_log
from plume_rl.evaluation.paired import paired_table
from plume_rl.evaluation.protocol import EpisodeObserver, Evaluation, prepare_evaluation
from plume_rl.evaluation.report import EvaluationReport, default_out_dir, markdown_table, write_report
from plume_rl.files import atomic_write_text, safe_name

__all__ = ["TABLE_FILE", "Comparison", "ObserverFactory", "compare", "prepare_comparison", "unique_names"]

#: The table a comparison of several policies writes next to their reports.
TABLE_FILE = "table.md"

#: Gives the observer of policy ``i`` (named ``name``) as a context manager, e.g. a rerun recording.
ObserverFactory = Callable[[int, str], contextlib.AbstractContextManager[EpisodeObserver | None]]


def unique_names(names: Sequence[str]) -> list[str]:
    """Names made distinct by appending ``-2``, ``-3``, ... to repeats."""
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}-{seen[n]}")
    return out


@dataclass
class Comparison:
    """Prepared evaluations of several policies on the same episodes (made by :func:`prepare_comparison`).

    Attributes:
        scenario: The scenario, overrides applied.
        evaluations: One prepared evaluation per policy, named uniquely.
        out_dirs: Where each policy's report goes.
        out: The folder given for all reports, if any (it holds :data:`TABLE_FILE` when several policies run).
        convergence: The convergent episode of each trained policy's training log (``None``: no log).
        warnings: What could not be worked out (e.g. an unreadable training log), one line each.
    """

    scenario: Scenario
    evaluations: list[Evaluation]
    out_dirs: list[Path]
    out: Path | None = None
    convergence: list[int | None] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def names(self) -> list[str]:
        """The policies' names, in order."""
        return [e.policy_name for e in self.evaluations]

    def run(
        self,
        *,
        progress: bool = False,
        observer: ObserverFactory | None = None,
        on_report: Callable[[EvaluationReport, Path], Any] | None = None,
    ) -> tuple[list[EvaluationReport], str]:
        """Evaluates each policy in turn, writes its report, and writes the table (several policies and ``out``).

        Args:
            progress: Print one line per wave on stderr.
            observer: Gives each evaluation's observer (see :data:`ObserverFactory`); ``None``: no observer.
            on_report: Called with each report and its folder once it is written.

        Returns:
            The reports, and the Markdown table with one column per policy; with several policies, each one against
            the first episode by episode below it (:func:`~plume_rl.evaluation.paired.paired_table`).
        """
        reports = []
        for i, (ev, d, c) in enumerate(zip(self.evaluations, self.out_dirs, self.convergence, strict=True)):
            with observer(i, ev.policy_name) if observer is not None else contextlib.nullcontext() as obs:
                report = ev.run(progress=progress, observer=obs)
            report = dataclasses.replace(report, convergent_episode=c)
            write_report(report, d)
            if on_report is not None:
                on_report(report, d)
            reports.append(report)
        table = markdown_table(reports)
        if len(reports) > 1:  # the same episodes: each policy against the first, episode by episode
            table += "\n" + paired_table(reports)
        if self.out is not None and len(reports) > 1:
            atomic_write_text(self.out / TABLE_FILE, table, overwrite=False)
        return reports, table


def prepare_comparison(
    policies: Sequence[Any],
    scenario: str | os.PathLike | Scenario,
    *,
    episodes: int = 1000,
    seed: int = 0,
    num_envs: int = 64,
    device: str = "cpu",
    overrides: dict[str, Any] | None = None,
    out: str | os.PathLike | None = None,
    workers: int = 1,
) -> Comparison:
    """Checks every input and builds every evaluation of a comparison; runs nothing.

    Args:
        policies: Names or paths for :func:`~plume_rl.policies.registry.resolve_policy` (a run folder's
            ``policy.pt`` included), or :class:`~plume_rl.policies.registry.PolicySpec` s; repeated names get
            ``-2``, ``-3``, ... .
        scenario: A built-in scenario name, a YAML path or a :class:`~plume_rl.envs.Scenario`.
        episodes: Episodes per policy.
        seed: Evaluation seed.
        num_envs: Parallel vehicles per wave.
        device: Torch device of the envs and policies.
        overrides: Scenario values to replace.
        out: The report folder (must not exist); one sub-folder per policy when there are several. Default:
            :func:`~plume_rl.evaluation.report.default_out_dir` of each policy.
        workers: Processes that run each evaluation's waves (see :func:`~plume_rl.evaluation.protocol.evaluate`).

    Raises:
        ValueError: On a bad policy, scenario value, ``episodes``, ``seed``, ``num_envs`` or ``workers`` (or a
            policy that cannot run in workers).
        FileNotFoundError: If a scenario file or policy path does not exist.
        FileExistsError: If ``out`` exists.
    """
    from plume_rl.policies.registry import PolicySpec, resolve_policy

    if not policies:
        raise ValueError("give at least one policy to evaluate")
    overrides = dict(overrides or {})
    sc = load_scenario(scenario, **overrides) if not isinstance(scenario, Scenario) else scenario
    specs = [p if isinstance(p, PolicySpec) else resolve_policy(p, seed=seed) for p in policies]
    names = unique_names([s.name for s in specs])
    specs = [dataclasses.replace(s, name=n) for s, n in zip(specs, names, strict=True)]
    if out is not None:
        out = Path(out)
        if out.exists():
            raise FileExistsError(f"{out} exists; give a new folder (reports are never overwritten)")
        dirs = [out] if len(specs) == 1 else [out / safe_name(n, "policy") for n in names]
    else:
        dirs = [default_out_dir(n, sc.name, seed) for n in names]
    convergence: list[int | None] = []
    warnings: list[str] = []
    for s in specs:
        if (layout := _test_layout(s.source, sc.name, seed, overrides)) not in (None, num_envs):
            warnings.append(
                f"'{s.name}' scored its own test episodes with {layout} vehicles per wave; the protocol's episodes "
                f"depend on it, so {num_envs} gives other episodes; num_envs={layout} (--num-envs {layout}) scores the "
                "same ones"
            )
        log = s.source.parent / "episodes.csv" if s.source is not None else None
        c = None
        if log is not None and log.is_file():
            try:
                c = convergence_from_log(log)
            except ValueError as e:
                warnings.append(f"no convergent episode for '{s.name}': {e}")
        convergence.append(c)
    evaluations = [
        prepare_evaluation(
            s,
            scenario,
            episodes=episodes,
            seed=seed,
            num_envs=num_envs,
            device=device,
            overrides=overrides,
            workers=workers,
        )
        for s in specs
    ]
    return Comparison(sc, evaluations, dirs, out, convergence, warnings)


def _test_layout(source: Path | None, scenario: str, seed: int, overrides: dict[str, Any]) -> int | None:
    """The vehicles per wave of a run's own test report (``eval/summary.json`` beside its policy file).

    ``None`` unless the run has such a report for this scenario, evaluation seed and scenario overrides.
    """
    path = source.parent / "eval" / "summary.json" if source is not None else None
    if path is None or not path.is_file():
        return None
    try:
        config = json.loads(path.read_text(encoding="utf-8"))["config"]
        same = (config["scenario"], config["seed"], config.get("overrides") or {}) == (
            scenario,
            seed,
            json.loads(json.dumps(overrides)),
        )
        return int(config["num_envs"]) if same else None
    except (KeyError, TypeError, ValueError):  # not a report this version wrote: nothing to compare with
        return None


def compare(
    policies: Sequence[Any], scenario: str | os.PathLike | Scenario, **kwargs: Any
) -> tuple[list[EvaluationReport], str]:
    """``prepare_comparison(policies, scenario, **kwargs).run()``: the reports and the table."""
    return prepare_comparison(policies, scenario, **kwargs).run()
