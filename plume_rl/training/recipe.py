"""The typed schema behind every training recipe (``recipes/*.yaml``), and its loader.

A recipe names its algorithm and scenario and sets the hyper-parameters; :func:`load_recipe` reads it, applies
``key=value`` overrides from the command line, and checks every key, type and value before anything runs: unknown
keys, wrong types, impossible values (a negative learning rate, a batch larger than the buffer, ...), a scenario or
demonstration folder that does not exist — each is a :class:`~plume_rl.config.ConfigError` (or
``FileNotFoundError``) naming the dotted key and the file. The resolved config (:func:`~plume_rl.config.to_dict`) is
saved with every run.

The sections (``env``, ``model``, ``optim``, ...) are in :mod:`plume_rl.training.sections`; the file is read by the
loader scenarios share (:func:`plume_rl.config.load_config`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from plume_rl.config import ConfigError, available_configs, check, load_config, load_yaml, to_dict
from plume_rl.training.sections import (
    CollectorConfig,
    EnvConfig,
    EvalConfig,
    ExplorationConfig,
    ModelConfig,
    OptimConfig,
    PretrainConfig,
    ReplayConfig,
    with_fused_plume,
)

__all__ = [
    "ALGORITHMS",
    "UNUSED_KEYS",
    "RecipeConfig",
    "available_recipes",
    "load_recipe",
    "recipe_dir",
]

#: Algorithms a recipe can name.
ALGORITHMS: tuple[str, ...] = ("ddpg", "lstm_ddpg", "ppo", "lstm_ppo")


@dataclass(frozen=True)
class RecipeConfig:
    """One training recipe.

    Attributes:
        name: Recipe name (names the run folder).
        algorithm: One of :data:`ALGORITHMS`.
        scenario: A scenario name from ``envs/`` or a YAML path.
        description: One line about the recipe.
        seed: Training seed (must be below the evaluation seeds, ``< 2**40``).
        device: Torch device.
        env: The training env.
        model: Network shapes.
        optim: Optimisation.
        collector: Collection and budget.
        replay: The replay buffer.
        exploration: Exploration noise.
        pretrain: Supervised pretraining.
        eval: Evaluation.
        base_dir: Folder of the recipe file (set by the loader; relative paths are resolved from it).
    """

    name: str
    algorithm: Literal["ddpg", "lstm_ddpg", "ppo", "lstm_ppo"]
    scenario: str = "paper"
    description: str = ""
    seed: int = 0
    device: str = "cpu"
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    base_dir: str = "."

    def __post_init__(self) -> None:
        if not self.name or any(c in self.name for c in "/\\"):
            raise ValueError(f"name must be a non-empty file name, got {self.name!r}")
        check("seed", self.seed, ge=0, lt=1 << 40, note="(evaluation seeds lie above)")
        k = self.env.vehicles_per_plume
        if self.pretrain.demos is None and self.pretrain.episodes > 0 and self.pretrain.num_envs % k:
            raise ValueError(
                f"pretrain.num_envs ({self.pretrain.num_envs}) must be a multiple of env.vehicles_per_plume ({k}): "
                "the demonstrations are collected in the training env"
            )
        batch, n = self.collector.frames_per_batch, self.collector.workers
        if (n > 1 or self.collector.backend == "ray" or self.collector.overlap) and batch % (n * self.env.num_envs):
            raise ValueError(
                f"collector.frames_per_batch ({batch}) must be a multiple of collector.workers ({n}) times "
                f"env.num_envs ({self.env.num_envs}): every worker steps a batched env of env.num_envs vehicles"
            )
        if self.algorithm in ("ddpg", "lstm_ddpg") and self.optim.batch_size > self.replay.capacity:
            raise ValueError(
                f"optim.batch_size ({self.optim.batch_size}) is larger than replay.capacity ({self.replay.capacity})"
            )

    @property
    def recurrent(self) -> bool:
        """Whether the recipe trains LSTM networks."""
        return self.algorithm.startswith("lstm_")

    def validation_settings(self) -> dict[str, Any]:
        """The validation episodes' settings, as :class:`~plume_rl.training.finals.BestByValidation` takes them.

        The policy's observation stack, the scenario with its own overrides (never the training env's
        ``env.train_reward``; with ``eval.fused`` the plume as the fused loops), and ``eval.interim_episodes``
        episodes of ``eval.validation_seed`` at ``eval.num_envs`` vehicles per wave, run by ``eval.workers``
        processes: episodes disjoint from the final test's, so choosing by them never looks at the test.
        """
        overrides = with_fused_plume(self.env.overrides) if self.eval.fused else dict(self.env.overrides)
        return {
            "history": self.env.history,
            "window": self.env.window,
            "extra_features": self.env.extra_features,
            "scenario": self.scenario,
            "episodes": self.eval.interim_episodes,
            "seed": self.eval.validation_seed,
            "num_envs": self.eval.num_envs,
            "device": self.device,
            "overrides": overrides,
            "workers": self.eval.workers,
        }

    def demos_path(self) -> Path | None:
        """The demonstration folder, resolved (``None`` when ``pretrain.demos`` is unset)."""
        if self.pretrain.demos is None:
            return None
        p = Path(self.pretrain.demos)
        if not p.is_absolute() and (Path(self.base_dir) / p).exists():
            return Path(self.base_dir) / p
        return p


#: Keys (dotted; a section name covers its keys) each algorithm has no use for: setting one is an error at load.
_PPO_ONLY = (
    "optim.clip_epsilon",
    "optim.gae_lambda",
    "optim.entropy_coef",
    "optim.ppo_epochs",
)
_DDPG_ONLY = (
    "model.heading_output",
    "optim.tau",
    "optim.actor_every",
    "optim.policy_noise",
    "optim.noise_clip",
    "optim.fused_adam",
    "collector.init_random_frames",
    "collector.overlap",  # PPO learns on-policy: an overlapped batch would come from older weights
    "replay",
    "exploration",
    "model.critic_hidden",
    "model.num_q",
    "model.layer_norm",
    "model.privileged_critic",
    "pretrain.critic_steps",
    "pretrain.expert_frames",
    "pretrain.expert_floor",
    "pretrain.expert_fraction",
    "pretrain.bc_weight",
    "pretrain.dagger_rounds",
    "pretrain.dagger_frames",
    "pretrain.dagger_bc_steps",
    "eval.average_decay",
)
_LSTM_ONLY = ("model.lstm_hidden", "model.actor_layers", "model.critic_layers")

#: Keys (dotted; a section name covers its keys) each algorithm has no use for: setting one is an error at load.
UNUSED_KEYS: dict[str, tuple[str, ...]] = {
    "ddpg": (*_PPO_ONLY, *_LSTM_ONLY, "replay.slice_len", "model.shortcut"),
    "lstm_ddpg": (*_PPO_ONLY, "replay.n_steps"),
    "ppo": (*_DDPG_ONLY, *_LSTM_ONLY, "model.shortcut"),
    "lstm_ppo": _DDPG_ONLY,
}


def _dotted(data: dict[str, Any], prefix: str = "") -> list[str]:
    """The dotted keys of the leaves of a nested mapping (scenario overrides and rewards count as leaves)."""
    keys = []
    for k, v in data.items():
        if isinstance(v, dict) and v and k not in ("overrides", "train_reward"):
            keys += _dotted(v, f"{prefix}{k}.")
        else:
            keys.append(prefix + str(k))
    return keys


def _check_used(data: dict[str, Any], source: str) -> None:
    """Raises on a key the recipe's algorithm would silently ignore."""
    algorithm = data.get("algorithm")
    unused = UNUSED_KEYS.get(algorithm, ())
    for key in _dotted(data):
        if any(key == u or key.startswith(u + ".") for u in unused):
            raise ConfigError.at(key, source, f"not used by algorithm '{algorithm}' (remove it)")


def recipe_dir() -> Path:
    """The folder of the built-in recipes (the repository's ``recipes/``, linked into the package)."""
    return Path(__file__).resolve().parent.parent / "recipes"


def available_recipes() -> list[str]:
    """Names of the built-in recipes."""
    return available_configs(recipe_dir())


def load_recipe(recipe: str | os.PathLike, overrides: list[str] | tuple[str, ...] = ()) -> RecipeConfig:
    """Loads a recipe by built-in name, YAML path or run folder, applies overrides, and checks everything it can.

    A run folder (one that holds the ``config.yaml`` every run saves) gives that run's resolved config back as a
    recipe: the same run again, or with overrides (``seed=3``). The keys its algorithm does not use, which the saved
    config holds at their defaults, are left out; its relative paths are still taken from the original recipe's
    folder.

    Beyond the schema, it checks that the scenario exists and validates with ``env.overrides``, that the
    demonstration folder exists when given, and that ``pretrain.expert`` is a known policy.

    Args:
        recipe: A built-in name (:func:`available_recipes`), a path to a YAML file, or a run folder (or its
            ``config.yaml``).
        overrides: ``key=value`` items (:func:`plume_rl.config.parse_overrides`).

    Returns:
        The validated recipe.

    Raises:
        FileNotFoundError: If the recipe, the scenario or the demonstration folder does not exist.
        ConfigError: On an unknown key, a wrong type or an impossible value; the message names the key and file.
    """
    run = _run_folder(recipe)
    source = None
    if run is not None:
        from plume_rl.runs import load_config as load_run_config
        from plume_rl.runs.dirs import CONFIG_FILE

        source, recipe = str(run / CONFIG_FILE), _drop_unused(load_run_config(run))
    cfg, source = load_config(
        RecipeConfig,
        recipe,
        search_dir=recipe_dir(),
        what="recipe",
        overrides=tuple(overrides),
        check_data=_check_used,
        source=source,
    )
    _check_references(cfg, source)
    return cfg


def _run_folder(recipe: str | os.PathLike) -> Path | None:
    """The run folder ``recipe`` names (the folder, or its saved ``config.yaml``), or None if it names none.

    A built-in name stays a built-in, even where a folder of that name is at hand.
    """
    from plume_rl.runs.dirs import CONFIG_FILE

    path = Path(recipe)
    if str(recipe) in available_recipes():
        return None
    if path.is_dir():
        if not (path / CONFIG_FILE).is_file():
            raise FileNotFoundError(f"recipe {str(recipe)!r}: a folder, but no run folder (no {CONFIG_FILE} in it)")
        return path
    if path.name == CONFIG_FILE and path.is_file() and "base_dir" in load_yaml(path):  # a recipe may not set it
        return path.parent
    return None


def _drop_unused(data: dict[str, Any]) -> dict[str, Any]:
    """A saved config without the keys its algorithm does not use (:data:`UNUSED_KEYS`) that hold their defaults.

    One that holds another value (an edited file) stays, for the loader to name.
    """
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    defaults = to_dict(RecipeConfig(name="defaults", algorithm="ddpg"))
    for key in UNUSED_KEYS.get(data.get("algorithm"), ()):
        section, _, leaf = key.partition(".")
        where, default = (data, defaults) if not leaf else (data.get(section), defaults[section])
        name = leaf or section
        if isinstance(where, dict) and name in where and where[name] == default[name]:
            del where[name]
    return data


def _check_references(cfg: RecipeConfig, source: str) -> None:
    """Checks the scenario, the demonstrations and the expert that the recipe names."""
    from plume_rl.envs.scenario import load_scenario
    from plume_rl.policies.registry import POLICY_NAMES

    scenario = cfg.scenario
    if scenario.endswith((".yaml", ".yml")) and not Path(scenario).is_absolute():
        local = Path(cfg.base_dir) / scenario
        scenario = str(local) if local.is_file() else scenario
    try:
        sc = load_scenario(scenario, **cfg.env.overrides)
    except FileNotFoundError as e:
        raise FileNotFoundError(f"'scenario' in {source}: {e}") from None
    except ConfigError as e:
        raise ConfigError(f"'scenario' / 'env.overrides' in {source}: {e}") from None
    if cfg.env.scenarios:
        from plume_rl.envs.mixture import check_mixture

        try:
            mix = [load_scenario(s, **cfg.env.training_overrides()) for s in cfg.env.scenarios]
            check_mixture(mix, cfg.env.num_envs)
        except (FileNotFoundError, ValueError) as e:
            raise ConfigError.at("env.scenarios", source, str(e)) from None
    elif cfg.env.num_envs % sc.vehicles_per_plume:
        raise ConfigError.at(
            "env.num_envs",
            source,
            f"{cfg.env.num_envs} is not a multiple of the scenario's vehicles_per_plume ({sc.vehicles_per_plume})",
        )
    if cfg.model.privileged_critic and cfg.pretrain.enabled:
        raise ConfigError.at(
            "model.privileged_critic",
            source,
            "the expert's demonstrations carry no source offset for the critic: set pretrain.episodes=0 and "
            "pretrain.demos=null, or model.privileged_critic=false",
        )
    demos = cfg.demos_path()
    if demos is not None and not (demos / "demos.json").is_file():
        raise FileNotFoundError(f"'pretrain.demos' in {source}: no demonstration folder at {demos}")
    if cfg.pretrain.episodes > 0 and cfg.pretrain.expert not in POLICY_NAMES:
        raise ConfigError.at(
            "pretrain.expert", source, f"unknown policy {cfg.pretrain.expert!r}; one of {', '.join(POLICY_NAMES)}"
        )
