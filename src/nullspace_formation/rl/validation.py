"""The checks of :class:`~.task.FormationTask`'s arguments (and so of ``gym.make``'s kwargs), before any work.

No silent coercion: a flag must be a bool, a count an integer (a Python or numpy integer, not ``3.7`` nor
``"4"``), a number a finite real, and every numeric setting lies in its range of :data:`RANGES` (docs/env.md's
"Arguments" table states them, generated from it). The ranges keep every reward and observation finite and
of a meaningful size: a residual of ``1e300`` would make the next positions infinite, one of ``1e9`` rewards of
``-1e16``, ``n_nearest_obstacles=10**6`` an observation of millions of values. Errors are ``ValueError``
(``TypeError`` for a wrong type) naming the argument, its range and the value.
"""

from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..scenarios.family import MAX_ROBOTS, Family
from ..scenarios.scenario import Scenario
from .reward import REWARD_TERMS

#: The action modes (docs/env.md, "Action").
ACTION_MODES = ("residual", "direct", "choice")
#: The largest C of ``action_mode="choice"`` (a pick is one of C candidate residuals).
MAX_CANDIDATES = 1024
#: The reward weights (docs/env.md, "Rewards"): ``w_<term>`` of every term of :mod:`.reward`.
WEIGHTS = tuple(f"w_{term}" for term in REWARD_TERMS)


@dataclass(frozen=True)
class Range:
    """The accepted values of a numeric setting: integers or finite reals in ``[lo, hi]``, in ``unit``."""

    integer: bool
    lo: float
    hi: float
    unit: str = ""

    def text(self) -> str:
        """``an integer from 1 to 1,048,576``, ``a number from 0.001 to 100 m``: the docs' and the errors'
        wording."""
        def fmt(v: float) -> str:
            return f"{int(v):,}" if self.integer else f"{v:g}".replace("e+0", "e").replace("e+", "e")

        kind = "an integer" if self.integer else "a number"
        return f"{kind} from {fmt(self.lo)} to {fmt(self.hi)}" + (f" {self.unit}" if self.unit else "")

    def contains(self, v: float) -> bool:
        return self.lo <= v <= self.hi


#: A reward weight: the rewards are costs (<= 0, as docs/env.md promises), and 1e6 times the largest term
#: stays far inside float32, which SB3 hands its learners.
WEIGHT_RANGE = Range(False, 0.0, 1e6)
#: Every numeric setting of the task and of its front ends (``num_envs`` of the vector envs,
#: ``max_episode_steps``), inclusive.
RANGES: dict[str, Range] = {
    "num_envs": Range(True, 1, 2**20),
    "n_robots": Range(True, 3, MAX_ROBOTS),
    # a residual of 1 adds up to 10 times the robot's largest command (u_max, omega_max)
    "residual_scale": Range(False, 0.0, 10.0),
    # None is off; 1 m in the committed runs: below 1 mm or above 100 m a gate no longer tells near from far
    "residual_gate": Range(False, 0.001, 100.0, unit="m"),
    **{w: WEIGHT_RANGE for w in WEIGHTS},
    "n_nearest_obstacles": Range(True, 0, 64),
    # choice mode: C picks; where a pick is asked for (as residual_gate's distances), and how far ahead
    "n_candidates": Range(True, 2, MAX_CANDIDATES),
    "decision_gate": Range(False, 0.001, 100.0, unit="m"),
    "decision_lookahead": Range(False, 0.0, 60.0, unit="s"),
    # the longest scenario horizon (100,000 s at dt = 0.001 s, scenario RANGES)
    "max_episode_steps": Range(True, 1, 10**8),
}
#: The settings of :data:`RANGES` whose None means a default: the scenario's N, no gate, the scenario's horizon.
OPTIONAL = ("n_robots", "residual_gate", "n_candidates", "decision_gate", "max_episode_steps")
#: The bool settings (``stagger_episodes`` is the front ends': :class:`~..frontends.env.EpisodeStagger`).
FLAGS = ("terminate_on_collision", "fresh_outputs", "stagger_episodes")


def _bad_type(name: str, want: str, value: Any) -> TypeError:
    return TypeError(f"{name} must be {want}, got {value!r} ({type(value).__name__})")


def check_bool(name: str, value: Any) -> bool:
    """``True`` / ``False`` (or a numpy bool); ``"no"``, ``0`` or ``None`` are errors."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise _bad_type(name, "True or False", value)


def check_in_range(name: str, value: Any, r: Range, want: str | None = None) -> int | float:
    """``value`` as a plain int or float if it is one of ``r``'s (a Python or numpy number of the right kind,
    not a bool nor a string); a ``TypeError`` or ``ValueError`` saying ``name`` must be ``want`` (default
    ``r.text()``) otherwise."""
    want = want or r.text()
    if isinstance(value, bool) or not isinstance(value, numbers.Integral if r.integer else numbers.Real):
        raise _bad_type(name, want, value)
    v: int | float = int(value) if r.integer else float(value)
    if not (math.isfinite(v) and r.contains(v)):
        raise ValueError(f"{name} must be {want}, got {value!r}")
    return v


def check_setting(name: str, value: Any) -> int | float | None:
    """``value`` of the numeric setting ``name`` (a key of :data:`RANGES`), checked by :func:`check_in_range`;
    None stays None for an :data:`OPTIONAL` one (its default)."""
    if value is None and name in OPTIONAL:
        return None
    return check_in_range(name, value, RANGES[name], ("None or " if name in OPTIONAL else "") + RANGES[name].text())


def check_robot_counts(name: str, values: Any) -> tuple[int, ...]:
    """One or more different formation sizes N, each in ``RANGES["n_robots"]``."""
    r = RANGES["n_robots"]
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__") or len(values) == 0:
        raise ValueError(f"{name}: expected one or more different integers, each {r.text()}, got {values!r}")
    out = tuple(int(check_in_range(name, v, r)) for v in values)
    if len(set(out)) != len(out):
        raise ValueError(f"{name}: expected different integers, each {r.text()}, got {list(out)}")
    return out


def check_task_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Check the keyword arguments of :class:`~.task.FormationTask` that are given (``scenario`` by its type:
    :func:`~..scenarios.family.load_any` checks the file); returns them converted to plain Python values."""
    out = dict(kwargs)
    scenario = kwargs.get("scenario")
    if scenario is not None and not isinstance(scenario, (str, os.PathLike, Scenario, Family)):
        raise _bad_type("scenario", "None, a name, a path, a Scenario or a Family", scenario)
    if "action_mode" in kwargs:
        mode = kwargs["action_mode"]
        if not isinstance(mode, str) or mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {mode!r}")
    for name in RANGES:
        if name in kwargs:
            out[name] = check_setting(name, kwargs[name])
    if out.get("residual_gate") is not None and kwargs.get("action_mode", "residual") != "residual":
        raise ValueError("residual_gate scales residuals: it needs action_mode='residual'")
    choice = kwargs.get("action_mode", "residual") == "choice"
    if out.get("n_candidates") is not None and not choice:
        raise ValueError("n_candidates is the number of picks of action_mode='choice'")
    if out.get("decision_gate") is not None and not choice:
        raise ValueError("decision_gate says where a pick of action_mode='choice' is asked for")
    if "observation_frame" in kwargs:
        from .frames import OBSERVATION_FRAMES

        frame = kwargs["observation_frame"]
        if not isinstance(frame, str) or frame not in OBSERVATION_FRAMES:
            raise ValueError(f"observation_frame must be one of {OBSERVATION_FRAMES}, got {frame!r}")
    for flag in FLAGS:
        if flag in kwargs:
            out[flag] = check_bool(flag, kwargs[flag])
    return out
