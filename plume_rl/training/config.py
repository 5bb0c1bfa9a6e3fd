"""The typed schema behind every training recipe (``recipes/*.yaml``), and its loader.

A recipe names its algorithm and scenario and sets the hyper-parameters; :func:`load_recipe` reads it, applies
``key=value`` overrides from the command line, and checks every key, type and value before anything runs: unknown
keys, wrong types, impossible values (a negative learning rate, a batch larger than the buffer, ...), a scenario or
demonstration folder that does not exist — each is a :class:`~plume_rl.config.ConfigError` (or
``FileNotFoundError``) naming the dotted key and the file. The resolved config (:func:`~plume_rl.config.to_dict`) is
saved with every run.

The defaults are the paper's where it gives them (Section VI-A: ``lr_actor`` 1e-5, ``lr_critic`` 1e-4, γ 0.95,
batches of 32 episodes; actor LSTM with two hidden layers, critic LSTM with three).
"""

from __future__ import annotations

import importlib.util
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from plume_rl.config import ConfigError, from_dict, load_yaml, merge, parse_overrides

__all__ = [
    "ALGORITHMS",
    "COLLECTOR_BACKENDS",
    "UNUSED_KEYS",
    "CollectorConfig",
    "EnvConfig",
    "EvalConfig",
    "ExplorationConfig",
    "ModelConfig",
    "OptimConfig",
    "PretrainConfig",
    "RecipeConfig",
    "ReplayConfig",
    "available_recipes",
    "load_recipe",
    "recipe_dir",
]

#: Algorithms a recipe can name.
ALGORITHMS: tuple[str, ...] = ("ddpg", "lstm_ddpg", "ppo", "lstm_ppo")

#: Values of ``collector.backend`` (:mod:`plume_rl.training.collection`).
COLLECTOR_BACKENDS: tuple[str, ...] = ("local", "ray")


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")


def _non_negative(name: str, value: float) -> None:
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")


@dataclass(frozen=True)
class EnvConfig:
    """The training env.

    Attributes:
        num_envs: Parallel vehicles ``B``.
        history: ``(o, a)`` pairs in the ``history`` entry (the memoryless DDPG's input); 0 for none.
        window: Steps over which the course feature is measured.
        overrides: Scenario values to replace, e.g. ``{max_steps: 300}``.
        train_reward: Rewards of the training env only, e.g. ``{detection: 0.1}``: keys of the scenario's
            ``reward:`` section (eq. 28). The expert's demonstrations are collected with them too; every evaluation
            (intermediate and final) keeps the scenario's rewards, so the reported rewards stay those of eq. 28.
        vehicles_per_plume: Vehicles sharing one plume realisation in the training env only (``num_envs`` must be
            a multiple); one plume simulation then serves several episodes. Evaluations keep the protocol's one
            vehicle per plume.
    """

    num_envs: int = 16
    history: int = 0
    window: int = 5
    overrides: dict[str, Any] = field(default_factory=dict)
    train_reward: dict[str, float] = field(default_factory=dict)
    vehicles_per_plume: int = 1

    def __post_init__(self) -> None:
        _positive("num_envs", self.num_envs)
        _positive("vehicles_per_plume", self.vehicles_per_plume)
        if self.num_envs % self.vehicles_per_plume:
            raise ValueError(
                f"num_envs ({self.num_envs}) must be a multiple of vehicles_per_plume ({self.vehicles_per_plume})"
            )
        _non_negative("history", self.history)
        _positive("window", self.window)
        known = ("detection", "no_detection", "found", "lost", "out")
        for key, value in self.train_reward.items():
            if key not in known:
                raise ValueError(f"train_reward.{key}: unknown reward; one of {list(known)}")
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"train_reward.{key} must be a finite number, got {value!r}")

    def training_overrides(self) -> dict[str, Any]:
        """The scenario overrides of the training env: :attr:`overrides` with :attr:`train_reward` merged in."""
        out = dict(self.overrides)
        if self.vehicles_per_plume > 1:
            out["vehicles_per_plume"] = self.vehicles_per_plume
        if self.train_reward:
            out["reward"] = {**dict(out.get("reward", {})), **self.train_reward}
        return out


@dataclass(frozen=True)
class ModelConfig:
    """Network shapes.

    Attributes:
        hidden: Hidden widths of the MLP actor and critic (and of the heads on top of the LSTMs).
        lstm_hidden: LSTM hidden size.
        actor_layers: LSTM layers of the actor (paper: 2).
        critic_layers: LSTM layers of the critic (paper: 3).
        frame: Action frame of the actors (and DDPG critics): ``absolute`` (the paper's: the output is the heading)
            or ``upflow`` (the output, or PPO's Gaussian mean, is the heading relative to the measured upflow
            direction; see :mod:`plume_rl.modules`).
        critic_hidden: Hidden widths of each Q head of the DDPG critic (:func:`plume_rl.modules.q_critic`); empty:
            ``hidden``.
        num_q: Q heads of the DDPG critic (2: TD3's clipped double Q; 1: DDPG).
        layer_norm: LayerNorm in the Q heads (RLPD).
    """

    hidden: tuple[int, ...] = (256, 256)
    lstm_hidden: int = 64
    actor_layers: int = 2
    critic_layers: int = 3
    frame: Literal["absolute", "upflow"] = "absolute"
    critic_hidden: tuple[int, ...] = ()
    num_q: int = 1
    layer_norm: bool = False

    def __post_init__(self) -> None:
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be a non-empty list of positive widths, got {list(self.hidden)}")
        _positive("lstm_hidden", self.lstm_hidden)
        _positive("actor_layers", self.actor_layers)
        _positive("critic_layers", self.critic_layers)
        _positive("num_q", self.num_q)
        if any(h < 1 for h in self.critic_hidden):
            raise ValueError(f"critic_hidden must hold positive widths, got {list(self.critic_hidden)}")


@dataclass(frozen=True)
class OptimConfig:
    """Optimisation.

    Attributes:
        lr_actor: Adam learning rate of the actor (paper: 1e-5).
        lr_critic: Adam learning rate of the critic (paper: 1e-4).
        gamma: Discount (paper: 0.95).
        tau: Soft target-update rate ``τ`` (DDPG).
        batch_size: Sequences (recurrent) or transitions (MLP) per update (paper: 32 episodes).
        updates_per_batch: Gradient updates per collected batch.
        max_grad_norm: Gradient clipping norm.
        actor_delay_frames: DDPG: frames collected before the actor's first update; until then only the critic
            learns, the values of the (pretrained) policy, so that an untrained critic cannot undo the pretraining.
        actor_every: DDPG: critic updates per actor update (TD3's delayed policy updates; 1: DDPG).
        policy_noise: DDPG: std (rad) of the target-policy smoothing noise (TD3; 0: DDPG).
        noise_clip: DDPG: clip of that noise (rad).
        clip_epsilon: PPO clip ``ε``.
        gae_lambda: PPO GAE ``λ``.
        entropy_coef: PPO entropy bonus.
        ppo_epochs: PPO epochs over each batch.
    """

    lr_actor: float = 1e-5
    lr_critic: float = 1e-4
    gamma: float = 0.95
    tau: float = 0.005
    batch_size: int = 32
    updates_per_batch: int = 1
    max_grad_norm: float = 10.0
    actor_delay_frames: int = 0
    actor_every: int = 1
    policy_noise: float = 0.0
    noise_clip: float = 0.5
    clip_epsilon: float = 0.2
    gae_lambda: float = 0.95
    entropy_coef: float = 1e-3
    ppo_epochs: int = 4

    def __post_init__(self) -> None:
        for name in ("lr_actor", "lr_critic", "batch_size", "updates_per_batch", "max_grad_norm", "ppo_epochs"):
            _positive(name, getattr(self, name))
        for name in ("gamma", "gae_lambda"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not 0 < self.clip_epsilon < 1:
            raise ValueError(f"clip_epsilon must be in (0, 1), got {self.clip_epsilon}")
        _non_negative("entropy_coef", self.entropy_coef)
        _non_negative("actor_delay_frames", self.actor_delay_frames)
        _positive("actor_every", self.actor_every)
        _non_negative("policy_noise", self.policy_noise)
        _non_negative("noise_clip", self.noise_clip)


@dataclass(frozen=True)
class CollectorConfig:
    """Data collection and the training budget.

    Training stops on the frame budget, so that a seed gives the same policy however busy the machine is. The time
    limit is only a safety cap: a run that hits it stops early and says so in its summary (``stopped_by``).

    Attributes:
        frames_per_batch: Env steps (over all vehicles) per collected batch.
        total_frames: Frame budget.
        time_budget_min: Safety cap on the wall-clock time (minutes); 0 for none.
        init_random_frames: Frames collected with random actions before learning starts (DDPG).
        checkpoint_every: Collected batches between checkpoints (and one at the end).
        workers: Collector processes (``backend: local``) or Ray actors (``backend: ray``), each stepping a batched
            env of ``env.num_envs`` vehicles; 1 with ``local`` steps the env in the training process
            (:mod:`plume_rl.training.collection`).
        backend: ``local`` (TorchRL's ``Collector`` / ``MultiSyncCollector``) or ``ray`` (``RayCollector``, one
            CPU per actor; needs the ``scale`` extra).
    """

    frames_per_batch: int = 1024
    total_frames: int = 200_000
    time_budget_min: float = 0.0
    init_random_frames: int = 0
    checkpoint_every: int = 10
    workers: int = 1
    backend: str = "local"

    def __post_init__(self) -> None:
        _positive("frames_per_batch", self.frames_per_batch)
        _positive("total_frames", self.total_frames)
        _non_negative("time_budget_min", self.time_budget_min)
        _non_negative("init_random_frames", self.init_random_frames)
        _positive("checkpoint_every", self.checkpoint_every)
        _positive("workers", self.workers)
        if self.backend not in COLLECTOR_BACKENDS:
            raise ValueError(f"backend must be {' or '.join(map(repr, COLLECTOR_BACKENDS))}, got {self.backend!r}")
        if self.backend == "ray" and importlib.util.find_spec("ray") is None:
            raise ValueError("backend 'ray' needs ray: pip install 'plume-rl[scale]'")


@dataclass(frozen=True)
class ReplayConfig:
    """The replay buffer (off-policy recipes).

    Attributes:
        capacity: Transitions kept.
        slice_len: Length of the sequence slices sampled for recurrent training (``SliceSampler``).
    """

    capacity: int = 200_000
    slice_len: int = 32

    def __post_init__(self) -> None:
        _positive("capacity", self.capacity)
        _positive("slice_len", self.slice_len)


@dataclass(frozen=True)
class ExplorationConfig:
    """Exploration noise of the deterministic actors.

    Attributes:
        kind: ``plume_epsilon`` (the paper's modified ε-greedy: no noise in the plume), ``gaussian`` or ``ou``.
        sigma_init: Initial noise std (rad).
        sigma_end: Final noise std (rad).
        annealing_frames: Frames over which the noise anneals.
        calm_after: ``plume_epsilon``: seconds without a detection after which noise is applied.
    """

    kind: Literal["plume_epsilon", "gaussian", "ou"] = "plume_epsilon"
    sigma_init: float = 0.6
    sigma_end: float = 0.1
    annealing_frames: int = 100_000
    calm_after: float = 5.0

    def __post_init__(self) -> None:
        _non_negative("sigma_init", self.sigma_init)
        _non_negative("sigma_end", self.sigma_end)
        _positive("annealing_frames", self.annealing_frames)
        _non_negative("calm_after", self.calm_after)


@dataclass(frozen=True)
class PretrainConfig:
    """Supervised pretraining from expert demonstrations (Section VI-D).

    Attributes:
        demos: A demonstration folder (``plume-rl demos``), or ``None`` for none; relative paths are taken from the
            recipe file's folder first, then the working directory.
        expert: Collect the demonstrations with this expert when ``demos`` is ``None`` and ``episodes > 0``.
        episodes: Expert episodes to collect on the fly (0: none).
        lr: Adam learning rate of the pretraining updates (actor and critic).
        bc_steps: Behaviour-cloning updates of the actor before training.
        critic_steps: TD updates of the critic on the expert data before training.
        expert_fraction: Share of each training batch drawn from the expert data during the first frames.
        expert_frames: Frames over which ``expert_fraction`` and ``bc_weight`` anneal linearly to ``expert_floor``
            times their initial values.
        expert_floor: The share of ``expert_fraction`` and ``bc_weight`` kept after ``expert_frames`` (0: none).
        bc_weight: Weight of a behaviour-cloning term on expert data added to the actor loss during training, as
            in TD3+BC (Fujimoto & Gu 2021): the actor loss is ``-Q / mean|Q| + bc_weight · BC`` (0: none, the
            paper's setting).
        num_envs: Vehicles run side by side while collecting the demonstrations.
        only_successful: Keep only the expert episodes that found the source.
        dagger_rounds: DAgger rounds after behaviour cloning: the clone drives for ``dagger_frames`` frames, the
            expert labels every step, and the actor is cloned for ``dagger_bc_steps`` more steps on the
            demonstrations plus every labelled rollout so far. The rollouts also seed the replay buffer, so the
            critic's pretraining sees the clone's own behaviour. With rounds, the expert keeps labelling the online
            data during RL, and the BC term (``bc_weight``) reads those labels on every row of a batch, not only on
            the demonstrations' rows.
        dagger_frames: Frames the clone drives per DAgger round (they are not part of ``collector.total_frames``).
        dagger_bc_steps: Behaviour-cloning steps per DAgger round.
    """

    demos: str | None = None
    expert: str = "dp"
    episodes: int = 0
    bc_weight: float = 0.0
    num_envs: int = 64
    only_successful: bool = False
    lr: float = 1e-3
    bc_steps: int = 0
    critic_steps: int = 0
    expert_fraction: float = 0.0
    expert_frames: int = 0
    expert_floor: float = 0.0
    dagger_rounds: int = 0
    dagger_frames: int = 20_000
    dagger_bc_steps: int = 500

    def __post_init__(self) -> None:
        _positive("dagger_frames", self.dagger_frames)
        for name in ("episodes", "bc_steps", "critic_steps", "expert_frames", "dagger_rounds", "dagger_bc_steps"):
            _non_negative(name, getattr(self, name))
        if not 0 <= self.expert_floor <= 1:
            raise ValueError(f"expert_floor must be in [0, 1], got {self.expert_floor}")
        if not 0 <= self.expert_fraction <= 1:
            raise ValueError(f"expert_fraction must be in [0, 1], got {self.expert_fraction}")
        _positive("lr", self.lr)
        _non_negative("bc_weight", self.bc_weight)
        _positive("num_envs", self.num_envs)

    @property
    def enabled(self) -> bool:
        """Whether any expert data is used."""
        return self.demos is not None or self.episodes > 0


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation during and after training (the protocol of :mod:`plume_rl.evaluation`).

    Attributes:
        episodes: Episodes of the final evaluation.
        every_frames: Frames between intermediate evaluations (0: none).
        interim_episodes: Episodes of each intermediate evaluation.
        num_envs: Vehicles per evaluation wave.
        seed: Evaluation seed of the final evaluation (``0 <= seed < 2**20``): the test episodes.
        validation_seed: Evaluation seed of the intermediate evaluations: validation episodes, disjoint from the
            test episodes, so that choosing a policy by them does not look at the test.
        keep_best: Save as ``policy.pt`` the actor of the best intermediate evaluation (ties: the later one), not the
            last one; the last actor is saved as ``policy-last.pt``.
    """

    episodes: int = 1000
    every_frames: int = 0
    interim_episodes: int = 100
    num_envs: int = 100
    seed: int = 0
    validation_seed: int = 1
    keep_best: bool = False

    def __post_init__(self) -> None:
        _positive("episodes", self.episodes)
        _non_negative("every_frames", self.every_frames)
        _positive("interim_episodes", self.interim_episodes)
        _positive("num_envs", self.num_envs)
        for name in ("seed", "validation_seed"):
            if not 0 <= getattr(self, name) < 1 << 20:
                raise ValueError(f"{name} must be in [0, 2**20), got {getattr(self, name)}")
        if self.validation_seed == self.seed:
            raise ValueError(f"validation_seed must differ from seed ({self.seed}): the test episodes stay unseen")
        if self.keep_best and not self.every_frames:
            raise ValueError("keep_best needs intermediate evaluations: set eval.every_frames > 0")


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
        if not 0 <= self.seed < 1 << 40:
            raise ValueError(f"seed must be in [0, 2**40) (evaluation seeds lie above), got {self.seed}")
        k = self.env.vehicles_per_plume
        if self.pretrain.demos is None and self.pretrain.episodes > 0 and self.pretrain.num_envs % k:
            raise ValueError(
                f"pretrain.num_envs ({self.pretrain.num_envs}) must be a multiple of env.vehicles_per_plume ({k}): "
                "the demonstrations are collected in the training env"
            )
        batch, n = self.collector.frames_per_batch, self.collector.workers
        if (n > 1 or self.collector.backend == "ray") and batch % (n * self.env.num_envs):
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

    def demos_path(self) -> Path | None:
        """The demonstration folder, resolved (``None`` when ``pretrain.demos`` is unset)."""
        if self.pretrain.demos is None:
            return None
        p = Path(self.pretrain.demos)
        if not p.is_absolute() and (Path(self.base_dir) / p).exists():
            return Path(self.base_dir) / p
        return p


#: Keys (dotted; a section name covers its keys) each algorithm has no use for: setting one is an error at load.
_PPO_ONLY = ("optim.clip_epsilon", "optim.gae_lambda", "optim.entropy_coef", "optim.ppo_epochs")
_DDPG_ONLY = (
    "optim.tau",
    "optim.actor_every",
    "optim.policy_noise",
    "optim.noise_clip",
    "collector.init_random_frames",
    "replay",
    "exploration",
    "model.critic_hidden",
    "model.num_q",
    "model.layer_norm",
    "pretrain.critic_steps",
    "pretrain.expert_frames",
    "pretrain.expert_floor",
    "pretrain.expert_fraction",
    "pretrain.bc_weight",
    "pretrain.dagger_rounds",
    "pretrain.dagger_frames",
    "pretrain.dagger_bc_steps",
)
_LSTM_ONLY = ("model.lstm_hidden", "model.actor_layers", "model.critic_layers")

#: Keys (dotted; a section name covers its keys) each algorithm has no use for: setting one is an error at load.
UNUSED_KEYS: dict[str, tuple[str, ...]] = {
    "ddpg": (*_PPO_ONLY, *_LSTM_ONLY, "replay.slice_len"),
    "lstm_ddpg": (*_PPO_ONLY, "env.history"),
    "ppo": (*_DDPG_ONLY, *_LSTM_ONLY),
    "lstm_ppo": (*_DDPG_ONLY, "env.history"),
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
            raise ConfigError(f"'{key}' in {source}: not used by algorithm '{algorithm}' (remove it)")


def recipe_dir() -> Path:
    """The folder of the built-in recipes (the repository's ``recipes/``, linked into the package)."""
    return Path(__file__).resolve().parent.parent / "recipes"


def available_recipes() -> list[str]:
    """Names of the built-in recipes."""
    return sorted(p.stem for p in recipe_dir().glob("*.yaml"))


def load_recipe(recipe: str | os.PathLike, overrides: list[str] | tuple[str, ...] = ()) -> RecipeConfig:
    """Loads a recipe by built-in name or YAML path, applies overrides, and checks everything that can be checked.

    Beyond the schema, it checks that the scenario exists and validates with ``env.overrides``, that the
    demonstration folder exists when given, and that ``pretrain.expert`` is a known policy.

    Args:
        recipe: A built-in name (:func:`available_recipes`) or a path to a YAML file.
        overrides: ``key=value`` items (:func:`plume_rl.config.parse_overrides`).

    Returns:
        The validated recipe.

    Raises:
        FileNotFoundError: If the recipe, the scenario or the demonstration folder does not exist.
        ConfigError: On an unknown key, a wrong type or an impossible value; the message names the key and file.
    """
    text = str(recipe)
    path = Path(text)
    if path.suffix not in (".yaml", ".yml"):
        path = recipe_dir() / f"{text}.yaml"
        if not path.is_file():
            raise FileNotFoundError(
                f"unknown recipe '{text}': not a built-in ({', '.join(available_recipes())}) and not a .yaml path"
            )
    data, source = load_yaml(path), str(path)
    if "base_dir" in data:
        raise ConfigError(f"'base_dir' in {source}: unknown key (it is set by the loader)")
    if overrides:
        data = merge(data, parse_overrides(overrides))
        source = f"{source} (with overrides {list(overrides)})"
    data["base_dir"] = str(path.resolve().parent)
    _check_used(data, source)
    cfg = from_dict(RecipeConfig, data, source=source)
    _check_references(cfg, source)
    return cfg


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
    if cfg.env.num_envs % sc.vehicles_per_plume:
        raise ConfigError(
            f"'env.num_envs' in {source}: {cfg.env.num_envs} is not a multiple of the scenario's vehicles_per_plume "
            f"({sc.vehicles_per_plume})"
        )
    demos = cfg.demos_path()
    if demos is not None and not (demos / "demos.json").is_file():
        raise FileNotFoundError(f"'pretrain.demos' in {source}: no demonstration folder at {demos}")
    if cfg.pretrain.episodes > 0 and cfg.pretrain.expert not in POLICY_NAMES:
        raise ConfigError(
            f"'pretrain.expert' in {source}: unknown policy {cfg.pretrain.expert!r}; one of {', '.join(POLICY_NAMES)}"
        )
