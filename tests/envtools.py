"""Shared helpers of the RL front-end tests (test_env, test_vector, test_sb3, test_robustness)."""

from __future__ import annotations

import dataclasses as dc
from typing import Any

import numpy as np

import nullspace_formation  # noqa: F401  (registers the env)
from nullspace_formation.scenarios.family import Family, load_any
from nullspace_formation.scenarios.scenario import Obstacle, Scenario, load

ENV_ID = "NullSpaceFormation-v0"


def crowded_family() -> Family:
    """The default family with 2-4 obstacles met 1-4 s into the episode, close to the path: random actions in
    ``direct`` mode collide often (episode ends by termination as well as by truncation)."""
    fam = load_any("random")
    obs = dc.replace(fam.obstacles, count=(2, 4), encounter_time_s=(1.0, 4.0), lateral_offset_m=(-0.3, 0.3),
                     min_start_distance_m=0.5)  # fmt: skip
    return dc.replace(fam, name="crowded", obstacles=obs)


def head_on_scenario() -> Scenario:
    """paper_exp1 with one obstacle coming straight at robot 1 at 0.5 m/s from 1.5 m: robots that stand still
    (``direct`` mode, zero action) are hit after about 2.3 s."""
    s = load("paper_exp1")
    x, y = s.formation.positions[0]
    ob = Obstacle(position=(x + 1.5, y), motion="linear", velocity=(-0.5, 0.0))
    return dc.replace(s, name="head_on", obstacles=(ob,))


def same(a: Any, b: Any) -> bool:
    """Bit-for-bit equality of two (nested dicts of) values."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return np.array_equal(np.asarray(a), np.asarray(b))


def fields(obs: np.ndarray, n: int, k: int = 4) -> dict[str, np.ndarray]:
    """The formation observation's fields by name (``FORMATION_OBSERVATION.unpack``), in float64."""
    from nullspace_formation.rl.observation import FORMATION_OBSERVATION

    return FORMATION_OBSERVATION.unpack(np.asarray(obs, dtype=np.float64), n, k)


def agent_fields(obs: np.ndarray, n: int, k: int = 4) -> dict[str, np.ndarray]:
    """An agent observation's fields by name (``AGENT_OBSERVATION.unpack``), in float64."""
    from nullspace_formation.rl.observation import AGENT_OBSERVATION

    return AGENT_OBSERVATION.unpack(np.asarray(obs, dtype=np.float64), n, k)


def not_numeric(info: dict[str, Any]) -> list[str]:
    """The keys of ``info`` whose value is not a number or a numeric array (bools count as numeric): nested
    dicts, strings and objects, which RL libraries cannot batch."""
    return [k for k, v in info.items() if np.asarray(v).dtype.kind not in "biuf"]
