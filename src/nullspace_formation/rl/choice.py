"""The ``choice`` action mode: a pick among C candidate residuals, and the decision gate that says where a pick
matters.

**Candidates.** Action ``c`` in ``Discrete(C)`` applies the residual ``candidates[c]`` (2N values in [-1, 1])
over the paper's controller, exactly as ``action_mode="residual"`` applies its action: ``U = U_c +
candidates[c] * residual_scale * U_max``. Candidate 0 is the zero residual, so action 0 *is* the paper's
controller (eq. 21). The others are drawn once, ``N(0, noise^2)`` per component and clipped to [-1, 1], the
way the observed planner draws its fixed candidates (``planner:fixed=1``: a horizon of ``draw_steps`` steps
drawn, the first held). With the defaults (C = 32, noise 0.5, seed 0, 20 steps) they are that planner's own
candidates (``planner:samples=32,horizon=20,fixed=1,observed=1``, the teacher of ``train.py --init-from``),
so the planner's cheapest candidate is an action of the env. Making them needs no rollout of the simulator.

**The decision gate.** ``decision_gate=D`` (m) asks for a pick only where an obstacle or free robot comes
within ``D`` of a robot in the next ``decision_lookahead`` seconds, every source moving on at its observed
velocity and every robot at the reference velocity (:func:`~.observation.nearest_source_distance` of the
observation the pick answers). Elsewhere the step is not a decision: the controller acts (candidate 0)
whatever the action, and :func:`action_masks` allows candidate 0 only, so that a masked learner
(sb3-contrib's ``MaskablePPO``) puts no probability, and no gradient, on a choice that changes nothing.
"""

from __future__ import annotations

import numpy as np

from .observation import nearest_source_distance

#: C when ``action_mode="choice"`` does not say: the observed planner's 32 candidates.
DEFAULT_CANDIDATES = 32
#: The standard deviation of the candidates' components, and the seed they are drawn from (the planner's).
CANDIDATE_NOISE, CANDIDATE_SEED = 0.5, 0
#: The fixed planner draws a horizon of this many steps per candidate and holds the first; drawing as many
#: keeps the generator's stream, so the table is the planner's number for number.
CANDIDATE_DRAW_STEPS = 20
#: Seconds ahead the decision gate looks when ``decision_lookahead`` does not say.
DEFAULT_LOOKAHEAD_S = 2.0


def candidate_table(count: int, action_size: int, noise: float = CANDIDATE_NOISE, seed: int = CANDIDATE_SEED,
                    draw_steps: int = CANDIDATE_DRAW_STEPS) -> np.ndarray:  # fmt: skip
    """(count, action_size) residuals in [-1, 1]: row 0 the zero residual (the paper's controller), the others
    ``N(0, noise^2)`` draws of ``seed``, clipped (the first step of ``draw_steps`` drawn per candidate)."""
    draws = np.random.default_rng(seed).normal(0.0, noise, size=(count, draw_steps, action_size))
    table = np.clip(draws[:, 0], -1.0, 1.0)
    table[0] = 0.0
    return table


def decisions(obs: np.ndarray, n: int, k: int, gate_m: float | None, lookahead_s: float) -> np.ndarray:
    """(B,) whether the observations (B, D) ask for a pick: everywhere without a gate, else where a source comes
    within ``gate_m`` of a robot in the next ``lookahead_s`` seconds (module docstring)."""
    if gate_m is None:
        return np.ones(len(obs), dtype=bool)
    return nearest_source_distance(obs, n, k, lookahead_s).min(axis=1) < gate_m


def action_masks(decide: np.ndarray, count: int) -> np.ndarray:
    """(B, C) the valid picks: all C where a pick is asked for (``decide`` (B,)), candidate 0 alone elsewhere."""
    masks = np.repeat(decide[:, None], count, axis=1)
    masks[:, 0] = True
    return masks


def check_choice_actions(actions: np.ndarray, num_envs: int, count: int) -> np.ndarray:
    """Picks (B,) int64 from ``actions`` of shape (B,) or (B, 1) (a scalar for B = 1), integers in [0, C):
    a ``ValueError`` names the expected shape, or the first pick out of range, or a non-integer dtype."""
    a = np.asarray(actions)
    if a.ndim == 0 and num_envs == 1:
        a = a.reshape(1)
    if a.shape == (num_envs, 1):
        a = a[:, 0]
    if a.shape != (num_envs,):
        raise ValueError(f"a choice action must have shape {(num_envs,) if num_envs > 1 else '() or (1,)'}: one "
                         f"pick per environment, got {a.shape}")  # fmt: skip
    if a.dtype.kind not in "iu":
        raise ValueError(f"a choice action must be integers (a pick in [0, {count})), got dtype {a.dtype}")
    bad = np.flatnonzero((a < 0) | (a >= count))
    if bad.size:
        where = "" if num_envs == 1 else f" at index {bad[0]}"
        raise ValueError(f"a choice action must be in [0, {count}), got {a[bad[0]]}{where}")
    return a.astype(np.int64)
