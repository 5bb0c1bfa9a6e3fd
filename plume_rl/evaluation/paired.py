"""Two policies on the same episodes, compared episode by episode.

The protocol runs every policy on the same fixed episodes (``docs/evaluation.md``), so two success rates are paired
counts, not independent samples: what tells them apart is the episodes that one policy found and the other did not.
:func:`paired_comparison` counts those, gives McNemar's exact test on them (McNemar 1947; the two-sided binomial
test of the discordant episodes against 1/2), and the paired difference of the steps with its 95 % interval.
:func:`paired_table` writes that as Markdown, each policy against the first, as ``plume-rl evaluate`` prints it
below its table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from plume_rl.evaluation.metrics import _Z95
from plume_rl.evaluation.report import EvaluationReport
from plume_rl.evaluation.rollout import EpisodeRecord

__all__ = ["discordant_episodes", "mcnemar_exact_p", "paired_comparison", "paired_table"]

#: What must agree for two records to be the same episode.
_SAME_EPISODE = ("index", "start_x", "start_y", "source_x", "source_y")


def _same(u: float, v: float) -> bool:
    return u == v or (math.isnan(u) and math.isnan(v))


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """McNemar's exact two-sided p-value: ``min(1, 2 P(X <= min(only_a, only_b)))``, ``X ~ Bin(only_a + only_b, 1/2)``.

    Args:
        only_a: Episodes that the first policy found and the second did not.
        only_b: Episodes that the second found and the first did not.

    Returns:
        The p-value; 1 when no episode tells the policies apart.
    """
    if only_a < 0 or only_b < 0:
        raise ValueError(f"the discordant counts must be >= 0, got {only_a} and {only_b}")
    n = only_a + only_b
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1))
    return min(1.0, 2 * tail / 2**n)


def _check_same_episodes(a: Sequence[EpisodeRecord], b: Sequence[EpisodeRecord]) -> None:
    if len(a) != len(b) or not a:
        raise ValueError(
            f"a paired comparison needs the same episodes, got {len(a)} and {len(b)} episodes (and at least one)"
        )
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        differ = [k for k in _SAME_EPISODE if not _same(getattr(x, k), getattr(y, k))]
        if differ:
            raise ValueError(
                f"episode {i} is not the same episode in both evaluations ({', '.join(differ)} differ: "
                f"{[getattr(x, k) for k in differ]} against {[getattr(y, k) for k in differ]}); evaluate both with "
                "the same scenario, evaluation seed, episodes and vehicles per wave"
            )


def discordant_episodes(a: Sequence[EpisodeRecord], b: Sequence[EpisodeRecord]) -> tuple[list[int], list[int]]:
    """The episodes that tell two policies apart: those only ``a`` found, and those only ``b`` found.

    ``plume-rl record POLICY --episode-ids I,J,... --num-envs B`` records them for the rerun viewer, ``B`` being the
    vehicles per wave of the evaluations.

    Args:
        a: The first policy's episodes, in episode order.
        b: The second policy's, on the same episodes.

    Returns:
        The two lists of episode indices (``EpisodeRecord.index``), in increasing order.

    Raises:
        ValueError: As :func:`paired_comparison`, for records of other episodes.
    """
    _check_same_episodes(a, b)
    only_a = [x.index for x, y in zip(a, b, strict=True) if x.outcome == "found" and y.outcome != "found"]
    only_b = [x.index for x, y in zip(a, b, strict=True) if y.outcome == "found" and x.outcome != "found"]
    return only_a, only_b


def _indices(ids: list[int], most: int = 12) -> str:
    text = ", ".join(str(i) for i in ids[:most])
    return "/" if not ids else text + (f", … ({len(ids)} in all)" if len(ids) > most else "")


def paired_comparison(a: Sequence[EpisodeRecord], b: Sequence[EpisodeRecord]) -> dict[str, float]:
    """Policy ``a`` against policy ``b`` on the same episodes.

    Keys: ``episodes``; ``found_both``, ``found_only_a``, ``found_only_b`` (counts); ``success_difference``
    (``a − b``, a fraction); ``mcnemar_p`` (:func:`mcnemar_exact_p`); ``steps_difference`` (the mean over every
    episode of ``a``'s steps less ``b``'s) with ``steps_difference_ci_low`` / ``_high`` (95 %, normal, from the
    paired differences' standard error); ``steps_difference_found_both`` (the same mean over the episodes both found;
    NaN if none).

    Args:
        a: The first policy's episodes, in episode order (an :class:`~plume_rl.evaluation.report.EvaluationReport`'s
            ``records``).
        b: The second policy's, on the same episodes.

    Returns:
        The figures, all as floats.

    Raises:
        ValueError: If the two lists differ in length or in an episode (its index, start or source), naming the first
            such episode: the evaluations did not run on the same episodes.
    """
    ids_a, ids_b = discordant_episodes(a, b)  # which also checks that they are the same episodes
    only_a, only_b = len(ids_a), len(ids_b)
    n = len(a)
    d = [float(x.steps - y.steps) for x, y in zip(a, b, strict=True)]
    mean = math.fsum(d) / n
    se = math.sqrt(math.fsum((v - mean) ** 2 for v in d) / (n - 1) / n) if n > 1 else math.nan
    both = [v for v, x, y in zip(d, a, b, strict=True) if x.outcome == "found" and y.outcome == "found"]
    return {
        "episodes": float(n),
        "found_both": float(len(both)),
        "found_only_a": float(only_a),
        "found_only_b": float(only_b),
        "success_difference": (only_a - only_b) / n,
        "mcnemar_p": mcnemar_exact_p(only_a, only_b),
        "steps_difference": mean,
        "steps_difference_ci_low": mean - _Z95 * se,
        "steps_difference_ci_high": mean + _Z95 * se,
        "steps_difference_found_both": math.fsum(both) / len(both) if both else math.nan,
    }


def paired_table(reports: Sequence[EvaluationReport]) -> str:
    """Each report after the first against the first, as a Markdown table (one column per later report).

    Besides the figures of :func:`paired_comparison`, it lists the episodes found by only one of the two
    (:func:`discordant_episodes`; the first 12 of each), for ``plume-rl record --episode-ids``.

    Args:
        reports: Two or more reports of the same episodes.

    Returns:
        The table, one line per row, ending with a newline.

    Raises:
        ValueError: With fewer than two reports, or reports of other episodes (:func:`paired_comparison`).
    """
    if len(reports) < 2:
        raise ValueError(f"paired_table needs at least two reports, got {len(reports)}")
    first = reports[0].policy.replace("|", "\\|")
    cols = [
        {**paired_comparison(r.records, reports[0].records), "ids": discordant_episodes(r.records, reports[0].records)}
        for r in reports[1:]
    ]
    rows = [
        (f"Found only by it / only by {first}", lambda c: f"{int(c['found_only_a'])} / {int(c['found_only_b'])}"),
        ("Episodes found only by it", lambda c: _indices(c["ids"][0])),
        (f"Episodes found only by {first}", lambda c: _indices(c["ids"][1])),
        ("Success difference (points)", lambda c: f"{100 * c['success_difference']:+.1f}"),
        ("McNemar exact p", lambda c: f"{c['mcnemar_p']:.3g}"),
        (
            "Mean steps difference [95% CI]",
            lambda c: (
                f"{c['steps_difference']:+.2f} [{c['steps_difference_ci_low']:+.2f}, "
                f"{c['steps_difference_ci_high']:+.2f}]"
            ),
        ),
        (
            "Steps difference, episodes both found",
            lambda c: "/" if math.isnan(v := c["steps_difference_found_both"]) else f"{v:+.2f}",
        ),
    ]
    names = [r.policy.replace("|", "\\|") for r in reports[1:]]
    lines = [f"| against {first} | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    lines += [f"| {label} | " + " | ".join(fmt(c) for c in cols) + " |" for label, fmt in rows]
    return "\n".join(lines) + "\n"
