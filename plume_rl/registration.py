"""Registers plume-rl's Gymnasium env on ``import plume_rl``, without importing torch (the entry points are strings)."""

from __future__ import annotations

__all__ = ["ENV_ID", "register_gym_envs"]

#: The Gymnasium id of :class:`~plume_rl.envs.gym.PlumeTracingGymEnv` (vector entry point:
#: :class:`~plume_rl.envs.gym_vector.PlumeTracingVectorEnv`).
ENV_ID = "plume_rl/PlumeTracing-v0"


def register_gym_envs() -> None:
    """Registers ``plume_rl/PlumeTracing-v0`` with Gymnasium; calling it again does nothing.

    No ``max_episode_steps`` is registered: the env truncates itself after the scenario's ``max_steps`` and reports
    that number in ``env.spec.max_episode_steps``, so ``gymnasium.make`` adds no ``TimeLimit`` that could disagree.
    ``gymnasium.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point")`` builds the batched vector env.
    """
    import gymnasium

    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ENV_ID,
        entry_point="plume_rl.envs.gym:PlumeTracingGymEnv",
        vector_entry_point="plume_rl.envs.gym_vector:PlumeTracingVectorEnv",
        kwargs={"scenario": "paper"},
        max_episode_steps=None,
        nondeterministic=False,
    )
