"""Many trainings at once on Ray Tune: on this machine (a Ray instance started in the process) or on a Ray cluster.

Ray Tune schedules the trials (one CPU each by default), isolates their failures and reports them; each trial is an
ordinary ``plume-rl train`` run folder, ``DIR/runs/<configuration>/seed<k>/<recipe name>``, which ``plume-rl
evaluate`` and ``plume-rl train --resume`` understand. The run folders are also what makes a sweep resumable: a
trial whose folder holds a finished run (``training.json``, written last) is never run again, one with a checkpoint
continues from it (:func:`plume_rl.training.runner.train` with ``resume``), and one killed before its first
checkpoint starts afresh in a new folder beside the old one (nothing is deleted). So ``plume-rl sweep --resume DIR``
works after Ctrl-C or ``kill -9`` of the driver, whatever Ray had saved by then.

On a cluster every node must see ``DIR`` at the same path (a shared file system) and have plume-rl installed.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from plume_rl.scaleout.spec import SweepError, SweepSpec, Trial, ray_actors

__all__ = [
    "SweepOutcome",
    "check_address",
    "check_resources",
    "finished_run",
    "run_sweep",
    "run_trials",
    "trial_resources",
]

#: Ray Tune's own files (experiment state, trial logs) in the sweep folder: ``DIR/tune/attempt-<n>``.
TUNE_DIR = "tune"


@dataclass
class SweepOutcome:
    """What a sweep did.

    Attributes:
        sweep_dir: The sweep folder.
        finished: Trial id → its run folder, for every trial finished now or before.
        failed: Trial id → the error that ended it.
        skipped: Trial ids found finished when the sweep (re)started, not run again.
        wall_s: Wall time of this invocation (s).
        overhead_s: Wall time spent outside the trials' own training (Ray start, scheduling, reporting), per trial
            run in this invocation (s).
    """

    sweep_dir: Path
    finished: dict[str, Path] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    overhead_s: float | None = None


def check_address(address: str | None, *, timeout_s: float = 5.0) -> None:
    """Checks that a Ray address can be reached before anything starts.

    ``None`` (a local instance) and ``"auto"`` (found by Ray itself when it starts) pass; ``host:port`` and
    ``ray://host:port`` must accept a TCP connection within ``timeout_s``.

    Raises:
        SweepError: Naming the address, if it is malformed or nothing answers there.
    """
    if address is None or address == "auto":
        return
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError as e:
        raise SweepError(f"--address {address!r}: {e}") from e
    if parts.scheme not in ("ray", "tcp") or not host or port is None:
        raise SweepError(f"--address {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as e:
        raise SweepError(f"--address {address!r}: nothing answers at {host}:{port} ({e})") from e


def trial_resources(jobs: int, address: str | None = None) -> tuple[int, int | None]:
    """``(cpus_per_trial, num_cpus)`` for ``jobs`` trainings side by side: this machine's cores shared among them.

    ``num_cpus`` (the local Ray instance's CPUs) is ``None`` with ``address``: a cluster has its own.

    Raises:
        SweepError: If ``jobs`` is not an integer >= 1.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise SweepError(f"--jobs must be an integer >= 1, got {jobs!r}")
    cpus = max(1, (os.cpu_count() or 1) // jobs)
    return cpus, None if address is not None else cpus * jobs


def check_resources(
    cpus_per_trial: int, address: str | None = None, num_cpus: int | None = None, actors: int = 0
) -> None:
    """Checks that a trial's CPUs can be had: an integer >= 1, and no more than a local instance has.

    Args:
        cpus_per_trial: The CPUs of the trial's training process.
        address: A cluster's address (its CPUs are not checked here), or ``None`` for a local instance.
        num_cpus: The local instance's CPUs (default: this machine's).
        actors: The most Ray collector actors a trial starts (one CPU each, :func:`~plume_rl.scaleout.spec.ray_actors`).

    Raises:
        SweepError: Naming ``--cpus-per-trial`` and its value (and the actors), before anything runs: Tune would
            wait for the CPUs forever.
    """
    if isinstance(cpus_per_trial, bool) or not isinstance(cpus_per_trial, int) or cpus_per_trial < 1:
        raise SweepError(f"--cpus-per-trial must be an integer >= 1, got {cpus_per_trial!r}")
    local_cpus = num_cpus or os.cpu_count() or 1
    if address is None and cpus_per_trial + actors > local_cpus:
        with_actors = f" plus {actors} Ray collector actors (collector.backend=ray)" if actors else ""
        raise SweepError(
            f"--cpus-per-trial {cpus_per_trial}{with_actors}: a trial needs {cpus_per_trial + actors} CPUs; "
            f"this machine has {local_cpus} CPUs for Ray"
        )


def finished_run(root: Path) -> Path | None:
    """The newest run folder below a trial's ``root`` that finished (it has ``training.json``), if any."""
    from plume_rl.training.runner import TRAINING_FILE

    done = [p.parent for p in root.glob(f"*/{TRAINING_FILE}") if (p.parent / "eval" / "summary.json").is_file()]
    return max(done, key=lambda p: p.stat().st_mtime) if done else None


def _resumable_run(root: Path) -> Path | None:
    from plume_rl.runs import Checkpointer

    runs = [p for p in root.glob("*/config.yaml") if Checkpointer(p.parent).last_step() is not None]
    return max((p.parent for p in runs), key=lambda p: p.stat().st_mtime) if runs else None


def _train_trial(trial: Trial, sweep_dir: Path, threads: int) -> dict[str, Any]:
    """Runs one unfinished trial to its end and returns its figures; runs inside a Ray worker."""
    import torch

    from plume_rl.training.runner import train

    torch.set_num_threads(threads)
    root = sweep_dir / "runs" / trial.folder / f"seed{trial.seed}"
    t0 = time.perf_counter()
    resumable = _resumable_run(root)  # run_trials passes no finished trial
    if resumable is not None:
        run, _ = train(resume=resumable)
    else:
        run, _ = train(trial.recipe, list(trial.overrides), root=root)
    summary = json.loads((run / "eval" / "summary.json").read_text(encoding="utf-8"))["summary"]
    return {
        "success_rate": summary["success_rate"],
        "mean_steps": summary["mean_steps"],
        "run_dir": str(run),
        "trial_s": time.perf_counter() - t0,
    }


def _tune_trainable(config: dict[str, Any]) -> None:
    from ray import tune

    job = config["job"]
    trial = Trial(**{**job["trial"], "overrides": tuple(job["trial"]["overrides"])})
    tune.report(_train_trial(trial, Path(config["sweep_dir"]), int(config["threads"])))


def _trial_bundles(config: dict[str, Any], *, cpus: int) -> Any:
    """A trial's placement group: its training process, then one CPU for each Ray collector actor it starts."""
    from ray import tune

    return tune.PlacementGroupFactory([{"CPU": cpus}] + [{"CPU": 1}] * int(config["job"]["actors"]))


def _import_tune() -> Any:
    try:
        from ray import tune
    except ImportError as e:
        raise SweepError(f"sweeps run on Ray Tune, which is not installed ({e}): pip install 'plume-rl[scale]'") from e
    return tune


def _init_ray(address: str | None, num_cpus: int | None) -> bool:
    """Starts (or joins) Ray unless this process is already connected; ``True`` if it did."""
    import ray

    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True, "configure_logging": False}
    try:
        if address is None:
            ray.init(num_cpus=num_cpus or os.cpu_count() or 1, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise SweepError(f"--address {address!r}: Ray could not connect ({e})") from e
    return True


def _fit(tune: Any, pending: Sequence[Trial], out: Path, cpus_per_trial: int) -> Any:
    """One Ray Tune experiment over ``pending`` (``DIR/tune/attempt-<n>``); returns its ``ResultGrid``."""
    attempt = 1 + sum(1 for _ in (out / TUNE_DIR).glob("attempt-*")) if (out / TUNE_DIR).is_dir() else 1
    tuner = tune.Tuner(
        tune.with_resources(_tune_trainable, functools.partial(_trial_bundles, cpus=cpus_per_trial)),
        param_space={
            "sweep_dir": str(out),
            "threads": cpus_per_trial,
            "job": tune.grid_search([{"trial": asdict(t), "actors": ray_actors(t)} for t in pending]),
        },
        run_config=tune.RunConfig(
            name=f"attempt-{attempt}",
            storage_path=str(out / TUNE_DIR),
            failure_config=tune.FailureConfig(max_failures=0),
            verbose=0,
        ),
    )
    with contextlib.redirect_stdout(sys.stderr):  # Tune's progress is not the caller's output (a table, a report)
        return tuner.fit()


def run_trials(
    trials: Sequence[Trial],
    sweep_dir: str | os.PathLike,
    *,
    address: str | None = None,
    cpus_per_trial: int = 1,
    num_cpus: int | None = None,
) -> SweepOutcome:
    """Runs ``trials`` on Ray Tune; the finished ones (their run folders say so) are skipped.

    This is the one way plume-rl runs many trainings: ``plume-rl sweep``, ``plume-rl reproduce`` and the quality-bar
    benchmark all call it.

    Args:
        trials: The trials (:meth:`SweepSpec.trials`, or any list with distinct ``trial_id``).
        sweep_dir: The sweep folder (made if missing).
        address: A Ray cluster (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``); ``None`` starts Ray in this process.
        cpus_per_trial: CPUs Ray reserves for each trial, and its torch threads.
        num_cpus: CPUs of the local Ray instance (default: all); not with ``address``.

    Returns:
        The outcome; a failed trial is in ``failed`` and did not stop the others.
    """
    actors = max((ray_actors(t) for t in trials), default=0)
    check_resources(cpus_per_trial, address, num_cpus, actors=actors)
    ids = [t.trial_id for t in trials]
    if len(set(ids)) != len(ids):
        raise SweepError(f"two trials share an id: {sorted(i for i in set(ids) if ids.count(i) > 1)}")
    check_address(address)
    t0 = time.perf_counter()
    out = Path(sweep_dir).resolve()
    outcome = SweepOutcome(sweep_dir=out)
    pending = []
    for trial in trials:
        run = finished_run(out / "runs" / trial.folder / f"seed{trial.seed}")
        if run is not None:
            outcome.finished[trial.trial_id] = run
            outcome.skipped.append(trial.trial_id)
        else:
            pending.append(trial)
    if not pending:
        outcome.wall_s = time.perf_counter() - t0
        return outcome
    tune = _import_tune()
    started = _init_ray(address, num_cpus)
    try:
        grid = _fit(tune, pending, out, cpus_per_trial)
    finally:
        if started:  # a Ray instance (or connection) this call made is this call's to close
            import ray

            ray.shutdown()
    trial_s = 0.0
    for result in grid:
        trial_id = Trial(**{**result.config["job"]["trial"], "overrides": ()}).trial_id
        if result.error is not None:
            outcome.failed[trial_id] = f"{type(result.error).__name__}: {result.error}".strip()
        else:
            outcome.finished[trial_id] = Path(result.metrics["run_dir"])
            trial_s += float(result.metrics.get("trial_s", 0.0))
    outcome.wall_s = time.perf_counter() - t0
    ran = len(pending) - len(outcome.failed)
    if ran:
        # trials run side by side: the wall time they did not explain, shared out over them
        slots = max(1, min(len(pending), int((num_cpus or os.cpu_count() or 1) // (cpus_per_trial + actors))))
        outcome.overhead_s = max(0.0, outcome.wall_s - trial_s / slots) / ran
    return outcome


def run_sweep(
    spec: SweepSpec,
    sweep_dir: str | os.PathLike | None = None,
    *,
    resume: bool = False,
    address: str | None = None,
    cpus_per_trial: int = 1,
    num_cpus: int | None = None,
) -> tuple[SweepOutcome, dict[str, Path]]:
    """Checks a sweep, runs it (:func:`run_trials`) and writes its aggregated report into the sweep folder.

    Args:
        spec: The sweep (with ``resume``: the one saved in ``sweep_dir``).
        sweep_dir: The sweep folder: new (it must not exist, or be empty) or, with ``resume``, an earlier sweep's;
            ``None``: a new ``runs/sweeps/<recipe>`` (``-1``, ``-2``, ... if taken), made once everything is checked.
        resume: Continue the sweep saved in ``sweep_dir``.
        address: See :func:`run_trials`.
        cpus_per_trial: See :func:`run_trials`.
        num_cpus: See :func:`run_trials`.

    Returns:
        ``(outcome, report files)``; no report when no trial finished.

    Raises:
        SweepError: Before any trial starts, on a bad spec, address or folder.
    """
    from plume_rl.runs import create_run_dir
    from plume_rl.scaleout.aggregate import aggregate_runs, write_report

    if resume and sweep_dir is None:
        raise SweepError("--resume needs the sweep folder")
    out = None if sweep_dir is None else Path(sweep_dir)
    if resume:
        saved = SweepSpec.load(out)
        if saved != spec:
            raise SweepError(f"{out}: --resume continues the saved sweep; its spec differs from the one given")
    elif out is not None and out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SweepError(f"{out}: already exists and is not empty; give a new --out, or --resume {out}")
    spec.check()
    check_resources(cpus_per_trial, address, num_cpus, actors=max(ray_actors(t) for t in spec.trials()))
    check_address(address)
    if out is None:
        out = create_run_dir(Path(spec.recipe).stem, "runs/sweeps")
    if not resume:
        out.mkdir(parents=True, exist_ok=True)
        spec.save(out)
    outcome = run_trials(spec.trials(), out, address=address, cpus_per_trial=cpus_per_trial, num_cpus=num_cpus)
    _write_failures(out, outcome)
    if not outcome.finished:
        return outcome, {}
    labels = {run: t.config for t in spec.trials() if (run := outcome.finished.get(t.trial_id)) is not None}
    return outcome, write_report(aggregate_runs(list(outcome.finished.values()), labels=labels), out)


def _write_failures(out: Path, outcome: SweepOutcome) -> None:
    from plume_rl.files import atomic_write_text

    path = out / "failures.json"
    if outcome.failed or path.exists():
        atomic_write_text(path, json.dumps(outcome.failed, indent=1) + "\n")
