"""Evaluating policies: the one episode loop, the protocol behind Table I, its metrics and its reports.

- :mod:`plume_rl.evaluation.rollout`: :func:`rollout_steps` (the episode loop of the evaluation, the
  demonstrations and the figures), :class:`EpisodeRecord`, the quick runner :func:`run_episodes`.
- :mod:`plume_rl.evaluation.seeds`: evaluation and training seeds.
- :mod:`plume_rl.evaluation.protocol`: :func:`prepare_evaluation`, :func:`evaluate`, :func:`compare`.
- :mod:`plume_rl.evaluation.workers`: the worker processes that run an evaluation's waves (``workers > 1``).
- :mod:`plume_rl.evaluation.metrics`: :func:`summarize`, :func:`wilson_interval`, :func:`binomial_standard_error`,
  convergence of a training log.
- :mod:`plume_rl.evaluation.report`: :class:`EvaluationReport`, :func:`write_report`, :func:`read_episodes`,
  :func:`markdown_table`.
- :mod:`plume_rl.evaluation.paired`: two policies on the same episodes: :func:`paired_comparison` (McNemar's exact
  test, the paired steps difference), :func:`discordant_episodes`, :func:`paired_table`.

**Metrics** (:func:`summarize`): Table I's minimum / maximum / average episode reward (undiscounted return), average
steps and reward per step (average reward / average steps), the success rate with a Wilson 95 % interval, the
outcome breakdown, path efficiency and the distribution of the time to the source; plus wall time and throughput.
**Convergent episodes** of a training run come from its episode log (:func:`convergent_episode`,
:func:`convergence_from_log`). ``docs/evaluation.md`` defines every number precisely.
"""

from plume_rl.evaluation.metrics import (
    binomial_standard_error,
    convergence_from_log,
    convergent_episode,
    episodes_to_success,
    moving_average,
    summarize,
    wilson_interval,
)
from plume_rl.evaluation.paired import discordant_episodes, mcnemar_exact_p, paired_comparison, paired_table
from plume_rl.evaluation.protocol import EpisodeObserver, Evaluation, evaluate, prepare_evaluation
from plume_rl.evaluation.report import EvaluationReport, default_out_dir, markdown_table, read_episodes, write_report
from plume_rl.evaluation.rollout import EpisodeRecord, finished_rows, rollout_steps, run_episodes
from plume_rl.evaluation.seeds import EVAL_SEED_OFFSET, check_training_seed, evaluation_seed
from plume_rl.runs.logs import TrainingLog, read_training_log

__all__ = [
    "EVAL_SEED_OFFSET",
    "EpisodeObserver",
    "EpisodeRecord",
    "Evaluation",
    "EvaluationReport",
    "TrainingLog",
    "binomial_standard_error",
    "check_training_seed",
    "convergence_from_log",
    "convergent_episode",
    "default_out_dir",
    "discordant_episodes",
    "episodes_to_success",
    "evaluate",
    "evaluation_seed",
    "finished_rows",
    "markdown_table",
    "mcnemar_exact_p",
    "moving_average",
    "paired_comparison",
    "paired_table",
    "prepare_evaluation",
    "read_episodes",
    "read_training_log",
    "rollout_steps",
    "run_episodes",
    "summarize",
    "wilson_interval",
    "write_report",
]
