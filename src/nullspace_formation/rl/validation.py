"""The checks of :class:`~.task.FormationTask`'s arguments (and so of ``gym.make``'s kwargs), before any work.

No silent coercion: a flag must be a bool, a count an integer (a Python or numpy integer, not ``3.7`` nor
``"4"``), a weight a finite number >= 0 (the rewards are costs, <= 0, as docs/env.md promises), and every
documented range is enforced. Errors are ``ValueError`` (``TypeError`` for a wrong type) naming the argument
and the value.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from .reward import REWARD_TERMS

#: The action modes (docs/env.md, "Action").
ACTION_MODES = ("residual", "direct", "choice")
#: The largest C of ``action_mode="choice"`` (a pick is one of C candidate residuals).
MAX_CANDIDATES = 1024
#: The reward weights (docs/env.md, "Rewards"): ``w_<term>`` of every term of :mod:`.reward`.
WEIGHTS = tuple(f"w_{term}" for term in REWARD_TERMS)


def _bad_type(name: str, want: str, value: Any) -> TypeError:
    return TypeError(f"{name} must be {want}, got {value!r} ({type(value).__name__})")


def check_bool(name: str, value: Any) -> bool:
    """``True`` / ``False`` (or a numpy bool); ``"no"``, ``0`` or ``None`` are errors."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise _bad_type(name, "True or False", value)


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (Python or numpy, not a bool, a float or a string) in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise _bad_type(name, "an integer", value)
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = f"in [{lo}, {hi}]" if lo is not None and hi is not None else (f">= {lo}" if lo is not None else f"<= {hi}")
        raise ValueError(f"{name} must be an integer {rng}, got {v}")
    return v


def check_robot_counts(name: str, values: Any) -> tuple[int, ...]:
    """One or more different formation sizes N, each an integer in [3, MAX_ROBOTS]."""
    from ..scenarios.family import MAX_ROBOTS

    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__") or len(values) == 0:
        raise ValueError(f"{name}: expected one or more different integers in [3, {MAX_ROBOTS}], got {values!r}")
    out = tuple(check_int(name, v, lo=3, hi=MAX_ROBOTS) for v in values)
    if len(set(out)) != len(out):
        raise ValueError(f"{name}: expected different integers in [3, {MAX_ROBOTS}], got {list(out)}")
    return out


def check_real(name: str, value: Any, lo: float = -math.inf, why: str = "") -> float:
    """A finite real number (not a bool nor a string) ``>= lo``; ``why`` is added to the message."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _bad_type(name, "a number", value)
    v = float(value)
    if not math.isfinite(v) or v < lo:
        raise ValueError(f"{name} must be finite" + (f" and >= {lo:g}" if lo > -math.inf else "") + why
                         + f", got {value!r}")  # fmt: skip
    return v


def check_task_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Check the keyword arguments of :class:`~.task.FormationTask` that are given (all but ``scenario``,
    which :func:`~..scenarios.family.load_any` checks); returns them converted to plain Python values."""
    from ..scenarios.family import MAX_ROBOTS

    out = dict(kwargs)
    if "num_envs" in kwargs:
        out["num_envs"] = check_int("num_envs", kwargs["num_envs"], lo=1)
    if "action_mode" in kwargs:
        mode = kwargs["action_mode"]
        if not isinstance(mode, str) or mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {mode!r}")
    if "residual_scale" in kwargs:
        out["residual_scale"] = check_real("residual_scale", kwargs["residual_scale"], lo=0.0)
    if kwargs.get("residual_gate") is not None:
        g = check_real("residual_gate", kwargs["residual_gate"], lo=0.0)
        if g == 0.0:
            raise ValueError("residual_gate must be None (off) or a distance > 0 m, got 0")
        if kwargs.get("action_mode", "residual") != "residual":
            raise ValueError("residual_gate scales residuals: it needs action_mode='residual'")
        out["residual_gate"] = g
    choice = kwargs.get("action_mode", "residual") == "choice"
    if kwargs.get("n_candidates") is not None:
        if not choice:
            raise ValueError("n_candidates is the number of picks of action_mode='choice'")
        out["n_candidates"] = check_int("n_candidates", kwargs["n_candidates"], lo=2, hi=MAX_CANDIDATES)
    if kwargs.get("decision_gate") is not None:
        if not choice:
            raise ValueError("decision_gate says where a pick of action_mode='choice' is asked for")
        out["decision_gate"] = check_real("decision_gate", kwargs["decision_gate"], lo=0.0)
        if out["decision_gate"] == 0.0:
            raise ValueError("decision_gate must be None (every step a decision) or a distance > 0 m, got 0")
    if "decision_lookahead" in kwargs:
        out["decision_lookahead"] = check_real("decision_lookahead", kwargs["decision_lookahead"], lo=0.0)
    if "observation_frame" in kwargs:
        from .frames import OBSERVATION_FRAMES

        frame = kwargs["observation_frame"]
        if not isinstance(frame, str) or frame not in OBSERVATION_FRAMES:
            raise ValueError(f"observation_frame must be one of {OBSERVATION_FRAMES}, got {frame!r}")
    if kwargs.get("n_robots") is not None:
        out["n_robots"] = check_int("n_robots", kwargs["n_robots"], lo=3, hi=MAX_ROBOTS)
    for w in WEIGHTS:
        if w in kwargs:
            out[w] = check_real(w, kwargs[w], lo=0.0, why=" (the reward weights weigh costs: rewards are <= 0)")
    for flag in ("terminate_on_collision", "fresh_outputs"):
        if flag in kwargs:
            out[flag] = check_bool(flag, kwargs[flag])
    if "n_nearest_obstacles" in kwargs:
        out["n_nearest_obstacles"] = check_int("n_nearest_obstacles", kwargs["n_nearest_obstacles"], lo=0)
    return out
