"""Registers ``NullSpaceFormation-v0`` with gymnasium (imported by ``import nullspace_formation``)."""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_ID = "NullSpaceFormation-v0"


def default_horizon_steps() -> int:
    """``max_episode_steps`` of the registered env: the horizon of the default family ``envs/random.toml``."""
    from .scenarios.family import load_any

    return load_any("random").horizon_steps


def register_envs() -> None:
    if ENV_ID in registry:
        return
    register(
        id=ENV_ID,
        entry_point="nullspace_formation.frontends.env:NullSpaceFormationEnv",
        vector_entry_point="nullspace_formation.frontends.vector:NullSpaceFormationVectorEnv",
        max_episode_steps=default_horizon_steps(),
    )
