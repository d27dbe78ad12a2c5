"""NullSpaceFormation: a formation of unicycle robots under the null-space controller of Leica et al.

``import nullspace_formation`` registers the gymnasium environment ``NullSpaceFormation-v0`` and tells numba
where this package's compiled kernels cache (:mod:`nullspace_formation.sim.runtime`); nothing else: no file
is deleted, no environment variable or process-wide setting is changed, and the names below are imported
when first used. The physics lives in one batched core: :mod:`nullspace_formation.sim.core`.
"""

from __future__ import annotations

from importlib import import_module

from .sim.runtime import configure_threads, install_kernel_cache

__version__ = "0.1.0"

# before any of the package's compiled functions is defined: they cache through this locator
install_kernel_cache()

try:  # the gymnasium front end is a core dependency; registering must never break a physics-only import
    from .registration import ENV_ID, register_envs

    register_envs()
except ImportError:  # pragma: no cover
    ENV_ID = "NullSpaceFormation-v0"

#: public name -> module it lives in, imported on first access
_LAZY = {
    "batch_from_scenarios": ".scenarios.batching",
    "Scenario": ".scenarios.scenario",
    "ScenarioError": ".scenarios.scenario",
    "load": ".scenarios.scenario",
    **{name: ".sim.core" for name in ("Batch", "Evaluation", "Log", "State", "advance", "evaluate", "rollout")},
}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


def parallel_env(**kwargs):
    """A PettingZoo ``ParallelEnv`` in which each robot is an agent (see :mod:`nullspace_formation.frontends.pettingzoo_env`)."""
    from .frontends.pettingzoo_env import parallel_env as _parallel_env

    return _parallel_env(**kwargs)


__all__ = [
    "ENV_ID", "Batch", "Evaluation", "Log", "Scenario", "ScenarioError", "State",
    "advance", "batch_from_scenarios", "configure_threads", "evaluate", "load", "parallel_env", "rollout",
]  # fmt: skip
