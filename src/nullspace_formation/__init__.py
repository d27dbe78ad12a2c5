"""NullSpaceFormation: a formation of unicycle robots under the null-space controller of Leica et al.

``import nullspace_formation`` registers the gymnasium environment ``NullSpaceFormation-v0`` (when the
gymnasium front end is present). The physics lives in one batched core: :mod:`nullspace_formation.core`.
"""

from __future__ import annotations

__version__ = "0.1.0"

from .core import Batch, Evaluation, Log, State, advance, batch_from_scenarios, evaluate, rollout
from .scenario import Scenario, ScenarioError, load

__all__ = [
    "Batch", "Evaluation", "Log", "Scenario", "ScenarioError", "State",
    "advance", "batch_from_scenarios", "evaluate", "load", "rollout",
]  # fmt: skip
