"""Running a policy for a number of episodes and summarising their outcomes."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import torch
from torchrl.envs import EnvBase

from plume_rl.envs.plume_tracing import OUTCOMES

__all__ = ["EpisodeRecord", "run_episodes", "summarize"]


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode.

    Attributes:
        outcome: ``found``, ``lost``, ``out`` or ``timeout``.
        steps: Steps taken.
        reward: Undiscounted return.
    """

    outcome: str
    steps: int
    reward: float


@torch.no_grad()
def run_episodes(env: EnvBase, policy, episodes: int, *, max_steps: int | None = None) -> list[EpisodeRecord]:
    """Runs ``policy`` in the batched ``env`` until ``episodes`` episodes have finished.

    Every row of the batch runs episodes back to back (partial resets); the first ``episodes`` to finish are
    returned, in the order they finished (rows finishing on the same step in row order).

    Args:
        env: A plume-tracing env (base or transformed).
        policy: A callable taking and returning the env's tensordict (e.g. a TensorDict module).
        episodes: Number of episodes to collect.
        max_steps: Safety cap on env steps (default: enough for every row to finish ``episodes`` episodes).

    Returns:
        The finished episodes.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    b = env.batch_size[0]
    limit = max_steps or (episodes // b + 2) * env.scenario.max_steps + 1
    td = env.reset()
    ret = torch.zeros(b)
    steps = torch.zeros(b, dtype=torch.long)
    out: list[EpisodeRecord] = []
    for _ in range(limit):
        td = policy(td)
        td, nxt = env.step_and_maybe_reset(td)
        ret += td.get(("next", "reward")).reshape(b).cpu()
        steps += 1
        done = td.get(("next", "done")).reshape(b).cpu()
        if done.any():
            outcome = td.get(("next", "outcome")).reshape(b).cpu()
            for i in done.nonzero().flatten().tolist():
                out.append(EpisodeRecord(OUTCOMES[int(outcome[i])], int(steps[i]), float(ret[i])))
            ret[done] = 0.0
            steps[done] = 0
            if len(out) >= episodes:
                return out[:episodes]
        td = nxt
    raise RuntimeError(f"only {len(out)} of {episodes} episodes finished within {limit} steps")


def summarize(records: list[EpisodeRecord]) -> dict[str, float]:
    """Success rate, outcome fractions, mean steps and mean return of a list of episodes."""
    n = len(records)
    counts = Counter(r.outcome for r in records)
    found = [r for r in records if r.outcome == "found"]
    summary: dict[str, float] = {"episodes": float(n), "success_rate": counts["found"] / n}
    for o in OUTCOMES[1:]:
        summary[f"frac_{o}"] = counts[o] / n
    summary["mean_steps"] = sum(r.steps for r in records) / n
    summary["mean_reward"] = sum(r.reward for r in records) / n
    summary["mean_steps_found"] = sum(r.steps for r in found) / len(found) if found else float("nan")
    return summary
