"""The reward of the RL task: its terms declared once (:data:`REWARD`), and the per-environment kernel.

The reward per step is the sum of the weighted terms, each ``-w_<name> * value`` (``u_max``, ``omega_max``
from the robot table). :data:`REWARD` gives each term's name, default weight and formula; the task's keywords
``w_<name>`` and their checks, ``train.py``'s flags, ``info["reward_<name>"]``, the scorer's sums and the
docs' table (``python docs/make_docs.py``) come from it.

To add a term: a :class:`RewardTerm` in :data:`REWARD`, its value in :func:`reward_1`, and its test; then
``python docs/make_docs.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ..physics import config as C
from ..sim.core import EvaluationArrays

#: Clearance (m) below which the optional proximity term starts to cost.
PROXIMITY_MARGIN = 0.2


class RewardTerm(NamedTuple):
    """One term of the reward: ``-w_<name> * value``, ``weight`` the default of ``w_<name>``."""

    name: str
    weight: float
    value: str
    why: str = ""


#: The reward's terms, in the order of the ``terms`` columns.
REWARD = (
    RewardTerm("shape", 1.0, "`sum q~_f^2` (shape errors)", "the primary task: keep the formation's shape"),
    RewardTerm("posture", 1.0, "`x~_c^2 + y~_c^2 + theta~^2`", "the secondary task: track the reference posture"),
    RewardTerm("effort", 0.01, "`mean_i((u_i/u_max)^2 + (omega_i/omega_max)^2)`, `U` the commands applied",
               "keeps the commands inside the actuators' range"),
    RewardTerm("collision", 10.0, "1 at a collision (clearance < 0), else 0", "what the scorer counts as a collision"),
    RewardTerm("proximity", 0.0, f"`max(0, 1 - clearance / {PROXIMITY_MARGIN:g} m)`",
               "shapes a learner away from contact before it happens"),
    RewardTerm("residual", 0.0, "`mean_i(a_2i^2 + a_2i+1^2)`, `a` the action",
               "prices the action: in residual mode the size of the correction to the paper's controller, so a "
               "learner that pays for it keeps the baseline's tracking where no obstacle calls for a change"),
)  # fmt: skip
#: Names of the reward terms, in the order of the ``terms`` columns.
REWARD_TERMS = tuple(t.name for t in REWARD)
R_SHAPE, R_POSTURE, R_EFFORT, R_COLLISION, R_PROXIMITY, R_RESIDUAL = (
    REWARD_TERMS.index(name) for name in ("shape", "posture", "effort", "collision", "proximity", "residual"))
N_TERMS = len(REWARD)
#: The weight of each term by its keyword ``w_<term>``, with its default.
DEFAULT_WEIGHTS = {f"w_{t.name}": t.weight for t in REWARD}


def reward_table() -> str:
    """The docs' table of the terms (Markdown)."""
    rows = ["| term | value | default weight | why |", "|---|---|---|---|"]
    rows += [f"| `{t.name}` | {t.value} | `w_{t.name} = {t.weight:g}` | {t.why} |" for t in REWARD]
    return "\n".join(rows)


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
    """Reward and terms of environment ``b`` (:data:`REWARD`): ``inputs`` (B, R, 2) the commands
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
    # each term's value where REWARD puts its column
    terms[b, R_SHAPE] = sh
    terms[b, R_POSTURE] = po
    terms[b, R_EFFORT] = ef
    terms[b, R_COLLISION] = co
    terms[b, R_PROXIMITY] = px
    terms[b, R_RESIDUAL] = ac
    for j in range(N_TERMS):
        terms[b, j] = -weights[j] * terms[b, j]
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

