"""The building blocks every recipe script calls: seeds, the training env, networks, exploration, expert data.

Each block takes plain values (never the recipe's config object), so a script outside ``recipes/`` can call them
too. The recipe scripts (``recipes/train_ddpg.py``, ``recipes/train_ppo.py``) are flat sequences of these calls.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec
from torchrl.envs import EnvBase

from plume_rl.demos import collect_demonstrations, read_demonstrations
from plume_rl.envs import make_env
from plume_rl.evaluation import check_training_seed
from plume_rl.modules import (
    PlumeEpsilonGreedy,
    QCritic,
    gaussian_exploration,
    input_dim,
    lstm_actor,
    lstm_gaussian_actor,
    lstm_value,
    make_primers,
    mlp_actor,
    mlp_gaussian_actor,
    mlp_value,
    ou_exploration,
    q_critic,
)
from plume_rl.policies.registry import resolve_policy
from plume_rl.training.dagger import EXPERT_ACTION_KEY
from plume_rl.transforms import SOURCE_OFFSET_KEY, SourceOffset, stack_kwargs, standard_transforms

__all__ = [
    "anneal_learning_rates",
    "ddpg_networks",
    "exploration_module",
    "expert_data",
    "ppo_networks",
    "seed_everything",
    "stored_keys",
    "training_env",
]


def seed_everything(seed: int) -> int:
    """Checks a training seed (below the evaluation seeds) and seeds ``random``, numpy and torch with it."""
    seed = check_training_seed(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return seed


def anneal_learning_rates(
    optimizer: torch.optim.Optimizer, base_lrs: list[float], frames_done: int, total_frames: int
) -> float:
    """Sets each parameter group's learning rate to ``base · (1 − frames_done / total_frames)`` (floored at 0).

    The linear decay to 0 over the frame budget of PPO's Atari settings (Schulman et al. 2017) and CleanRL's
    ``anneal_lr``. It reads only the frame counter, so a resumed run (whose optimiser state holds the rate of its
    last batch) continues the same schedule.

    Args:
        optimizer: The optimiser; one base rate per parameter group, in order.
        base_lrs: The groups' rates at frame 0.
        frames_done: Frames collected before the batch about to be learnt from.
        total_frames: The frame budget.

    Returns:
        The factor applied, in ``[0, 1]``.
    """
    if len(base_lrs) != len(optimizer.param_groups):
        raise ValueError(f"{len(base_lrs)} base learning rates for {len(optimizer.param_groups)} parameter groups")
    if total_frames <= 0:
        raise ValueError(f"total_frames must be > 0, got {total_frames}")
    frac = min(1.0, max(0.0, 1.0 - frames_done / total_frames))
    for group, lr in zip(optimizer.param_groups, base_lrs, strict=True):
        group["lr"] = lr * frac
    return frac


def training_env(
    scenario: str | tuple[str, ...],
    num_envs: int,
    *,
    seed: int,
    device: str = "cpu",
    history: int = 0,
    window: int = 5,
    extra_features: tuple[str, ...] = (),
    privileged: bool = False,
    overrides: Mapping[str, Any] | None = None,
) -> EnvBase:
    """The batched training env with the standard observation stack (``history`` (o, a) pairs for MLPs).

    ``extra_features`` are appended to the observation (:data:`~plume_rl.transforms.EXTRA_FEATURES`). With
    ``privileged`` the env also writes the source's offset from the vehicle in units of half the region's larger side
    (:class:`~plume_rl.transforms.SourceOffset`), for an asymmetric critic. A tuple of scenarios builds a
    :class:`~plume_rl.envs.mixture.ScenarioMixtureEnv` (domain randomisation).
    """
    base = make_env(
        list(scenario) if isinstance(scenario, tuple) else scenario,
        num_envs,
        seed=seed,
        device=device,
        **dict(overrides or {}),
    )
    env = standard_transforms(base, **stack_kwargs(history, window, extra_features))
    if privileged:
        x0, x1, y0, y1 = base.scenario.region
        env.append_transform(SourceOffset(scale=max(x1 - x0, y1 - y0) / 2))
    return env


def _network_input(env: EnvBase) -> str | list[str]:
    """What the recipes' networks read: ``observation``, and the ``history`` window beside it when the env has one."""
    return ["observation", "history"] if "history" in env.observation_spec.keys() else "observation"


def ddpg_networks(
    env: EnvBase,
    *,
    recurrent: bool,
    hidden: tuple[int, ...] | list[int],
    lstm_hidden: int = 64,
    actor_layers: int = 2,
    critic_layers: int = 1,
    critic_hidden: tuple[int, ...] | list[int] = (),
    num_q: int = 2,
    layer_norm: bool = False,
    frame: str = "absolute",
    privileged_critic: bool = False,
    shortcut: bool = False,
    heading_output: str = "tanh",
    device: str = "cpu",
) -> tuple[torch.nn.Module, QCritic, str, dict[str, Any]]:
    """The deterministic actor and the Q critic of the DDPG / TD3 recipes, with their primers appended to ``env``.

    The networks read ``observation``, plus ``history`` when the env has it: the MLPs as one input, the LSTM actor
    (the paper's two layers and a head) and the critic's LSTM trunk concatenated at every step. With
    ``privileged_critic`` the critic is an MLP (no trunk, for the LSTM actor too) that also reads
    :data:`~plume_rl.transforms.SOURCE_OFFSET_KEY` (build ``env`` with ``training_env(privileged=True)``). With
    ``shortcut`` the LSTM actor's head and the trunk critic's Q heads also read the current observation
    (:func:`~plume_rl.modules.lstm_actor`). ``heading_output`` is the actor's output layer
    (:data:`~plume_rl.modules.HEADING_OUTPUTS`).

    Returns:
        ``(actor, critic, builder, actor_kwargs)``: the policy-file builder (``module:function``) and its arguments.
    """
    if shortcut and not recurrent:
        raise ValueError("shortcut is for the LSTM networks: the MLP ones read the observation already")
    in_key = _network_input(env)
    obs_dim = input_dim(env, in_key)
    if recurrent:
        kwargs = dict(obs_dim=obs_dim, hidden_size=lstm_hidden, num_layers=actor_layers, head=list(hidden), frame=frame)
        if isinstance(in_key, list):  # a window of (o, a) pairs beside the observation at every step
            kwargs["in_key"] = in_key
        if shortcut:  # only when set, so that other policy files keep the paper's arguments
            kwargs["shortcut"] = True
    else:
        kwargs = dict(obs_dim=obs_dim, in_key=in_key, hidden=list(hidden), frame=frame)
    if heading_output != "tanh":  # only when set, so that other policy files keep their arguments
        kwargs["heading_output"] = heading_output
    if recurrent:
        actor, builder = lstm_actor(**kwargs), "plume_rl.modules:lstm_actor"
    else:
        actor, builder = mlp_actor(**kwargs), "plume_rl.modules:mlp_actor"
    critic_key, critic_dim = in_key, obs_dim
    if privileged_critic:  # an MLP critic of observation (+ history) and the source offset, even for an LSTM actor
        if SOURCE_OFFSET_KEY not in env.observation_spec.keys():
            raise ValueError(f"privileged_critic: the env has no {SOURCE_OFFSET_KEY!r}: training_env(privileged=True)")
        critic_key = [*([in_key] if isinstance(in_key, str) else in_key), SOURCE_OFFSET_KEY]
        critic_dim = input_dim(env, critic_key)
    critic = q_critic(
        critic_dim,
        in_key=critic_key,
        recurrent=recurrent and not privileged_critic,
        hidden_size=lstm_hidden,
        num_layers=critic_layers,
        head=list(critic_hidden or hidden),
        num_q=num_q,
        layer_norm=layer_norm,
        frame=frame,
        shortcut=shortcut and not privileged_critic,
    )
    for primer in make_primers(actor, critic):  # the recurrent states travel with the data
        env.append_transform(primer)
    actor, critic = actor.to(device), critic.to(device)
    with torch.no_grad():  # materialise shapes once
        critic(actor(env.reset()))
    return actor, critic, builder, kwargs


def ppo_networks(
    env: EnvBase,
    *,
    recurrent: bool,
    hidden: tuple[int, ...] | list[int],
    lstm_hidden: int = 64,
    actor_layers: int = 1,
    critic_layers: int = 1,
    frame: str = "absolute",
    shortcut: bool = False,
    device: str = "cpu",
) -> tuple[TensorDictModuleBase, TensorDictModuleBase, str, dict[str, Any]]:
    """The Gaussian actor and the value network of the PPO recipes, with their primers appended to ``env``.

    Both read ``observation``, plus ``history`` when the env has it (the LSTMs concatenated at every step). With
    ``shortcut`` the LSTM networks' heads also read the current input (:func:`~plume_rl.modules.lstm_actor`).

    Returns:
        ``(actor, value, builder, actor_kwargs)``: the policy-file builder (``module:function``) and its arguments.
    """
    in_key = _network_input(env)
    obs_dim = input_dim(env, in_key)
    if recurrent:
        builder = "plume_rl.modules:lstm_gaussian_actor"
        kwargs: dict[str, Any] = dict(
            obs_dim=obs_dim,
            in_key=in_key,
            hidden_size=lstm_hidden,
            num_layers=actor_layers,
            head=list(hidden),
            frame=frame,
        )
        if shortcut:  # only when set: earlier policy files keep their arguments
            kwargs["shortcut"] = True
        actor = lstm_gaussian_actor(**kwargs)
        value = lstm_value(
            obs_dim,
            in_key=in_key,
            hidden_size=lstm_hidden,
            num_layers=critic_layers,
            head=list(hidden),
            shortcut=shortcut,
        )
        for primer in make_primers(actor, value):  # after InitTracker: states in the specs, zeroed at reset
            env.append_transform(primer)
    else:
        if shortcut:
            raise ValueError("shortcut is for the LSTM networks: the MLP ones read the observation already")
        builder = "plume_rl.modules:mlp_gaussian_actor"
        kwargs = dict(obs_dim=obs_dim, in_key=in_key, hidden=list(hidden), frame=frame)
        actor = mlp_gaussian_actor(**kwargs)
        value = mlp_value(obs_dim, in_key=in_key, hidden=list(hidden))
    actor, value = actor.to(device), value.to(device)
    with torch.no_grad():  # materialise any lazy shapes on one reset
        td0 = env.reset()
        actor(td0)
        value(td0)
    return actor, value, builder, kwargs


def exploration_module(
    kind: str,
    action_spec: TensorSpec,
    *,
    sigma_init: float,
    sigma_end: float,
    annealing_frames: int,
    calm_after: float = 5.0,
    correlation_steps: float = 0.0,
    eps_init: float = 0.2,
    eps_end: float = 0.02,
) -> TensorDictModuleBase:
    """The exploration noise of a deterministic actor: ``plume_epsilon`` (the paper's), ``gaussian`` or ``ou``.

    Every kind anneals over ``annealing_frames`` frames through its ``step(frames)``. ``calm_after`` (s),
    ``correlation_steps`` and the random-heading probabilities ``eps_init`` / ``eps_end`` are ``plume_epsilon``'s
    (:class:`~plume_rl.modules.PlumeEpsilonGreedy`).
    """
    if kind == "plume_epsilon":
        return PlumeEpsilonGreedy(
            action_spec,
            sigma_init=sigma_init,
            sigma_end=sigma_end,
            annealing_num_steps=annealing_frames,
            calm_after=calm_after,
            correlation_steps=correlation_steps,
            eps_init=eps_init,
            eps_end=eps_end,
        )
    if kind == "gaussian":
        return gaussian_exploration(action_spec, sigma_init, sigma_end, annealing_frames)
    if kind == "ou":
        # the OU process has diffusion sigma_init; its scale eps anneals from 1 to sigma_end / sigma_init
        eps_end = sigma_end / sigma_init if sigma_init > 0 else 0.0
        return ou_exploration(action_spec, 1.0, min(eps_end, 1.0), annealing_frames, sigma=sigma_init)
    raise ValueError(f"exploration kind must be 'plume_epsilon', 'gaussian' or 'ou', got {kind!r}")


def expert_data(
    env: EnvBase,
    keys: list[NestedKey],
    *,
    demos: Path | None,
    collect_to: Path,
    expert: str,
    scenario: str,
    episodes: int,
    seed: int,
    num_envs: int,
    only_successful: bool,
    history: int,
    window: int,
    extra_features: tuple[str, ...] = (),
    overrides: Mapping[str, Any] | None = None,
) -> TensorDictBase:
    """The expert's demonstrations as an in-memory TensorDict ``[N]`` of ``keys``, on ``env``'s device.

    Reads ``demos`` if given, else collects ``episodes`` episodes of ``expert`` into ``collect_to`` (reused if
    already there, e.g. on resume). Entries the expert does not have: the expert's labels
    (:data:`~plume_rl.training.dagger.EXPERT_ACTION_KEY`) are its own actions, the learner's recurrent states zeros.
    Episodes are contiguous.

    Raises:
        ValueError: If the demonstrations were recorded with another observation stack (``history``, ``window``,
            ``extra_features``).
    """
    if demos is None:
        demos = collect_to
        if not demos.exists():
            collect_demonstrations(
                resolve_policy(expert, seed=seed).build,
                scenario,
                demos,
                episodes=episodes,
                seed=seed + 1,
                num_envs=num_envs,
                only_successful=only_successful,
                history=history,
                window=window,
                extra_features=extra_features,
                overrides=dict(overrides or {}),
                expert_name=expert,
            )
    data, meta = read_demonstrations(demos)
    tf = meta["transforms"]
    recorded = (tf["history"], tf["window"], list(tf.get("extra_features", [])))
    if recorded != (history, window, list(extra_features)):
        raise ValueError(
            f"pretrain.demos {demos}: recorded with history={recorded[0]}, window={recorded[1]}, "
            f"extra_features={recorded[2]}; the recipe uses history={history}, window={window}, "
            f"extra_features={list(extra_features)}"
        )
    data = data.to_tensordict().to(env.device)
    out = TensorDict({}, batch_size=data.batch_size, device=env.device)
    for k in keys:
        if k in data.keys(True, True):
            out.set(k, data.get(k))
        elif k == EXPERT_ACTION_KEY:
            out.set(k, data.get("action").clone())
        else:  # the learner's recurrent states: the expert has none
            spec = env.observation_spec[k[1:] if isinstance(k, tuple) and k[0] == "next" else k]
            out.set(k, torch.zeros(data.batch_size + spec.shape[1:], dtype=spec.dtype, device=data.device))
    return out


def stored_keys(env: EnvBase, *readers: torch.nn.Module) -> list[NestedKey]:
    """The entries a recipe stores for training: observations, action, flags and their next values.

    Recurrent states written by primers are observations too, so they are stored with the data. With ``readers``
    (the networks that train on the data), only the observations some TensorDict module inside them reads are kept:
    the replay buffer, its samples and its checkpoints then hold what the learner needs and nothing else.
    """
    from plume_rl.training.replay import TRAJ_KEY

    obs = [
        k
        for k in env.observation_spec.keys(True, True)
        if k != "outcome" and not (isinstance(k, tuple) and k[0] == "truth")
    ]
    if readers:
        read = {k for r in readers for m in r.modules() if isinstance(m, TensorDictModuleBase) for k in m.in_keys}
        obs = [k for k in obs if k in read]
    nxt = [("next", k) if isinstance(k, str) else ("next", *k) for k in obs]
    flags = [("next", "reward"), ("next", "done"), ("next", "terminated"), ("next", "truncated")]
    return [*obs, "action", *nxt, *flags, TRAJ_KEY]
