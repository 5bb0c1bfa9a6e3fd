"""What a sweep runs: a recipe, its overrides, a seed range and a grid of values, as a list of trials.

Everything is checked here, before any trial starts: the seed range, the grid's ``key=v1,v2`` items, and every
configuration the grid makes (each one loaded with :func:`plume_rl.training.recipe.load_recipe`, so that an unknown
key or a bad value is an error naming it). The spec is saved as ``sweep.json`` in the sweep folder, which is what
``plume-rl sweep --resume DIR`` reads back.
"""

from __future__ import annotations

import itertools
import json
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from plume_rl.config import ConfigError
from plume_rl.files import safe_name

if TYPE_CHECKING:
    from plume_rl.training.recipe import RecipeConfig

__all__ = [
    "SPEC_FILE",
    "SweepError",
    "SweepSpec",
    "Trial",
    "check_trials",
    "evaluation_layout",
    "parse_grid",
    "parse_seeds",
]

#: The spec's file in the sweep folder.
SPEC_FILE = "sweep.json"
#: The format tag of that file.
SPEC_FORMAT = "plume-rl/sweep"


class SweepError(ValueError):
    """A sweep's input is wrong: a seed range, a grid item, an address or a sweep folder."""


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``"0-4"``, ``"0,2,5"``, ``"3"`` or a mix (``"0-2,7"``), in order and without repeats.

    Raises:
        SweepError: Naming the part that is not a seed or a range ``a-b`` with ``0 <= a <= b``.
    """
    seeds: list[int] = []
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if m is None or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise SweepError(f"--seeds {text!r}: {part.strip()!r} is not a seed or a range a-b with a <= b (e.g. 0-4)")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        seeds += [s for s in range(lo, hi + 1) if s not in seeds]
    return seeds


def parse_grid(items: list[str] | tuple[str, ...]) -> dict[str, list[str]]:
    """``["optim.lr_actor=1e-4,3e-4", ...]`` → ``{"optim.lr_actor": ["1e-4", "3e-4"], ...}``.

    Raises:
        SweepError: On an item without ``=``, an empty value, a repeated key or ``seed`` (give seeds with
            ``--seeds``).
    """
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = str(item).partition("=")
        key = key.strip()
        parts = [v.strip() for v in values.split(",")]
        if not sep or not key or not all(parts):
            raise SweepError(f"--grid {item!r}: expected KEY=V1,V2,... with no empty value")
        if key == "seed":
            raise SweepError(f"--grid {item!r}: give seeds with --seeds, not in the grid")
        if key in grid:
            raise SweepError(f"--grid {item!r}: {key} is in the grid twice")
        grid[key] = parts
    return grid


@dataclass(frozen=True)
class Trial:
    """One training of a sweep.

    Attributes:
        config: The configuration's label (``"optim.lr_actor=1e-4"``; the recipe name without a grid).
        folder: The configuration's folder name under ``DIR/runs``.
        seed: The training seed.
        overrides: Every ``key=value`` item of the run, the seed's last.
        recipe: The recipe it trains (a built-in name or a YAML path).
    """

    config: str
    folder: str
    seed: int
    overrides: tuple[str, ...]
    recipe: str

    @property
    def trial_id(self) -> str:
        """``<folder>/seed<k>``: unique within a sweep."""
        return f"{self.folder}/seed{self.seed}"


def check_trials(trials: list[Trial]) -> list[RecipeConfig]:
    """Loads every trial's recipe with its overrides (:func:`plume_rl.training.recipe.load_recipe`).

    Returns:
        The loaded configs, one per trial, in order.

    Raises:
        SweepError: Naming the trial's configuration (or its recipe, when the configuration is the recipe itself)
            and the recipe's own error.
    """
    from plume_rl.training.recipe import load_recipe

    configs = []
    for t in trials:
        try:
            configs.append(load_recipe(t.recipe, list(t.overrides)))
        except (ConfigError, FileNotFoundError, KeyError, ValueError) as e:
            where = f"recipe {t.recipe!r}" if t.config == Path(t.recipe).stem else f"configuration {t.config!r}"
            raise SweepError(f"{where}: {e}") from e
    return configs


def evaluation_layout(trials: list[Trial], configs: list[RecipeConfig]) -> int:
    """The vehicles per wave (``eval.num_envs``) that every trial's test episodes are run with.

    The protocol's episode ``w·B + row`` depends on ``B`` (:func:`plume_rl.evaluation.evaluate`), so baselines
    scored beside the trainings must run with their ``B`` to see the same episodes, and trainings that differ in it
    cannot share a table.

    Args:
        trials: The trials, in the order of ``configs``.
        configs: Their loaded configs (:func:`check_trials`).

    Raises:
        SweepError: Naming a trial of each ``eval.num_envs`` when they differ.
    """
    layouts: dict[int, str] = {}
    for t, cfg in zip(trials, configs, strict=True):
        layouts.setdefault(cfg.eval.num_envs, t.trial_id)
    if len(layouts) > 1:
        found = ", ".join(f"{b} ({trial})" for b, trial in sorted(layouts.items()))
        raise SweepError(f"the trainings evaluate with different eval.num_envs: {found}; their test episodes differ")
    return next(iter(layouts))


def ray_actors(trial: Trial) -> int:
    """The Ray actors a trial's collector starts: ``collector.workers`` with ``collector.backend: ray``, else 0."""
    from plume_rl.training.recipe import load_recipe

    collector = load_recipe(trial.recipe, list(trial.overrides)).collector
    return collector.workers if collector.backend == "ray" else 0


@dataclass(frozen=True)
class SweepSpec:
    """A recipe trained on every seed × every grid point.

    Attributes:
        recipe: A built-in recipe name or a YAML path.
        seeds: Training seeds.
        overrides: ``key=value`` items applied to every trial.
        grid: Key → values; every combination is one configuration.
    """

    recipe: str
    seeds: tuple[int, ...]
    overrides: tuple[str, ...] = ()
    grid: dict[str, list[str]] = field(default_factory=dict)

    def configs(self) -> list[tuple[str, str, tuple[str, ...]]]:
        """``(label, folder, grid overrides)`` of every configuration, in grid order."""
        if not self.grid:
            name = Path(self.recipe).stem if self.recipe.endswith((".yaml", ".yml")) else self.recipe
            return [(name, safe_name(name), ())]
        out = []
        keys = list(self.grid)
        for values in itertools.product(*(self.grid[k] for k in keys)):
            items = tuple(f"{k}={v}" for k, v in zip(keys, values, strict=True))
            out.append((", ".join(items), safe_name("_".join(items)), items))
        return out

    def trials(self) -> list[Trial]:
        """Every configuration × seed, configuration-major."""
        return [
            Trial(label, folder, seed, (*self.overrides, *items, f"seed={seed}"), self.recipe)
            for label, folder, items in self.configs()
            for seed in self.seeds
        ]

    def check(self) -> None:
        """Loads every trial's recipe, so that any bad key or value is an error before a trial runs.

        Raises:
            SweepError: Naming the configuration (its grid values) and the recipe's own error.
        """
        if not self.seeds:
            raise SweepError("a sweep needs at least one seed (--seeds)")
        folders = [folder for _, folder, _ in self.configs()]
        if len(set(folders)) != len(folders):
            raise SweepError(f"--grid {self.grid}: two configurations would share a folder name; use distinct values")
        check_trials(self.trials())

    # ------------------------------------------------------------------ file
    def save(self, sweep_dir: str | os.PathLike) -> Path:
        """Writes the spec to ``sweep_dir/sweep.json`` (atomically)."""
        from plume_rl.files import atomic_write_text

        data = {"format": SPEC_FORMAT, **asdict(self)}
        return atomic_write_text(Path(sweep_dir) / SPEC_FILE, json.dumps(data, indent=1) + "\n")

    @classmethod
    def load(cls, sweep_dir: str | os.PathLike) -> SweepSpec:
        """Reads ``sweep_dir/sweep.json``.

        Raises:
            SweepError: If the folder has no such file, or it is not a sweep spec.
        """
        path = Path(sweep_dir) / SPEC_FILE
        if not path.is_file():
            raise SweepError(f"{sweep_dir}: not a sweep folder (no {SPEC_FILE})")
        try:
            data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise SweepError(f"{path}: not valid JSON: {e}") from e
        if not isinstance(data, dict) or data.get("format") != SPEC_FORMAT:
            raise SweepError(f"{path}: not a plume-rl sweep spec (format {SPEC_FORMAT!r})")
        try:
            return cls(
                recipe=str(data["recipe"]),
                seeds=tuple(int(s) for s in data["seeds"]),
                overrides=tuple(str(o) for o in data["overrides"]),
                grid={str(k): [str(v) for v in vs] for k, vs in data["grid"].items()},
            )
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise SweepError(f"{path}: malformed sweep spec ({e!r})") from e
