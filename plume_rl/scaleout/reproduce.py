"""``plume-rl reproduce``: train and evaluate every method of Table I and print the table beside the paper's numbers.

Each learned method is a recipe trained with the profile's budget, once per seed. The DP expert and the classical
baselines are evaluated directly. Every column is scored by the same evaluation protocol (:mod:`plume_rl.evaluation`)
on the same test episodes: the baselines run with the trainings' ``eval.num_envs`` vehicles per wave, on which the
protocol's episodes depend.
With several seeds a cell shows ``mean ± std``; the paper's value follows in brackets. The success rate is also
given per seed and for the worst seed, and the convergence as the episodes each run needs until its 100-episode
moving training success first reaches 95 % (:func:`plume_rl.evaluation.episodes_to_success`) beside the paper's
"convergent episodes" (:func:`plume_rl.evaluation.convergent_episode`: within ±5 points of the final rate).
"""

from __future__ import annotations

import json
import os
import statistics
from pathlib import Path
from typing import Any

__all__ = ["PAPER_TABLE", "PROFILES", "reproduce"]

#: Table I of Hu, Song & Chen (2019): DP, DDPG, unsupervised and supervised LSTM-based DPG.
PAPER_TABLE: dict[str, dict[str, float | None]] = {
    "dp": {"min": 146, "max": 270, "avg": 176, "steps": 246, "rps": 0.7154, "conv": None, "success": 0.1310},
    "ddpg": {"min": 103, "max": 122, "avg": 114, "steps": 103, "rps": 1.1068, "conv": 413, "success": 0.9724},
    "lstm_ddpg": {"min": 101, "max": 135, "avg": 117, "steps": 78, "rps": 1.7463, "conv": 183, "success": 0.9803},
    "lstm_ddpg_supervised": {
        "min": 101,
        "max": 131,
        "avg": 112,
        "steps": 77,
        "rps": 1.4545,
        "conv": 330,
        "success": 0.9881,
    },
}

#: Budgets: recipe overrides applied to every learned method (``supervised``: to the supervised one only), and the
#: evaluation size.
PROFILES: dict[str, dict[str, Any]] = {
    # frame budgets, so that a seed gives the same table on a busy machine as on a quiet one
    "quick": {"overrides": ["collector.total_frames=100000"], "episodes": 200},
    "full": {"overrides": [], "episodes": 1000},  # every recipe's own frame budget
    "smoke": {  # seconds: for tests
        "overrides": [
            "scenario=steady",
            "env.num_envs=4",
            "env.overrides.max_steps=30",
            "collector.frames_per_batch=64",
            "collector.total_frames=128",
            "optim.batch_size=8",
            "eval.num_envs=8",
        ],
        "per_recipe": {  # keys only some algorithms use (any other is an error at load)
            "ddpg": ["replay.capacity=2000"],
            "lstm_ddpg": ["replay.capacity=2000", "replay.slice_len=8"],
            "lstm_ddpg_supervised": ["replay.capacity=2000", "replay.slice_len=8"],
            "ppo": ["optim.ppo_epochs=1"],
        },
        "supervised": [
            "pretrain.episodes=4",
            "pretrain.only_successful=false",
            "pretrain.num_envs=4",
            "pretrain.bc_steps=5",
            "pretrain.critic_steps=2",
            "pretrain.dagger_rounds=1",
            "pretrain.dagger_frames=64",
            "pretrain.dagger_bc_steps=2",
            "eval.interim_episodes=8",  # the DAgger rounds' validation and the finalists: seconds, not minutes
            "eval.finalist_episodes=8",
        ],
        "episodes": 8,
    },
}

LEARNED: tuple[str, ...] = ("ddpg", "lstm_ddpg", "lstm_ddpg_supervised", "ppo")
BASELINES: tuple[str, ...] = ("dp", "surge-cast", "upflow")
ROWS: tuple[tuple[str, str, str], ...] = (
    ("Min reward", "min", "{:.1f}"),
    ("Max reward", "max", "{:.1f}"),
    ("Average reward", "avg", "{:.1f}"),
    ("Average steps", "steps", "{:.1f}"),
    ("Reward per step", "rps", "{:.4f}"),
    ("Convergent episodes", "conv", "{:.0f}"),
    ("Episodes to 95 % training success", "to95", "{:.0f}"),
    ("Success rate", "success", "{:.2%}"),
)


def _cells(summary: dict[str, float], convergent: int | None, to95: int | None = None) -> dict[str, float | None]:
    return {
        "to95": to95,
        "min": summary["min_reward"],
        "max": summary["max_reward"],
        "avg": summary["mean_reward"],
        "steps": summary["mean_steps"],
        "rps": summary["reward_per_step"],
        "conv": convergent,
        "success": summary["success_rate"],
    }


def _fmt(values: list[float | None], spec: str) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "/"
    if len(vals) == 1:
        return spec.format(vals[0])
    return f"{spec.format(statistics.mean(vals))} ± {spec.format(statistics.stdev(vals))}"


def reproduce(
    profile: str = "quick",
    *,
    seeds: tuple[int, ...] = (0,),
    out: str | os.PathLike | None = None,
    scenario: str = "paper",
    figures: bool = True,
    jobs: int = 1,
    address: str | None = None,
) -> tuple[Path, str]:
    """Trains and evaluates every method; writes ``table.md`` and the figures into a new report folder.

    The trainings run through the scale-out engine (:func:`plume_rl.scaleout.engine.run_trials`, Ray Tune), each in
    ``<folder>/runs/<method>/seed<k>``.

    Args:
        profile: A key of :data:`PROFILES`.
        seeds: Training seeds; each learned method is trained once per seed.
        out: The report folder (must not exist); default ``runs/reproduce/<profile>``, suffixed if taken.
        scenario: The scenario (the paper's by default; the ``smoke`` profile sets its own).
        figures: Also draw Figs. 6–11 (:func:`plume_rl.viz.figures.paper_figures`, first seed's runs) into
            ``<folder>/figures``.
        jobs: Trainings side by side; each gets ``cores // jobs`` CPUs and as many torch threads.
        address: A Ray cluster to run the trainings on (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``).

    Returns:
        ``(folder, markdown table)``.

    Raises:
        RuntimeError: If a training failed (the others finish first; their run folders stay).
    """
    from plume_rl.evaluation import convergence_from_log, episodes_to_success, evaluate, read_training_log
    from plume_rl.runs import create_run_dir
    from plume_rl.scaleout.engine import check_address, run_trials, trial_resources
    from plume_rl.scaleout.spec import Trial, check_trials, evaluation_layout

    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; one of {', '.join(PROFILES)}")
    if not seeds:
        raise ValueError("give at least one seed")
    cpus, num_cpus = trial_resources(jobs, address)
    check_address(address)
    prof = PROFILES[profile]
    overrides = [f"scenario={scenario}", *prof["overrides"], f"eval.episodes={prof['episodes']}"]
    sc_over = _scenario_overrides(overrides)
    scenario = next(o.split("=", 1)[1] for o in reversed(overrides) if o.startswith("scenario="))
    trials = []
    for name in LEARNED:
        extra = [*prof.get("per_recipe", {}).get(name, [])]
        extra += prof.get("supervised", []) if name == "lstm_ddpg_supervised" else []
        trials += [Trial(name, name, s, (*overrides, *extra, f"seed={s}"), name) for s in seeds]
    configs = check_trials(trials)  # every config error before any training
    num_envs = evaluation_layout(trials, configs)  # the baselines run on the trainings' own test episodes
    if out is None:
        folder = create_run_dir(profile, "runs/reproduce")
    else:
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=False)
    outcome = run_trials(trials, folder, address=address, cpus_per_trial=cpus, num_cpus=num_cpus)
    if outcome.failed:
        failed = "; ".join(f"{t}: {e}" for t, e in outcome.failed.items())
        raise RuntimeError(f"{len(outcome.failed)} trainings failed ({failed}); their folders are in {folder}")
    cells: dict[str, list[dict[str, float | None]]] = {}
    first_runs: dict[str, Path] = {}
    for trial in trials:
        run_dir = outcome.finished[trial.trial_id]
        summary = json.loads((run_dir / "eval" / "summary.json").read_text(encoding="utf-8"))["summary"]
        first_runs.setdefault(trial.recipe, run_dir)
        log = run_dir / "episodes.csv"
        conv = convergence_from_log(log) if log.is_file() else None
        to95 = episodes_to_success(read_training_log(log).success, 0.95) if log.is_file() else None
        cells.setdefault(trial.recipe, []).append(_cells(summary, conv, to95))
    for name in BASELINES:
        report = evaluate(name, scenario, episodes=prof["episodes"], num_envs=num_envs, overrides=sc_over)
        cells[name] = [_cells(report.summary, None)]
    columns = ["dp", *LEARNED, *BASELINES[1:]]
    header = "| | " + " | ".join(columns) + " |\n|---|" + "---:|" * len(columns) + "\n"
    lines = []
    for label, key, spec in ROWS:
        row = []
        for col in columns:
            ours = _fmt([c[key] for c in cells[col]], spec)
            paper = PAPER_TABLE.get(col, {}).get(key)
            row.append(ours + (f" ({spec.format(paper)})" if paper is not None else ""))
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    for label, pick in (("Success, worst seed", min), ("Success per seed", None)):
        row = []
        for col in columns:
            vals = [c["success"] for c in cells[col]]
            row.append(f"{pick(vals):.2%}" if pick else " / ".join(f"{v:.1%}" for v in vals))
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    table = (
        f"Profile '{profile}', scenario '{scenario}', seeds {list(seeds)}, {prof['episodes']} evaluation episodes "
        f"({num_envs} vehicles per wave, every column); the paper's Table I in brackets.\n\n"
        + header
        + "\n".join(lines)
        + "\n"
    )
    (folder / "table.md").write_text(table)
    if figures:
        from plume_rl.viz.figures import paper_figures

        paper_figures(first_runs, folder / "figures", scenario=scenario, overrides=sc_over)
    return folder, table


def _scenario_overrides(overrides: list[str]) -> dict[str, Any]:
    """The ``env.overrides.*`` items of a recipe override list, as scenario overrides."""
    from plume_rl.config import parse_overrides

    items = [o.removeprefix("env.overrides.") for o in overrides if o.startswith("env.overrides.")]
    return parse_overrides(items)
