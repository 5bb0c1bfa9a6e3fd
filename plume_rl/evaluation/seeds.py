"""Evaluation seeds, disjoint from every training seed.

Wave ``w`` of an evaluation with seed ``s`` resets the env with :func:`evaluation_seed` ``(s, w) = 2**40 + s·2**20 +
w``; training recipes take seeds below ``2**40`` (:func:`check_training_seed`).
"""

from __future__ import annotations

from plume_rl.config import check

__all__ = ["EVAL_SEED_OFFSET", "check_training_seed", "evaluation_seed"]

#: Every evaluation seed is at least this; training seeds are below it.
EVAL_SEED_OFFSET: int = 1 << 40
#: Evaluation seeds ``s`` and waves ``w`` are both below this.
_SEED_LIMIT: int = 1 << 20


def evaluation_seed(seed: int, wave: int) -> int:
    """The env seed of wave ``wave`` of an evaluation with seed ``seed``: ``2**40 + seed·2**20 + wave``.

    Args:
        seed: The evaluation seed, ``0 <= seed < 2**20``.
        wave: The wave index, ``0 <= wave < 2**20``.

    Returns:
        A seed ``>= EVAL_SEED_OFFSET``, distinct for every ``(seed, wave)``.

    Raises:
        ValueError: If ``seed`` or ``wave`` is out of range.
    """
    check("evaluation seed", seed, ge=0, lt=_SEED_LIMIT, integer=True)
    check("evaluation wave", wave, ge=0, lt=_SEED_LIMIT, integer=True)
    return EVAL_SEED_OFFSET + (seed << 20) + wave


def check_training_seed(seed: int) -> int:
    """Checks that a training seed cannot collide with an evaluation seed.

    Args:
        seed: An env seed a training recipe will use.

    Returns:
        ``seed``.

    Raises:
        ValueError: If ``seed`` is not an integer in ``[0, EVAL_SEED_OFFSET)``.
    """
    check(
        "training seed",
        seed,
        ge=0,
        lt=EVAL_SEED_OFFSET,
        integer=True,
        note="(seeds from 2**40 on are reserved for evaluation)",
    )
    return seed
