"""The one episode loop of plume-rl, and the quick episode runner built on it.

:func:`rollout_steps` steps a policy in a batched env: with ``auto_reset`` every row runs episodes back to back
(``env.step_and_maybe_reset``, partial resets), which :func:`run_episodes` and the demonstrations use; without it
the env is stepped until the caller stops (the evaluation's waves, :class:`~plume_rl.evaluation.protocol.Evaluation`).
:func:`finished_rows` names the episodes that ended on a step.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.progress import progress_bar

__all__ = ["EpisodeRecord", "Policy", "finished_rows", "rollout_steps", "run_episodes"]

#: A policy as the loop calls it: takes the env's tensordict and returns it with ``action`` set.
Policy = Callable[[TensorDictBase], TensorDictBase]

_NAN = float("nan")


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode.

    Attributes:
        outcome: ``found``, ``lost``, ``out`` or ``timeout``.
        steps: Steps taken.
        reward: Undiscounted return.
        index: Episode index ``wave · B + row`` (-1 when not run by :func:`evaluate`).
        wave: Wave the episode ran in.
        row: Batch row it ran in.
        path_length: Length of the vehicle's path, the sum of the distances between successive positions (m).
        straight_distance: Distance from the start to the true source (m).
        path_efficiency: ``straight_distance / path_length`` for found episodes, NaN otherwise. It can exceed 1 by
            up to ``success_radius / path_length``, since an episode ends within ``success_radius`` of the source.
        time_to_source: ``steps · dt`` for found episodes, NaN otherwise (s).
        source_x: True source x (m).
        source_y: True source y (m).
        start_x: Start x (m).
        start_y: Start y (m).
    """

    outcome: str
    steps: int
    reward: float
    index: int = -1
    wave: int = -1
    row: int = -1
    path_length: float = _NAN
    straight_distance: float = _NAN
    path_efficiency: float = _NAN
    time_to_source: float = _NAN
    source_x: float = _NAN
    source_y: float = _NAN
    start_x: float = _NAN
    start_y: float = _NAN


def rollout_steps(
    env: EnvBase, policy: Policy, td: TensorDictBase, *, limit: int, auto_reset: bool = True
) -> Iterator[TensorDictBase]:
    """Steps ``policy`` in ``env`` from the observations ``td``, yielding each step's tensordict.

    Each yielded tensordict holds the step's inputs (observations and ``action``) and its ``next`` entry. The
    caller reads it and breaks out of the loop when it has what it needs; the loop ends after ``limit`` steps, so a
    ``for ... else`` in the caller handles episodes that never finish.

    Args:
        env: A batched env (base or transformed).
        policy: Called on the observations before every step.
        td: The observations to start from (``env.reset()``'s result).
        limit: Steps after which the loop ends.
        auto_reset: Reset the rows whose episode ended (``env.step_and_maybe_reset``: every row runs episodes back to
            back); else every row keeps stepping (``env.step`` and ``step_mdp``), finished or not.

    Yields:
        The tensordict of each step, in order.
    """
    for _ in range(limit):
        td = policy(td)
        if auto_reset:
            td, nxt = env.step_and_maybe_reset(td)
            yield td
            td = nxt
        else:
            td = env.step(td)
            yield td
            td = step_mdp(td)


def finished_rows(td: TensorDictBase, rows: torch.Tensor | None = None) -> list[tuple[int, str]]:
    """The rows whose episode ended on the step ``td``, in row order, with their outcome's name.

    Args:
        td: A step's tensordict with ``("next", "done")`` and ``("next", "outcome")``.
        rows: If given, a ``(B,)`` mask of the rows to consider (the others are ignored).

    Returns:
        ``(row, outcome)`` pairs; ``outcome`` is ``found``, ``lost``, ``out`` or ``timeout``.
    """
    b = td.batch_size[0]
    done = td.get(("next", "done")).reshape(b)
    if rows is not None:
        done = done & rows
    if not bool(done.any()):
        return []
    outcome = td.get(("next", "outcome")).reshape(b)
    return [(i, OUTCOMES[int(outcome[i])]) for i in done.nonzero().flatten().tolist()]


@torch.no_grad()
def run_episodes(env: EnvBase, policy: Policy, episodes: int, *, max_steps: int | None = None) -> list[EpisodeRecord]:
    """Runs ``policy`` in the batched ``env`` until ``episodes`` episodes have finished.

    Every row of the batch runs episodes back to back (partial resets); the first ``episodes`` to finish are
    returned, in the order they finished (rows finishing on the same step in row order). This is the quick runner of
    ``plume-rl run``; the evaluation protocol, with fixed episodes, is :func:`~plume_rl.evaluation.evaluate`.

    Args:
        env: A plume-tracing env (base or transformed).
        policy: A callable taking and returning the env's tensordict (e.g. a TensorDict module).
        episodes: Number of episodes to collect.
        max_steps: Safety cap on env steps (default: enough for every row to finish ``episodes`` episodes).

    Returns:
        The finished episodes (``outcome``, ``steps``, ``reward``, ``row`` and ``time_to_source`` filled in).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    b = env.batch_size[0]
    dt = env.scenario.dt
    limit = max_steps or (episodes // b + 2) * env.scenario.max_steps + 1
    ret = torch.zeros(b, device="cpu")  # per-row tallies on the host, whatever the env's device
    steps = torch.zeros(b, dtype=torch.long, device="cpu")
    out: list[EpisodeRecord] = []
    with progress_bar(episodes, unit="episode", desc="episodes") as bar:
        for td in rollout_steps(env, policy, env.reset(), limit=limit):
            ret += td.get(("next", "reward")).reshape(b).cpu()
            steps += 1
            ended = finished_rows(td)
            if ended:
                for i, o in ended:
                    n = int(steps[i])
                    t = n * dt if o == "found" else _NAN
                    out.append(EpisodeRecord(o, n, float(ret[i]), row=i, time_to_source=t))
                bar.update(min(len(ended), episodes - bar.n))
                done = td.get(("next", "done")).reshape(b).cpu()
                ret[done] = 0.0
                steps[done] = 0
                if len(out) >= episodes:
                    return out[:episodes]
    raise RuntimeError(f"only {len(out)} of {episodes} episodes finished within {limit} steps")
