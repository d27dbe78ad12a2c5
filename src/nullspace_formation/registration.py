"""Registers ``NullSpaceFormation-v0`` with gymnasium (imported by ``import nullspace_formation``).

Registered without ``max_episode_steps``: the env truncates each episode at its scenario's own horizon
(``horizon_s / dt`` steps, e.g. 500 for ``envs/random.toml``, 500 for ``paper_exp1``), so ``gym.make`` adds
no ``TimeLimit`` and ``env.spec.max_episode_steps`` is None. An explicit ``gym.make(...,
max_episode_steps=n)`` still wraps the env in gymnasium's ``TimeLimit`` of ``n`` steps.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_ID = "NullSpaceFormation-v0"


def register_envs() -> None:
    if ENV_ID in registry:
        return
    register(
        id=ENV_ID,
        entry_point="nullspace_formation.frontends.env:NullSpaceFormationEnv",
        vector_entry_point="nullspace_formation.frontends.vector:NullSpaceFormationVectorEnv",
    )
