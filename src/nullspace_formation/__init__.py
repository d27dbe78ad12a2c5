"""NullSpaceFormation: a formation of unicycle robots under the null-space controller of Leica et al.

``import nullspace_formation`` registers the gymnasium environment ``NullSpaceFormation-v0``, tells numba
where this package's compiled kernels cache (:mod:`nullspace_formation.sim.runtime`) and lets the old paths
of moved modules import, with a ``DeprecationWarning`` (:mod:`nullspace_formation.aliases`); nothing else: no
file is deleted, no environment variable or process-wide setting is changed, and the names below are imported
when first used. The physics lives in one batched core: :mod:`nullspace_formation.sim.core`.

The public API is :data:`__all__`: the names of :data:`API`, importable from this package whatever module
they live in (docs/api.md lists them, generated from it).
"""

from __future__ import annotations

from importlib import import_module

from . import aliases
from .sim.runtime import install_kernel_cache

__version__ = "0.1.0"

# before any of the package's compiled functions is defined: they cache through this locator
install_kernel_cache()
aliases.install()

try:  # the gymnasium front end is a core dependency; registering must never break a physics-only import
    from .registration import ENV_ID, register_envs

    register_envs()
except ImportError:  # pragma: no cover
    ENV_ID = "NullSpaceFormation-v0"

#: The public names, each with the module it lives in (imported on first access), in the order of docs/api.md.
API: dict[str, str] = {
    # environments and their adapters
    "ENV_ID": ".registration",
    "NullSpaceFormationEnv": ".frontends.env",
    "NullSpaceFormationVectorEnv": ".frontends.vector",
    "parallel_env": ".frontends.pettingzoo_env",
    "make_vec_env": ".frontends.sb3",
    "make_agent_vec_env": ".frontends.sb3_agents",
    "TianshouVectorEnv": ".frontends.tianshou",
    "configure_threads": ".sim.runtime",
    # the task and its snapshots
    "FormationTask": ".rl.task",
    "EnvSnapshot": ".rl.snapshot",
    "VectorEnvSnapshot": ".rl.snapshot",
    "TaskSnapshot": ".rl.snapshot",
    # scenarios and families
    "Scenario": ".scenarios.scenario",
    "ScenarioError": ".scenarios.scenario",
    "load": ".scenarios.scenario",
    "Family": ".scenarios.family",
    "load_any": ".scenarios.family",
    "batch_from_scenarios": ".scenarios.batching",
    # the batched simulator
    **{name: ".sim.core" for name in ("Batch", "Evaluation", "Log", "State", "advance", "evaluate", "rollout")},
    # policies, scoring and training
    "make_policy": ".tools.policy",
    "PolicySpec": ".tools.policy",
    "score": ".tools.scoring",
    "TrainConfig": ".tools.training",
    "train": ".tools.training",
    "LearningCurve": ".tools.curve",
    "RecordLearningCurve": ".tools.curve",
}


def __getattr__(name: str):
    if name in API:
        value = getattr(import_module(API[name], __name__), name)
        globals()[name] = value
        return value
    module = aliases.alias_attribute(name)  # nullspace_formation.core and the like, as before the move
    if module is not None:
        return module
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(API))


__all__ = list(API)
