"""NullSpaceFormation: a formation of unicycle robots under the null-space controller of Leica et al.

``import nullspace_formation`` registers the gymnasium environment ``NullSpaceFormation-v0`` (when the
gymnasium front end is present). The physics lives in one batched core: :mod:`nullspace_formation.core`.
"""

from __future__ import annotations

__version__ = "0.1.0"

from .core import Batch, Evaluation, Log, State, advance, batch_from_scenarios, evaluate, rollout
from .scenario import Scenario, ScenarioError, load

try:  # the gymnasium front end is a core dependency; registering must never break a physics-only import
    from .registration import ENV_ID, register_envs

    register_envs()
except ImportError:  # pragma: no cover
    ENV_ID = "NullSpaceFormation-v0"



def parallel_env(**kwargs):
    """A PettingZoo ``ParallelEnv`` in which each robot is an agent (see :mod:`nullspace_formation.parallel`)."""
    from .parallel import parallel_env as _parallel_env

    return _parallel_env(**kwargs)


__all__ = [
    "ENV_ID", "Batch", "Evaluation", "Log", "Scenario", "ScenarioError", "State",
    "advance", "batch_from_scenarios", "evaluate", "load", "parallel_env", "rollout",
]  # fmt: skip
