"""The sections of a training recipe: env, model, optimisation, collection, replay, exploration, pretraining, eval.

They make up :class:`~plume_rl.training.recipe.RecipeConfig`. Each section checks its own values
(:func:`plume_rl.config.check`); what spans sections, and what needs files, is checked by
:func:`~plume_rl.training.recipe.load_recipe`. The defaults are the paper's where it gives them (Section VI-A:
``lr_actor`` 1e-5, ``lr_critic`` 1e-4, γ 0.95, batches of 32 episodes; actor LSTM with two hidden layers, critic
LSTM with three).
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from plume_rl.config import RangeError, check

__all__ = [
    "COLLECTOR_BACKENDS",
    "FINALIST_RULES",
    "CollectorConfig",
    "EnvConfig",
    "EvalConfig",
    "ExplorationConfig",
    "ModelConfig",
    "OptimConfig",
    "PretrainConfig",
    "ReplayConfig",
    "with_fused_plume",
]

#: Values of ``collector.backend`` (:mod:`plume_rl.training.collection`).
COLLECTOR_BACKENDS: tuple[str, ...] = ("local", "ray")

#: How the finalists' second scoring picks ``policy.pt`` (``eval.finalist_rule``,
#: :meth:`plume_rl.training.finals.BestByValidation.final_choice`): ``success``, the best finalist success (ties: the
#: better first score, then the later actor); ``one_se``, the one-standard-error rule (Breiman et al. 1984): of the
#: finalists whose success lies within one binomial standard error of the best one's, the one with the fewest mean
#: steps (ties as ``success``).
FINALIST_RULES: tuple[str, ...] = ("success", "one_se")


def _check_fused(fused: bool) -> None:
    """``fused: true`` (the env's or the evaluations' plume as the fused loops) needs Numba, the ``fast`` extra."""
    if fused:
        from plume_rl.physics import fused as loops  # here: loading a recipe (e.g. for --help) does not load torch

        if not loops.AVAILABLE:
            raise RangeError('fused: true needs Numba: pip install "plume-rl[fast]"', "fused")


def with_fused_plume(overrides: dict[str, Any]) -> dict[str, Any]:
    """Scenario ``overrides`` with the plume as the fused loops (``plume.fused``), its other plume values kept."""
    return {**overrides, "plume": {**dict(overrides.get("plume", {})), "fused": True}}


@dataclass(frozen=True)
class EnvConfig:
    """The training env.

    Attributes:
        num_envs: Parallel vehicles ``B``.
        history: ``(o, a)`` pairs in the ``history`` entry (the MLP DDPG's input; the LSTM DDPG reads it beside the
            observation at every step); 0 for none.
        window: Steps over which the course feature is measured.
        extra_features: Optional observation features appended to ``observation``, beyond the paper's
            (:data:`~plume_rl.transforms.EXTRA_FEATURES`: ``ever_detected``, ``detection_offset``), in the training
            env, the demonstrations, validation, the policy file and the final evaluation alike.
        overrides: Scenario values to replace, e.g. ``{max_steps: 300}``.
        train_reward: Rewards of the training env only, e.g. ``{detection: 0.1}``: keys of the scenario's
            ``reward:`` section (eq. 28). The expert's demonstrations are collected with them too; every evaluation
            (intermediate and final) keeps the scenario's rewards, so the reported rewards stay those of eq. 28.
        vehicles_per_plume: Vehicles sharing one plume realisation in the training env only (``num_envs`` must be
            a multiple); one plume simulation then serves several episodes. Evaluations keep the protocol's one
            vehicle per plume.
        scenarios: Domain randomisation: two or more scenarios (names or YAML paths) that the training env runs
            side by side, ``num_envs / len(scenarios)`` vehicles each (:class:`~plume_rl.envs.mixture.
            ScenarioMixtureEnv`; ``overrides`` apply to each). Empty: the recipe's ``scenario`` alone. The
            demonstrations, validation and final evaluation stay on ``scenario``.
        fused: Run the training env's plume (and the demonstrations' and DAgger rounds') as the fused Numba loops
            of :mod:`plume_rl.physics.fused` (the ``fast`` extra; on a Farrell flow, the others run as before): the
            same statistics from another random stream, at ~2x the eager kernels' speed. Validation and the final
            evaluation keep the scenario's own kernels, so their episodes stay those of the protocol.
    """

    num_envs: int = 16
    history: int = 0
    window: int = 5
    extra_features: tuple[str, ...] = ()
    overrides: dict[str, Any] = field(default_factory=dict)
    train_reward: dict[str, float] = field(default_factory=dict)
    vehicles_per_plume: int = 1
    scenarios: tuple[str, ...] = ()
    fused: bool = False

    def __post_init__(self) -> None:
        check("num_envs", self.num_envs, gt=0)
        _check_fused(self.fused)
        if len(self.scenarios) == 1:
            raise RangeError(f"scenarios: give two or more (or none), got {list(self.scenarios)}", "scenarios")
        check("vehicles_per_plume", self.vehicles_per_plume, gt=0)
        if self.num_envs % self.vehicles_per_plume:
            raise ValueError(
                f"num_envs ({self.num_envs}) must be a multiple of vehicles_per_plume ({self.vehicles_per_plume})"
            )
        check("history", self.history, ge=0)
        check("window", self.window, gt=0)
        if self.extra_features:  # imported here: loading a recipe (e.g. for --help) does not load torch
            from plume_rl.transforms.observation import check_extra_features

            try:
                check_extra_features(self.extra_features)
            except ValueError as err:
                raise RangeError(str(err), "extra_features") from None
        known = ("detection", "no_detection", "found", "lost", "out")
        for key, value in self.train_reward.items():
            if key not in known:
                raise ValueError(f"train_reward.{key}: unknown reward; one of {list(known)}")
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"train_reward.{key} must be a finite number, got {value!r}")

    def training_scenario(self, scenario: str) -> str | tuple[str, ...]:
        """What the training env runs: :attr:`scenarios` if given, else ``scenario``."""
        return tuple(self.scenarios) if self.scenarios else scenario

    def training_overrides(self) -> dict[str, Any]:
        """The scenario overrides of the training env: :attr:`overrides` with :attr:`train_reward` merged in."""
        out = dict(self.overrides)
        if self.vehicles_per_plume > 1:
            out["vehicles_per_plume"] = self.vehicles_per_plume
        if self.train_reward:
            out["reward"] = {**dict(out.get("reward", {})), **self.train_reward}
        return with_fused_plume(out) if self.fused else out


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
        privileged_critic: The DDPG critic also reads the source's offset from the vehicle
            (:class:`~plume_rl.transforms.SourceOffset`, ground truth of the training env): an asymmetric
            actor-critic. It is then an MLP (``hidden``, or ``critic_hidden``) for the LSTM actor too, since the
            offset makes the state nearly Markov. The actor, and so the policy file, reads the observation only.
        shortcut: LSTM recipes: the actor's head and the critic's Q heads (recurrent PPO: the Gaussian and value
            heads) read the current input beside the LSTM's output (Ni et al. 2022's recurrent TD3), not only what
            the recurrence carries.
        heading_output: DDPG recipes: the actor's output layer, ``tanh`` (the paper's ``π · tanh``, bounded at
            ``±π``) or ``vector`` (``atan2`` of a 2-vector, the whole circle without an end: in the upflow frame the
            ``tanh`` output's end is straight downflow, where a cast's turn passes; see
            :mod:`plume_rl.modules.frames`).
    """

    hidden: tuple[int, ...] = (256, 256)
    lstm_hidden: int = 64
    actor_layers: int = 2
    critic_layers: int = 3
    frame: Literal["absolute", "upflow"] = "absolute"
    critic_hidden: tuple[int, ...] = ()
    num_q: int = 1
    layer_norm: bool = False
    privileged_critic: bool = False
    shortcut: bool = False
    heading_output: Literal["tanh", "vector"] = "tanh"

    def __post_init__(self) -> None:
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be a non-empty list of positive widths, got {list(self.hidden)}")
        check("lstm_hidden", self.lstm_hidden, gt=0)
        check("actor_layers", self.actor_layers, gt=0)
        check("critic_layers", self.critic_layers, gt=0)
        check("num_q", self.num_q, gt=0)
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
        fused_adam: DDPG: both Adam optimisers as torch's fused CPU kernel (one pass over all the parameters):
            ~1 ms less per update of the LSTM recipes than the default multi-tensor Adam, whose numbers it matches
            only to rounding (~1e-7 per step), so a run with it is another draw.
        clip_epsilon: PPO clip ``ε``.
        gae_lambda: PPO GAE ``λ``.
        entropy_coef: PPO entropy bonus.
        ppo_epochs: PPO epochs over each batch.
        anneal_lr: Both learning rates decay linearly to 0 over ``collector.total_frames`` (set before each batch
            from the frames collected so far; PPO's Atari settings, CleanRL's default), so that the policy settles
            by the end of the budget. The budget then enters training: a longer run is another run. In the DDPG
            recipes it applies to the RL updates only (pretraining keeps the base rates).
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
    fused_adam: bool = False
    clip_epsilon: float = 0.2
    gae_lambda: float = 0.95
    entropy_coef: float = 1e-3
    ppo_epochs: int = 4
    anneal_lr: bool = False

    def __post_init__(self) -> None:
        for name in ("lr_actor", "lr_critic", "batch_size", "updates_per_batch", "max_grad_norm", "ppo_epochs"):
            check(name, getattr(self, name), gt=0)
        for name in ("gamma", "gae_lambda"):
            check(name, getattr(self, name), gt=0, le=1)
        check("tau", self.tau, gt=0, le=1)
        check("clip_epsilon", self.clip_epsilon, gt=0, lt=1)
        check("entropy_coef", self.entropy_coef, ge=0)
        check("actor_delay_frames", self.actor_delay_frames, ge=0)
        check("actor_every", self.actor_every, gt=0)
        check("policy_noise", self.policy_noise, ge=0)
        check("noise_clip", self.noise_clip, ge=0)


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
        overlap: DDPG recipes, ``backend: local``: the ``workers`` processes (one or more) collect the next batch
            while the learner trains on this one, with the weights from one batch earlier (a fixed lag of one
            batch; :class:`~plume_rl.training.collection.OverlappedCollector`).
    """

    frames_per_batch: int = 1024
    total_frames: int = 200_000
    time_budget_min: float = 0.0
    init_random_frames: int = 0
    checkpoint_every: int = 10
    workers: int = 1
    backend: str = "local"
    overlap: bool = False

    def __post_init__(self) -> None:
        check("frames_per_batch", self.frames_per_batch, gt=0)
        check("total_frames", self.total_frames, gt=0)
        check("time_budget_min", self.time_budget_min, ge=0)
        check("init_random_frames", self.init_random_frames, ge=0)
        check("checkpoint_every", self.checkpoint_every, gt=0)
        check("workers", self.workers, gt=0)
        check("backend", self.backend, one_of=COLLECTOR_BACKENDS)
        if self.overlap and self.backend != "local":
            raise ValueError(f"overlap: true needs backend: local (got backend: {self.backend!r})")
        if self.backend == "ray" and importlib.util.find_spec("ray") is None:
            raise ValueError("backend 'ray' needs ray: pip install 'plume-rl[scale]'")


@dataclass(frozen=True)
class ReplayConfig:
    """The replay buffer (off-policy recipes).

    Attributes:
        capacity: Transitions kept.
        slice_len: Length of the sequence slices sampled for recurrent training (``SliceSampler``).
        n_steps: MLP DDPG: transitions are stored as n-step ones (``n_steps`` rewards summed, the bootstrap
            discounted by ``γ^n``; :func:`plume_rl.training.replay.n_step_transitions`); 1: one-step TD.
    """

    capacity: int = 200_000
    slice_len: int = 32
    n_steps: int = 1

    def __post_init__(self) -> None:
        check("capacity", self.capacity, gt=0)
        check("slice_len", self.slice_len, gt=0)
        check("n_steps", self.n_steps, ge=1, integer=True)


@dataclass(frozen=True)
class ExplorationConfig:
    """Exploration noise of the deterministic actors.

    Attributes:
        kind: ``plume_epsilon`` (the paper's modified ε-greedy: no noise in the plume), ``gaussian`` or ``ou``.
        sigma_init: Initial noise std (rad).
        sigma_end: Final noise std (rad).
        annealing_frames: Frames over which the noise anneals.
        calm_after: ``plume_epsilon``: seconds without a detection after which noise is applied.
        correlation_steps: ``plume_epsilon``: correlation time of its Gaussian noise (steps; an AR(1) process per
            vehicle, so that a lost vehicle holds an offset heading for legs of about this many steps); 0: white.
        eps_init: ``plume_epsilon``: initial probability that a lost vehicle's heading is replaced by a uniform
            random one.
        eps_end: ``plume_epsilon``: final probability (annealed with the noise over ``annealing_frames``).
    """

    kind: Literal["plume_epsilon", "gaussian", "ou"] = "plume_epsilon"
    sigma_init: float = 0.6
    sigma_end: float = 0.1
    annealing_frames: int = 100_000
    calm_after: float = 5.0
    correlation_steps: float = 0.0
    eps_init: float = 0.2
    eps_end: float = 0.02

    def __post_init__(self) -> None:
        check("sigma_init", self.sigma_init, ge=0)
        check("sigma_end", self.sigma_end, ge=0)
        check("annealing_frames", self.annealing_frames, gt=0)
        check("calm_after", self.calm_after, ge=0)
        check("correlation_steps", self.correlation_steps, ge=0)
        if self.correlation_steps and self.kind != "plume_epsilon":
            raise ValueError(f"correlation_steps is for kind 'plume_epsilon' only, not {self.kind!r}")
        check("eps_init", self.eps_init, ge=0, le=1)
        check("eps_end", self.eps_end, ge=0, le=1)
        if self.eps_end > self.eps_init:
            raise ValueError(f"eps_end must be <= eps_init, got eps_end={self.eps_end}, eps_init={self.eps_init}")
        eps_set = (self.eps_init, self.eps_end) != (ExplorationConfig.eps_init, ExplorationConfig.eps_end)
        if eps_set and self.kind != "plume_epsilon":  # the defaults are the class attributes
            raise ValueError(f"eps_init and eps_end are for kind 'plume_epsilon' only, not {self.kind!r}")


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
        check("dagger_frames", self.dagger_frames, gt=0)
        for name in ("episodes", "bc_steps", "critic_steps", "expert_frames", "dagger_rounds", "dagger_bc_steps"):
            check(name, getattr(self, name), ge=0)
        check("expert_floor", self.expert_floor, ge=0, le=1)
        check("expert_fraction", self.expert_fraction, ge=0, le=1)
        check("lr", self.lr, gt=0)
        check("bc_weight", self.bc_weight, ge=0)
        check("num_envs", self.num_envs, gt=0)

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
        finalists: With ``keep_best``: keep the best ``finalists`` actors by validation and, after training, score
            them again on ``finalist_episodes`` episodes of ``finalist_seed``; ``policy.pt`` is the best of them. 1
            keeps just the best. Without ``keep_best`` no finalist is scored: ``policy.pt`` is the last actor.
        finalist_episodes: Episodes of that second scoring.
        finalist_seed: Its evaluation seed: episodes disjoint from the test and from the first validation.
        finalist_rule: How ``policy.pt`` is picked among the finalists (:data:`FINALIST_RULES`):
            ``success``, the best finalist success; ``one_se``, of those within one binomial standard error of the
            best success, the one with the fewest mean steps (the one-standard-error rule).
        average_decay: DDPG recipes: ``d > 0`` keeps an exponential moving average of the actor's weights over the
            RL updates (:class:`~plume_rl.training.finals.WeightAverage`, ``1 / (1 − d)`` updates), scores it beside
            the actor at every intermediate evaluation (a ``keep_best`` candidate too) and saves it as
            ``policy-average.pt``; 0: none.
        fused: Run the validation and finalist episodes' plumes as the fused Numba loops (``plume.fused``, the
            ``fast`` extra; on a Farrell flow): the same statistics from another random stream, 2.2-2.4x faster at
            ``num_envs`` = 100. The final evaluation keeps the scenario's own kernels: its episodes stay the
            protocol's test episodes, comparable with every other policy's.
        workers: Processes that run every evaluation's waves (validation, finalists, the final test;
            :mod:`plume_rl.evaluation.workers`): 1 runs them in the training process; ``N > 1`` in ``N`` one-thread
            processes, with the same episodes and records (1.7-1.8x faster with 2 on 2 cores).
    """

    episodes: int = 1000
    every_frames: int = 0
    interim_episodes: int = 100
    num_envs: int = 100
    seed: int = 0
    validation_seed: int = 1
    keep_best: bool = False
    finalists: int = 1
    finalist_episodes: int = 1000
    finalist_seed: int = 2
    finalist_rule: str = "success"
    average_decay: float = 0.0
    fused: bool = False
    workers: int = 1

    def __post_init__(self) -> None:
        check("episodes", self.episodes, gt=0)
        check("workers", self.workers, ge=1, integer=True)
        _check_fused(self.fused)
        check("average_decay", self.average_decay, ge=0, lt=1)
        check("every_frames", self.every_frames, ge=0)
        check("interim_episodes", self.interim_episodes, gt=0)
        check("num_envs", self.num_envs, gt=0)
        check("finalists", self.finalists, gt=0)
        check("finalist_episodes", self.finalist_episodes, gt=0)
        check("finalist_rule", self.finalist_rule, one_of=FINALIST_RULES)
        for name in ("seed", "validation_seed", "finalist_seed"):
            check(name, getattr(self, name), ge=0, lt=1 << 20)
        if self.validation_seed == self.seed:
            raise ValueError(f"validation_seed must differ from seed ({self.seed}): the test episodes stay unseen")
        if self.keep_best and not self.every_frames:
            raise ValueError("keep_best needs intermediate evaluations: set eval.every_frames > 0")
        if self.finalists > 1 and self.finalist_seed in (self.seed, self.validation_seed):
            raise ValueError(
                f"finalist_seed ({self.finalist_seed}) must differ from seed ({self.seed}) and validation_seed "
                f"({self.validation_seed}): the finalists are scored on episodes of their own"
            )
