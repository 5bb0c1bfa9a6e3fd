"""The final policy of every recipe: validation, the best actors kept (``eval.keep_best``), finalists, the save.

Like :mod:`plume_rl.training.blocks`, each block takes plain values, never the recipe's config object.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from plume_rl.evaluation import EvaluationReport, binomial_standard_error, evaluate, write_report
from plume_rl.policies.policy_file import save_policy
from plume_rl.policies.registry import PolicySpec
from plume_rl.training.sections import FINALIST_RULES
from plume_rl.transforms import stack_kwargs

__all__ = [
    "BestByValidation",
    "WeightAverage",
    "final_actors",
    "save_and_evaluate",
    "set_aside_finals",
    "validation_success",
    "validation_summary",
]


def validation_summary(
    actor: torch.nn.Module,
    *,
    history: int,
    window: int,
    scenario: str,
    episodes: int,
    seed: int,
    num_envs: int,
    device: str = "cpu",
    overrides: Mapping[str, Any] | None = None,
    extra_features: tuple[str, ...] = (),
    workers: int = 1,
) -> dict[str, float]:
    """The evaluation summary of ``actor`` (deterministic) on ``episodes`` evaluation episodes of ``seed``.

    Recipes call it on the validation seeds, never on the test seed, so that choosing a policy by it does not look at
    the test episodes. ``workers`` processes run the waves (:func:`plume_rl.evaluation.evaluate`).

    Returns:
        :func:`plume_rl.evaluation.summarize`'s figures (``success_rate``, ``mean_steps``, ...).
    """
    spec = PolicySpec("interim", stack_kwargs(history, window, extra_features), lambda _env: actor)
    report = evaluate(
        spec,
        scenario,
        episodes=episodes,
        seed=seed,
        num_envs=num_envs,
        device=device,
        overrides=dict(overrides or {}),
        workers=workers,
    )
    return dict(report.summary)


def validation_success(actor: torch.nn.Module, **validation: Any) -> float:
    """The success rate of :func:`validation_summary` (the same keyword arguments)."""
    return float(validation_summary(actor, **validation)["success_rate"])


class BestByValidation(torch.nn.Module):
    """Scores actors on validation episodes and keeps copies of the best ones so far (``eval.keep_best``).

    It keeps the ``finalists`` best actors by validation success (ties go to the later actor, which displaces the
    earliest of the tied ones). :meth:`final_choice` scores them again on fresh episodes and makes the best of those
    :attr:`best`: with every good candidate at 98.5-99 % on 200 episodes (about one point of binomial noise), the
    first validation alone cannot tell them apart. It is a module: its ``state_dict`` (the kept actors and their
    scores) goes into the checkpoint. The keyword arguments are those of :func:`validation_success`.

    Args:
        actor: The actor being trained (copied, never trained here).
        finalists: Actors kept (``>= 1``).
        **validation: The validation episodes, as :func:`validation_success` takes them.
    """

    def __init__(self, actor: torch.nn.Module, *, finalists: int = 1, **validation: Any) -> None:
        super().__init__()
        if finalists < 1:
            raise ValueError(f"finalists must be >= 1, got {finalists}")
        self.kept = torch.nn.ModuleList(copy.deepcopy(actor).requires_grad_(False) for _ in range(finalists))
        # bookkeeping on the CPU whatever the actor's device
        self.register_buffer("scores", torch.full((finalists,), -1.0, dtype=torch.float64, device="cpu"))
        self.register_buffer("order", torch.full((finalists,), -1, dtype=torch.int64, device="cpu"))  # -1: empty
        self.register_buffer("chosen", torch.tensor(-1, device="cpu"))  # set by final_choice
        self.register_buffer("sources", torch.zeros((finalists,), dtype=torch.int64, device="cpu"))  # SOURCES
        self._validation = validation
        self._register_load_state_dict_pre_hook(self._from_single_best)

    #: What a kept actor is: the trained actor itself, or its :class:`WeightAverage`.
    SOURCES: tuple[str, ...] = ("actor", "average")

    def _from_single_best(self, state: dict, prefix: str, *_: Any) -> None:
        """Reads older keeper checkpoints (``--resume``): before finalists, and before :attr:`sources`.

        Before finalists the state was the best actor (``best.*``) and its ``score``: they go into slot 0. Before
        :attr:`sources`, every kept actor was the trained actor.
        """
        state.setdefault(f"{prefix}sources", torch.zeros_like(self.sources))
        if f"{prefix}score" not in state:
            return
        score = float(state.pop(f"{prefix}score"))
        for key in [k for k in state if k.startswith(f"{prefix}best.")]:
            state[f"{prefix}kept.0.{key[len(prefix) + 5 :]}"] = state.pop(key)
        for i in range(1, len(self.kept)):  # the other slots stay empty
            for name, value in self.kept[i].state_dict().items():
                state[f"{prefix}kept.{i}.{name}"] = value
        scores, order = torch.full_like(self.scores, -1.0), torch.full_like(self.order, -1)
        scores[0], order[0] = score, 0 if score >= 0 else -1
        state.update(
            {f"{prefix}scores": scores, f"{prefix}order": order, f"{prefix}chosen": self.chosen.new_tensor(-1)}
        )

    def _ranking(self) -> list[tuple[float, int]]:
        """``(validation score, arrival)`` of every slot; an empty slot ranks ``(-1, -1)``, below any actor."""
        return [(float(s), int(o)) for s, o in zip(self.scores, self.order, strict=True)]

    def _best_index(self) -> int:
        """The kept slot with the best validation score (ties: the later arrival); a chosen finalist wins."""
        if int(self.chosen) >= 0:
            return int(self.chosen)
        keys = self._ranking()
        return max(range(len(keys)), key=keys.__getitem__)

    @property
    def best(self) -> torch.nn.Module:
        """The best actor so far (a copy, never trained)."""
        return self.kept[self._best_index()]

    @property
    def best_success(self) -> float | None:
        """The (first) validation success of :attr:`best`, ``None`` before the first evaluation."""
        score = round(float(self.scores[self._best_index()]), 6)
        return score if score >= 0 else None

    def forward(self, actor: torch.nn.Module, source: str = "actor") -> float:
        """The success rate of ``actor`` on the validation episodes; keeps ``actor`` if it is among the best.

        ``source`` (one of :attr:`SOURCES`) is recorded with a kept actor and reported by :meth:`final_choice`.
        """
        if source not in self.SOURCES:
            raise ValueError(f"source must be one of {self.SOURCES}, got {source!r}")
        kind = self.SOURCES.index(source)
        success = validation_success(actor, **self._validation)
        keys = self._ranking()
        slot = min(range(len(keys)), key=keys.__getitem__)  # an empty slot, else the worst (ties: the earliest)
        if success >= keys[slot][0]:
            self.kept[slot].load_state_dict(actor.state_dict())
            self.scores[slot] = success
            self.order[slot] = int(self.order.max()) + 1
            self.sources[slot] = kind
            self.chosen.fill_(-1)
        return success

    def final_choice(self, rule: str = "success", **episodes: Any) -> list[dict[str, float]]:
        """Scores every kept actor on other episodes and makes the best of them by ``rule`` :attr:`best`.

        With every good candidate a few failures short of 100 % on 1,000 episodes, their success rates differ by
        about their noise (one binomial standard error is ~0.2 points at 99.5 %), while their mean steps, an average
        over every episode, tell them apart steadily; ``one_se`` chooses by the steps among those the success cannot
        separate.

        Args:
            rule: One of :data:`~plume_rl.training.sections.FINALIST_RULES`: ``success`` (ties: the better first
                score, then the later actor) or ``one_se`` (within one binomial standard error of the best success,
                the fewest mean steps).
            **episodes: What differs from the first validation (``episodes``, ``seed``), as
                :func:`validation_summary` takes it.

        Returns:
            One row per kept actor, in order of arrival: ``validation`` and ``finalist`` success rates, the
            finalist episodes' ``finalist_steps`` (mean steps), ``source``.
        """
        if rule not in FINALIST_RULES:
            raise ValueError(f"rule must be one of {FINALIST_RULES}, got {rule!r}")
        filled = sorted((int(o), i) for i, o in enumerate(self.order) if int(o) >= 0)
        rows, keys, steps = [], {}, {}
        for _, i in filled:
            summary = validation_summary(self.kept[i], **{**self._validation, **episodes})
            second, steps[i] = float(summary["success_rate"]), float(summary["mean_steps"])
            rows.append(
                {
                    "validation": round(float(self.scores[i]), 6),
                    "finalist": second,
                    "finalist_steps": round(steps[i], 3),
                    "source": self.SOURCES[int(self.sources[i])],
                }
            )
            keys[i] = (second, float(self.scores[i]), int(self.order[i]))
        if keys and rule == "one_se":
            best = max(k[0] for k in keys.values())
            n = int(episodes.get("episodes", self._validation["episodes"]))
            band = best - binomial_standard_error(round(best * n), n) - 1e-9
            near = [i for i in keys if keys[i][0] >= band]
            fewest = min(steps[i] for i in near)
            keys = {i: keys[i] for i in near if math.isclose(steps[i], fewest, rel_tol=0.0, abs_tol=1e-9)}
        if keys:
            self.chosen.fill_(max(keys, key=keys.__getitem__))
        return rows


class WeightAverage(torch.nn.Module):
    """An exponential moving average of a network's weights: a candidate policy of its own (``eval.average_decay``).

    ``θ̄ ← d · θ̄ + (1 − d) · θ`` after every update, over ``1 / (1 − d)`` updates. Averaged weights along a training
    run can be better and steadier than the last ones (stochastic weight averaging, which Nikishin et al. 2018 applied
    to A2C and DDPG); the recipes score the average beside the trained actor at every validation, as a keeper
    candidate. It is a module: the average goes into the checkpoint.

    Args:
        net: The network being trained (its weights are read, never changed).
        decay: ``d``, in ``(0, 1)``.
    """

    def __init__(self, net: torch.nn.Module, decay: float) -> None:
        super().__init__()
        if not 0 < decay < 1:
            raise ValueError(f"decay must lie in (0, 1), got {decay}")
        self.decay = float(decay)
        self.average = copy.deepcopy(net).requires_grad_(False)
        self._net = [net]  # not a submodule: neither its parameters nor its state belong to the average
        # walked once: every update lerps these lists and copies these buffers
        self._averaged, self._current = list(self.average.parameters()), list(net.parameters())
        self._buffer_pairs = list(zip(self.average.buffers(), net.buffers(), strict=True))

    @torch.no_grad()
    def restart(self) -> None:
        """Sets the average to the network's current weights (e.g. the cloned actor, when RL starts)."""
        self.average.load_state_dict(self._net[0].state_dict())

    @torch.no_grad()
    def update(self) -> None:
        """One step of the average towards the network's current weights (buffers are copied)."""
        torch._foreach_lerp_(self._averaged, self._current, 1.0 - self.decay)
        for mine, theirs in self._buffer_pairs:
            mine.copy_(theirs)


def final_actors(
    keeper: BestByValidation,
    actor: torch.nn.Module,
    *,
    keep_best: bool,
    finalist_episodes: int,
    finalist_seed: int,
    finalist_rule: str = "success",
) -> tuple[dict[str, torch.nn.Module], dict[str, Any]]:
    """The actors a run saves, ``policy.pt`` first, and how ``policy.pt`` was chosen.

    Without ``keep_best`` (or without any validation) ``policy.pt`` is the last actor. With it, ``policy.pt`` is the
    keeper's best and the last actor is ``policy-last.pt``; a keeper with several finalists first scores them all on
    ``finalist_episodes`` episodes of ``finalist_seed`` and picks one by ``finalist_rule``
    (:meth:`BestByValidation.final_choice`).

    Returns:
        ``(finals, selection)``: file name → actor, and ``selected`` / ``validation_success_rate`` /
        ``finalists`` (one row per kept actor, when there were several) for the policy file's metadata.
    """
    if not keep_best or keeper.best_success is None:
        return {"policy.pt": actor}, {"selected": "last", "validation_success_rate": None}
    selection: dict[str, Any] = {"selected": "best validation"}
    if len(keeper.kept) > 1:
        selection["finalists"] = keeper.final_choice(finalist_rule, episodes=finalist_episodes, seed=finalist_seed)
        selection["selected"] = "best finalist"
        selection["finalist_rule"] = finalist_rule
    selection["validation_success_rate"] = keeper.best_success
    return {"policy.pt": keeper.best, "policy-last.pt": actor}, selection


def set_aside_finals(run_dir: Path, frames: int) -> None:
    """On resume: moves an earlier finish's ``policy*.pt``, ``eval/`` and ``training.json`` to ``*-step-<frames>``.

    Nothing is overwritten; the resumed run then writes its own final files beside them.
    """
    from plume_rl.training.runner import TRAINING_FILE

    for old in sorted(run_dir.glob("policy*.pt")) + [run_dir / "eval", run_dir / TRAINING_FILE]:
        if old.exists():
            aside = old.with_name(f"{old.stem}-step-{frames}{old.suffix}")
            if aside.exists():
                raise FileExistsError(f"{aside} exists; refusing to overwrite it")
            os.replace(old, aside)


def save_and_evaluate(
    run_dir: Path,
    finals: Mapping[str, torch.nn.Module],
    *,
    builder: str,
    builder_kwargs: Mapping[str, Any],
    history: int,
    window: int,
    extra_features: tuple[str, ...] = (),
    metadata: Mapping[str, Mapping[str, Any]],
    scenario: str,
    episodes: int,
    seed: int,
    num_envs: int,
    device: str = "cpu",
    overrides: Mapping[str, Any] | None = None,
    workers: int = 1,
) -> EvaluationReport:
    """Saves each final actor as a policy file (never over an existing one), then scores ``policy.pt``.

    Args:
        run_dir: The run folder.
        finals: File name (``policy.pt`` first) → actor.
        builder: The actor's factory, ``module:function`` (see :func:`plume_rl.policies.policy_file.save_policy`).
        builder_kwargs: Its arguments.
        history: The observation stack the actor reads.
        window: The course window of that stack.
        extra_features: The stack's extra observation features.
        metadata: File name → metadata recorded in that policy file.
        scenario: The evaluation scenario.
        episodes: Evaluation episodes (the protocol's test episodes of ``seed``).
        seed: Evaluation seed.
        num_envs: Vehicles per evaluation wave.
        device: Torch device of the evaluation.
        overrides: Scenario overrides (the training env's, without training-only rewards).
        workers: Processes that run the evaluation's waves (:func:`plume_rl.evaluation.evaluate`).

    Returns:
        The :class:`~plume_rl.evaluation.EvaluationReport` of ``policy.pt``, also written to ``run_dir/eval``.
    """
    kwargs = {k: list(v) if isinstance(v, tuple) else v for k, v in builder_kwargs.items()}
    for file_name, actor in finals.items():
        if not (run_dir / file_name).exists():
            save_policy(
                run_dir / file_name,
                actor,
                builder=builder,
                builder_kwargs=kwargs,
                transforms=stack_kwargs(history, window, extra_features),
                metadata=dict(metadata.get(file_name, {})),
            )
    report = evaluate(
        str(run_dir / "policy.pt"),
        scenario,
        episodes=episodes,
        seed=seed,
        num_envs=num_envs,
        device=device,
        overrides=dict(overrides or {}),
        workers=workers,
    )
    if not (run_dir / "eval").exists():
        write_report(report, run_dir / "eval")
    return report
