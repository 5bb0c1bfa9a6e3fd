"""Network and exploration factories: the TorchRL modules the recipes build their actors and critics from.

Every factory returns a TorchRL / TensorDict module that reads and writes tensordict entries, so a recipe only picks
the factory and its sizes. Actors write ``action``, the heading (rad) in ``[-π, π]`` (a ``π · tanh`` output layer, or
a ``TanhNormal`` scaled to ``[-π, π]``); critics write ``state_action_value`` (Q, from the observation and
``action``) and value networks ``state_value`` (V, for PPO).

* :mod:`plume_rl.modules.frames`: the action frames (``absolute``, ``upflow``), the shared entries, :func:`input_dim`.
* :mod:`plume_rl.modules.mlp`: MLP actors, critics and value networks (DDPG, PPO).
* :mod:`plume_rl.modules.lstm`: the paper's LSTM actor and critic, recurrent PPO networks, :func:`make_primers`.
* :mod:`plume_rl.modules.critics`: :class:`QCritic` and :func:`q_critic`, the critic of the TD3 learner.
* :mod:`plume_rl.modules.exploration`: exploration modules for the deterministic actors.
* :mod:`plume_rl.modules.on_tensors`: any of these networks' forward on a dict of tensors (a learner's fast path).

Typical use::

    env = standard_transforms(make_env("paper", 16))
    actor = lstm_actor(9)
    critic = lstm_critic(9)
    for primer in make_primers(actor, critic):
        env.append_transform(primer)
"""

from plume_rl.modules.critics import QCritic, q_critic
from plume_rl.modules.exploration import (
    HeadingGaussianModule,
    PlumeEpsilonGreedy,
    gaussian_exploration,
    ou_exploration,
    wrap_heading,
)
from plume_rl.modules.frames import ACTION_KEY, FLOW_KEY, FRAMES, HEADING_HIGH, HEADING_LOW, HEADING_OUTPUTS, input_dim
from plume_rl.modules.lstm import lstm_actor, lstm_critic, lstm_gaussian_actor, lstm_value, make_primers
from plume_rl.modules.mlp import mlp_actor, mlp_critic, mlp_gaussian_actor, mlp_value

__all__ = [
    "ACTION_KEY",
    "FLOW_KEY",
    "FRAMES",
    "HEADING_HIGH",
    "HEADING_LOW",
    "HEADING_OUTPUTS",
    "HeadingGaussianModule",
    "PlumeEpsilonGreedy",
    "QCritic",
    "gaussian_exploration",
    "input_dim",
    "lstm_actor",
    "lstm_critic",
    "lstm_gaussian_actor",
    "lstm_value",
    "make_primers",
    "mlp_actor",
    "mlp_critic",
    "mlp_gaussian_actor",
    "mlp_value",
    "ou_exploration",
    "q_critic",
    "wrap_heading",
]
