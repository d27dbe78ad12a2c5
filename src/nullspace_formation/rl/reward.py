"""The reward of the RL task: its terms, their weights by name, and the per-environment kernel.

Reward per step, the sum of the weighted terms (each term is ``-w_<name> * value``; ``u_max``, ``omega_max``
from the robot table):

=============  ===================================================  ==============
term           value                                                weight default
=============  ===================================================  ==============
``shape``      ``sum q~_f^2`` (shape errors)                        ``w_shape = 1``
``posture``    ``x~_c^2 + y~_c^2 + theta~^2``                       ``w_posture = 1``
``effort``     ``mean_i((u_i/u_max)^2 + (omega_i/omega_max)^2)``    ``w_effort = 0.01``
``collision``  1 at a collision (clearance < 0), else 0             ``w_collision = 10``
``proximity``  ``max(0, 1 - clearance / PROXIMITY_MARGIN)``         ``w_proximity = 0``
``residual``   ``mean_i(a_2i^2 + a_2i+1^2)``, the action ``a``         ``w_residual = 0``
=============  ===================================================  ==============

The proximity term (off by default) shapes a learner away from contact before it happens. The residual term
(off by default) prices the action itself: in residual mode it is the size of the correction to the paper's
controller, so a learner that pays for it keeps the baseline's tracking wherever no obstacle calls for a
change (a zero action is the baseline, bit for bit). A new term is
added here: its name in :data:`REWARD_TERMS`, its index constant, its default weight in
:data:`DEFAULT_WEIGHTS` and its value in :func:`reward_1` (and the table of ``docs/env.md``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..physics import config as C
from ..sim.core import EvaluationArrays

#: Names of the reward terms, in the order of the ``terms`` columns (the index constants below).
REWARD_TERMS = ("shape", "posture", "effort", "collision", "proximity", "residual")
R_SHAPE, R_POSTURE, R_EFFORT, R_COLLISION, R_PROXIMITY, R_RESIDUAL = 0, 1, 2, 3, 4, 5
N_TERMS = len(REWARD_TERMS)
#: The weight of each term by its keyword ``w_<term>``, with its default.
DEFAULT_WEIGHTS = {"w_shape": 1.0, "w_posture": 1.0, "w_effort": 0.01, "w_collision": 10.0, "w_proximity": 0.0,
                   "w_residual": 0.0}
#: Clearance (m) below which the optional proximity term starts to cost.
PROXIMITY_MARGIN = 0.2


def reward_weights(**weights: float) -> np.ndarray:
    """The weights as the kernel reads them: (N_TERMS,) float64 in the order of :data:`REWARD_TERMS`, from
    keywords ``w_<term>`` (the others at their defaults). ValueError for an unknown keyword or a non-finite
    weight."""
    unknown = set(weights) - set(DEFAULT_WEIGHTS)
    if unknown:
        raise ValueError(f"unknown reward weights {sorted(unknown)}; the terms are {list(DEFAULT_WEIGHTS)}")
    w = np.array([float(weights.get(f"w_{name}", DEFAULT_WEIGHTS[f"w_{name}"])) for name in REWARD_TERMS])
    if not np.all(np.isfinite(w)):
        raise ValueError(f"reward weights must be finite, got {w.tolist()}")
    return w


@njit(cache=True, inline="always")
def reward_1(b, n, inputs, acts, cfg, ev, weights, terms, reward):
    """Reward and terms of environment ``b`` (the module docstring's table): ``inputs`` (B, R, 2) the commands
    applied, ``acts`` (B, 2N) the actions (clipped to [-1, 1]), ``ev`` (:data:`~nullspace_formation.sim.core.EvaluationArrays`) the evaluation at the new state,
    ``weights`` of :func:`reward_weights`; writes ``terms[b]`` and ``reward[b]``."""
    m = 2 * n - 3
    sh = 0.0
    for r in range(m):
        sh += ev.qf_err[b, r] * ev.qf_err[b, r]
    po = ev.qp_err[b, 0] ** 2 + ev.qp_err[b, 1] ** 2 + ev.qp_err[b, 2] ** 2
    ef = 0.0
    for i in range(n):
        ef += (inputs[b, i, 0] / cfg[b, C.U_MAX]) ** 2 + (inputs[b, i, 1] / cfg[b, C.W_MAX]) ** 2
    ef /= n
    co = 1.0 if ev.collision[b] else 0.0
    clear = ev.clearance[b]
    px = max(0.0, 1.0 - clear / PROXIMITY_MARGIN) if clear < PROXIMITY_MARGIN else 0.0
    ac = 0.0
    for k in range(2 * n):
        ac += acts[b, k] * acts[b, k]
    ac /= n
    terms[b, R_SHAPE] = -weights[R_SHAPE] * sh
    terms[b, R_POSTURE] = -weights[R_POSTURE] * po
    terms[b, R_EFFORT] = -weights[R_EFFORT] * ef
    terms[b, R_COLLISION] = -weights[R_COLLISION] * co
    terms[b, R_PROXIMITY] = -weights[R_PROXIMITY] * px
    terms[b, R_RESIDUAL] = -weights[R_RESIDUAL] * ac
    r = terms[b, 0]  # (not 0.0 + ...: a sum of -0.0 terms stays -0.0)
    for j in range(1, N_TERMS):
        r += terms[b, j]
    reward[b] = r


@njit(cache=True)
def _reward_kernel(n, inputs, acts, cfg, ev_t, weights, terms, reward):
    ev = EvaluationArrays(*ev_t)
    for b in range(inputs.shape[0]):
        reward_1(b, n, inputs, acts, cfg, ev, weights, terms, reward)


def reward(inputs: np.ndarray, ev, batch, weights: np.ndarray, actions: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per-step reward (B,) and its weighted terms (B, N_TERMS) in the order of :data:`REWARD_TERMS`.

    ``inputs`` (B, R, 2) are the commands applied this step; ``ev`` the evaluation at the new state;
    ``weights`` of :func:`reward_weights`; ``actions`` (B, 2N) the actions taken (default zeros).
    """
    bsz = batch.size
    terms = np.empty((bsz, N_TERMS))
    rew = np.empty(bsz)
    acts = np.zeros((bsz, 2 * batch.n)) if actions is None else np.ascontiguousarray(actions, dtype=np.float64)
    _reward_kernel(batch.n, np.ascontiguousarray(inputs), acts, batch.cfg, ev.arrays(),
                   np.ascontiguousarray(weights, dtype=np.float64), terms, rew)  # fmt: skip
    return rew, terms

