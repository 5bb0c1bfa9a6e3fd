"""Training-run infrastructure: the run folder and its config, checkpoints, logs and the progress bar.

- :mod:`plume_rl.runs.dirs`: :func:`create_run_dir`, :func:`open_run_dir`, :func:`hold_run_dir`, :func:`save_config`,
  :func:`load_config`.
- :mod:`plume_rl.runs.checkpoint`: :class:`Checkpointer`, RNG capture, replay-buffer persistence.
- :mod:`plume_rl.runs.logs`: :class:`MetricLogger`, the episode log (:data:`EPISODE_COLUMNS`, :func:`finished_episodes`,
  :func:`read_training_log`).
- :mod:`plume_rl.runs.progress`: :class:`ProgressBar`.

Every file is written through :mod:`plume_rl.files`, so nothing is lost or silently overwritten.
"""

from plume_rl.runs.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    Checkpointer,
    load_replay_buffer,
    rng_state,
    save_replay_buffer,
    set_rng_state,
)
from plume_rl.runs.dirs import (
    CONFIG_FILE,
    LOCK_FILE,
    RunDirBusy,
    create_run_dir,
    hold_run_dir,
    load_config,
    open_run_dir,
    save_config,
)
from plume_rl.runs.logs import (
    EPISODE_COLUMNS,
    METRIC_NAMESPACES,
    MetricLogger,
    TrainingLog,
    finished_episodes,
    outcome_name,
    read_training_log,
)
from plume_rl.runs.progress import ProgressBar

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CONFIG_FILE",
    "EPISODE_COLUMNS",
    "LOCK_FILE",
    "METRIC_NAMESPACES",
    "Checkpointer",
    "MetricLogger",
    "ProgressBar",
    "RunDirBusy",
    "TrainingLog",
    "create_run_dir",
    "finished_episodes",
    "hold_run_dir",
    "load_config",
    "load_replay_buffer",
    "open_run_dir",
    "outcome_name",
    "read_training_log",
    "rng_state",
    "save_config",
    "save_replay_buffer",
    "set_rng_state",
]
