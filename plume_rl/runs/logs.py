"""A training run's logs: ``metrics.csv`` (long format), ``episodes.csv`` (one row per episode) and TensorBoard.

Logs are appended to, never truncated, when a run resumes; :meth:`MetricLogger.truncate_after` drops the rows
written after the checkpoint a run resumes from (so a crash between a checkpoint and later log lines does not
duplicate them). :func:`read_training_log` reads ``episodes.csv`` back; both sides use :data:`EPISODE_COLUMNS`.
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.files import atomic_write_text

__all__ = [
    "EPISODE_COLUMNS",
    "METRIC_NAMESPACES",
    "MetricLogger",
    "TrainingLog",
    "finished_episodes",
    "outcome_name",
    "read_training_log",
]

#: The namespaces a metric key may start with.
METRIC_NAMESPACES = ("train/", "eval/", "time/", "pretrain/")
#: The columns every row of ``episodes.csv`` has (extra columns may follow).
EPISODE_COLUMNS = ("episode", "outcome", "steps", "reward")

_METRIC_COLUMNS = ("step", "key", "value")
_KEY_RE = re.compile(r"[A-Za-z0-9_./-]+")


def outcome_name(value: Any, where: str) -> str:
    """An episode outcome as its name: ``found``, ``lost``, ``out`` or ``timeout``, given as a name or its code 1-4.

    Args:
        value: The name, or the code (an int, a one-element tensor, or its text).
        where: What to name in the error (a file, a line).

    Raises:
        ValueError: If ``value`` is neither.
    """
    code = value
    if isinstance(value, str):
        text = value.strip()
        if text in OUTCOMES[1:]:
            return text
        try:
            code = int(text)
        except ValueError:
            code = None
    if (
        isinstance(code, int | np.integer | torch.Tensor)
        and not isinstance(code, bool)
        and 1 <= int(code) < len(OUTCOMES)
    ):
        return OUTCOMES[int(code)]
    raise ValueError(f"{where}: bad outcome {value!r}; expected one of {list(OUTCOMES[1:])} or a code 1-4")


def finished_episodes(data: Any, dt: float, first_episode: int = 0) -> list[dict[str, Any]]:
    """The ``episodes.csv`` rows of the episodes that ended in a collected batch, in the order they ended.

    Args:
        data: A collector batch, ``[B, T]`` (env rows × steps) or ``[T]``, with ``("next", "done")``,
            ``("next", "outcome")``, ``("next", "episode_reward")`` (``RewardSum``) and ``("next", "time")`` (s).
        dt: The env step (s); an episode's steps are its final time over ``dt``.
        first_episode: Episodes logged before this batch; the rows are numbered from ``first_episode + 1``.

    Returns:
        One dict per finished episode: ``episode``, ``outcome`` (``found`` / ``lost`` / ``out`` / ``timeout``),
        ``steps`` and ``reward`` (the undiscounted return). Episodes that end on the same step are in row order.
    """
    nxt = data.get("next")
    if nxt.ndim == 2:  # time-major, so that the rows come in the order the episodes ended
        nxt = nxt.transpose(0, 1)
    nxt = nxt.reshape(-1)
    done = nxt.get("done").reshape(-1)
    if not bool(done.any()):
        return []
    outcome = nxt.get("outcome").reshape(-1)[done].tolist()
    reward = nxt.get("episode_reward").reshape(-1)[done].tolist()
    steps = (nxt.get("time").reshape(-1)[done] / dt).round().long().tolist()
    return [
        {"episode": first_episode + i + 1, "outcome": OUTCOMES[o], "steps": k, "reward": r}
        for i, (o, k, r) in enumerate(zip(outcome, steps, reward, strict=True))
    ]


def _check_key(key: Any) -> str:
    if not isinstance(key, str) or not key.startswith(METRIC_NAMESPACES) or key.endswith("/"):
        raise ValueError(f"metric key {key!r} must start with one of {list(METRIC_NAMESPACES)} and name a metric")
    if not _KEY_RE.fullmatch(key):
        raise ValueError(f"metric key {key!r} may hold only letters, digits and '_', '.', '/', '-'")
    return key


def _read_header(path: Path) -> list[str] | None:
    if not path.is_file() or path.stat().st_size == 0:
        return None
    with path.open(newline="", encoding="utf-8") as f:
        return next(csv.reader(f), None)


def _fmt_value(v: Any) -> Any:
    return repr(float(v)) if isinstance(v, float | np.floating) else v


class MetricLogger:
    """Appends a run's metrics to ``metrics.csv`` and TensorBoard, and its episodes to ``episodes.csv``.

    Files are opened in append mode for each write (and flushed), so nothing is ever truncated, a resumed run keeps
    appending, and a crash loses at most the rows being written.

    Args:
        run_dir: The run folder.
        tensorboard: Whether to also write TensorBoard events to ``run_dir/tb``.
    """

    def __init__(self, run_dir: str | os.PathLike, *, tensorboard: bool = True) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.metrics_path = self.run_dir / "metrics.csv"
        self.episodes_path = self.run_dir / "episodes.csv"
        self.tensorboard = tensorboard
        self._writer = None
        self._purge_step: int | None = None
        self._closed = False
        header = _read_header(self.metrics_path)
        if header is not None and header != list(_METRIC_COLUMNS):
            raise ValueError(f"{self.metrics_path}: header {header} is not {list(_METRIC_COLUMNS)}")

    def _tb(self):
        if self._writer is None and self.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.run_dir / "tb"), purge_step=self._purge_step)
        return self._writer

    def log(self, metrics: Mapping[str, float], step: int) -> None:
        """Logs scalar metrics at an env step.

        Args:
            metrics: Values by key; a key is ``<namespace>/<name>`` with namespace ``train``, ``eval``, ``time`` or
                ``pretrain`` (e.g. ``train/loss_actor``, ``eval/success_rate``, ``time/fps``).
            step: The env step (frames collected).

        Raises:
            ValueError: If a key has another namespace or a value is not a number (the message names the key).
        """
        if self._closed:
            raise RuntimeError("MetricLogger is closed")
        rows = []
        for key, value in metrics.items():
            _check_key(key)
            try:
                v = float(value.item() if hasattr(value, "item") else value)
            except (TypeError, ValueError) as e:
                raise ValueError(f"metric {key!r}: value {value!r} is not a number") from e
            rows.append((int(step), key, v))
        if not rows:
            return
        new = _read_header(self.metrics_path) is None
        with self.metrics_path.open("a", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            if new:
                w.writerow(_METRIC_COLUMNS)
            w.writerows((s, k, repr(v)) for s, k, v in rows)
        tb = self._tb()
        if tb is not None:
            for s, k, v in rows:
                tb.add_scalar(k, v, s)
            tb.flush()

    def log_episodes(self, records: Iterable[Mapping[str, Any] | Any]) -> None:
        """Appends finished training episodes to ``episodes.csv``.

        Args:
            records: One mapping (or dataclass) per episode with ``episode`` (int), ``outcome`` (``found``, ``lost``,
                ``out``, ``timeout`` or its code 1-4), ``steps`` (int), ``reward`` (return) and optional extra
                columns. The columns are fixed by the first rows written: later rows may leave extras out but not add
                new ones.

        Raises:
            ValueError: If a required column is missing, an outcome is unknown, or a row has a column the file lacks.
        """
        rows = [asdict(r) if is_dataclass(r) and not isinstance(r, type) else dict(r) for r in records]
        if not rows:
            return
        for r in rows:
            missing = [c for c in EPISODE_COLUMNS if c not in r]
            if missing:
                raise ValueError(f"{self.episodes_path}: episode record {r} lacks {missing}")
            r["outcome"] = outcome_name(r["outcome"], str(self.episodes_path))
        header = _read_header(self.episodes_path)
        new = header is None
        if new:
            extras = list(dict.fromkeys(k for r in rows for k in r if k not in EPISODE_COLUMNS))
            header = [*EPISODE_COLUMNS, *extras]
        for r in rows:
            unknown = [k for k in r if k not in header]
            if unknown:
                raise ValueError(f"{self.episodes_path}: column(s) {unknown} not in its header {header}")
        with self.episodes_path.open("a", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            if new:
                w.writerow(header)
            for r in rows:
                w.writerow([_fmt_value(_item(r.get(k, ""))) for k in header])

    def truncate_after(self, step: int, *, episode: int | None = None) -> None:
        """Drops log rows written after a checkpoint, before resuming from it (atomic rewrites).

        Args:
            step: The checkpoint's env step: ``metrics.csv`` rows with a larger step are dropped, and TensorBoard
                events from ``step + 1`` on are purged when the writer opens.
            episode: If given, ``episodes.csv`` rows with a larger episode number are dropped too.
        """
        self._purge_step = step + 1
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        _filter_csv(self.metrics_path, lambda r: float(r["step"]) <= step)
        if episode is not None:
            _filter_csv(self.episodes_path, lambda r: int(r["episode"]) <= episode)

    def close(self) -> None:
        """Flushes and closes the TensorBoard writer."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._closed = True

    def __enter__(self) -> MetricLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _item(v: Any) -> Any:
    return v.item() if isinstance(v, torch.Tensor | np.ndarray | np.generic) else v


def _filter_csv(path: Path, keep) -> None:
    if not path.is_file():
        return
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames
        if not header:
            return
        kept = [row for row in reader if keep(row)]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
    w.writeheader()
    w.writerows(kept)
    atomic_write_text(path, buf.getvalue())


@dataclass(frozen=True)
class TrainingLog:
    """A training run's episode log, sorted by episode.

    Attributes:
        path: The file read.
        episode: Episode numbers.
        outcome: Outcome names (``found``, ``lost``, ``out``, ``timeout``).
        steps: Steps per episode.
        reward: Undiscounted return per episode.
    """

    path: Path
    episode: tuple[int, ...]
    outcome: tuple[str, ...]
    steps: tuple[int, ...]
    reward: tuple[float, ...]

    @property
    def success(self) -> tuple[bool, ...]:
        """Whether each episode found the source."""
        return tuple(o == "found" for o in self.outcome)


def read_training_log(path: str | os.PathLike) -> TrainingLog:
    """Reads a training run's ``episodes.csv``.

    The file has a header and one row per finished training episode, with at least the columns ``episode``
    (integer), ``outcome`` (``found`` / ``lost`` / ``out`` / ``timeout``, or its code 1-4), ``steps`` (integer) and
    ``reward`` (number); other columns are ignored. Rows are sorted by ``episode``.

    Args:
        path: The CSV file.

    Returns:
        The log.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If a column is missing, a value does not parse, or an episode number repeats (the message names
            the file and line).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"training log not found: {path}")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        missing = [c for c in EPISODE_COLUMNS if c not in header]
        if missing:
            raise ValueError(f"{path}: missing column(s) {missing}; a training log needs {list(EPISODE_COLUMNS)}")
        rows = []
        for line, rec in enumerate(reader, start=2):
            where = f"{path}, line {line}"
            try:
                ep, steps = int(rec["episode"]), int(rec["steps"])
                reward = float(rec["reward"])
            except (TypeError, ValueError) as e:
                raise ValueError(f"{where}: cannot parse episode/steps/reward: {e}") from e
            rows.append((ep, outcome_name(rec["outcome"] or "", where), steps, reward))
    rows.sort(key=lambda r: r[0])
    eps = [r[0] for r in rows]
    dup = [e for e, n in Counter(eps).items() if n > 1]
    if dup:
        raise ValueError(f"{path}: episode {dup[0]} appears more than once")
    return TrainingLog(
        path=path,
        episode=tuple(eps),
        outcome=tuple(r[1] for r in rows),
        steps=tuple(r[2] for r in rows),
        reward=tuple(r[3] for r in rows),
    )
