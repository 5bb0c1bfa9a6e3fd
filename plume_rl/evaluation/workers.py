"""Worker processes for the evaluation's waves (``workers`` in :func:`~plume_rl.evaluation.protocol.evaluate`).

An evaluation's waves are independent: wave ``w`` reseeds the env with its own seed and fully resets it, so it gives
the same episodes whichever process runs it, and in whatever order. A wave is small batched work (64-100 vehicles)
whose time goes to many small tensor operations, which a second thread does not speed up (``plume-rl evaluate`` on
one and two threads: 19.1 and 19.5 s for 256 episodes), while a second process on the other core does.

The pool is the standard library's :class:`~concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start
method (a fork of a process whose OpenMP threads have run can hang), each worker on one thread. It is made on first
use and kept for the process's later evaluations (a training run's validations), since starting a worker costs
~6 s of imports; a call with another worker count replaces it. On POSIX a worker whose caller is gone (killed, even
by SIGKILL, which runs no clean-up) exits within a second. Spawned workers import the caller's ``__main__``
module as ``__mp_main__``: a script that evaluates with workers needs the usual ``if __name__ == "__main__":``
guard.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor

import torch

from plume_rl.config import check

__all__ = ["shutdown_pool", "wave_pool"]

_POOL: dict[int, ProcessPoolExecutor] = {}


def _start_worker(parent: int) -> None:
    """A worker's start: one thread, and an exit of its own once ``parent`` is gone (even killed by SIGKILL)."""
    torch.set_num_threads(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)  # the caller is gone: nobody will read this worker's results

    threading.Thread(target=watch, name="plume-rl-parent-watch", daemon=True).start()


def wave_pool(workers: int) -> ProcessPoolExecutor:
    """The process pool of ``workers`` one-thread processes, made on first use and then kept.

    Args:
        workers: Worker processes (>= 2).
    """
    check("workers", workers, ge=2, integer=True)
    pool = _POOL.get(workers)
    if pool is None:
        shutdown_pool()
        pool = ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_worker,
            initargs=(os.getpid(),),
        )
        _POOL[workers] = pool
    return pool


def shutdown_pool() -> None:
    """Stops the kept pool's processes, if any (the next :func:`wave_pool` starts new ones)."""
    while _POOL:
        _, pool = _POOL.popitem()
        pool.shutdown(wait=True, cancel_futures=True)
