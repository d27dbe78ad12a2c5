"""PPO on the decisions only: a rollout buffer that reads a choice env's steps as a semi-MDP.

With ``action_mode="choice"`` and a ``decision_gate`` the env asks for a pick only near obstacles; elsewhere its
action mask allows pick 0 alone and the paper's controller acts (:mod:`nullspace_formation.rl.choice`). A
masked policy's log-probability of a forced pick is 0 whatever its weights, so those steps carry no policy
gradient, but plain GAE still runs through them one step at a time, so that ``lambda`` decays the credit of a
decision over every forced step that follows it (``(gamma lambda)^k`` after ``k`` of them).

:class:`DecisionRolloutBuffer` (``MaskablePPO(rollout_buffer_class=DecisionRolloutBuffer)``, the extension
point SB3 provides for this) computes what the semi-MDP of the decisions has instead. For a decision at step
``t`` whose next decision comes ``k`` steps later, its reward is the discounted sum of the ``k`` rewards
between them and it bootstraps with ``gamma^k``:

    delta_t = sum_{i<k} gamma^i r_{t+i} + gamma^k V(s_{t+k}) - V(s_t),   A_t = delta_t + gamma^k lambda A_{t+k}

(no bootstrap past an episode's end). Forced steps have no advantage (0: no policy gradient from them) and one in
``forced_value_every`` of them is trained as a value sample, its target the discounted rewards to the next
decision plus ``gamma^k`` times its lambda-return, so that the value of the last state of a rollout, forced or
not, is learned. The others are left out of the minibatches: they would add nothing to the policy's loss and
little to the critic's (they are many and alike), and the update's cost is the samples it is given. The
advantages of the decisions are normalised over the rollout's decisions here, and the algorithm is built with
``normalize_advantage=False``: a minibatch's normalisation would count the forced zeros.

Rewards come per env step from SB3 (``VecNormalize`` scales them before they reach the buffer, and
``collect_rollouts`` adds ``gamma V(terminal)`` to a truncated step's reward), so the sums are of what PPO
would see. Requires the ``train`` extra and sb3-contrib.
"""

from __future__ import annotations

import numpy as np
import torch as th
from sb3_contrib.common.maskable.buffers import MaskableRolloutBuffer


def decision_steps(action_masks: np.ndarray) -> np.ndarray:
    """(T, E) whether each buffered step was a decision: more than one valid pick in its mask (T, E, C)."""
    return action_masks.sum(axis=-1) > 1.5


class DecisionRolloutBuffer(MaskableRolloutBuffer):
    """sb3-contrib's ``MaskableRolloutBuffer`` whose returns and advantages are those of the semi-MDP of the
    decisions (module docstring). ``decision_share`` after each rollout: the share of its steps that were
    decisions."""

    decision_share: float = 0.0
    #: one forced step in this many (by its index in the rollout) is a value sample
    forced_value_every: int = 8

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        last = last_values.clone().cpu().numpy().flatten()
        decide = decision_steps(self.action_masks)  # (T, E)
        gamma, lam = self.gamma, self.gae_lambda
        n_envs = self.n_envs
        # what lies after step t, seen from t + 1 onward: the discounted rewards up to the next decision (tail),
        # gamma^steps to it (reach, 0 past an episode's end), its value and its advantage
        tail = np.zeros(n_envs)
        reach = np.ones(n_envs)
        next_value, next_adv = last.copy(), np.zeros(n_envs)
        open_end = 1.0 - dones.astype(np.float64)  # the rollout's last state bootstraps like a decision
        reach *= open_end
        for t in reversed(range(self.buffer_size)):
            r, v = self.rewards[t].astype(np.float64), self.values[t].astype(np.float64)
            ahead = tail + reach * next_value  # sum_{i<k} gamma^i r_{t+1+i} + gamma^k V(next decision)
            delta = r + gamma * ahead - v
            adv = delta + gamma * reach * lam * next_adv
            self.advantages[t] = np.where(decide[t], adv, 0.0)
            # a forced step's value target: its rewards to the next decision, then that decision's lambda-return
            self.returns[t] = np.where(decide[t], adv + v, r + gamma * (tail + reach * (next_value + next_adv)))
            # seen from t: step t is the next decision, or one more step before it
            start = self.episode_starts[t].astype(bool)  # s_t began an episode: nothing before t reaches past it
            tail = np.where(decide[t], 0.0, r + gamma * tail)
            reach = np.where(decide[t], 1.0, gamma * reach)
            next_value = np.where(decide[t], v, next_value)
            next_adv = np.where(decide[t], adv, next_adv)
            # the step before t ended its episode at s_t: its future is not this one
            tail = np.where(start, 0.0, tail)
            reach = np.where(start, 0.0, reach)
            next_adv = np.where(start, 0.0, next_adv)
        n = int(decide.sum())
        self.decision_share = n / decide.size
        if n > 1:
            a = self.advantages[decide]
            self.advantages[decide] = (a - a.mean()) / (a.std() + 1e-8)

    def get(self, batch_size: int | None = None):
        """Minibatches of the decisions and of one forced step in :attr:`forced_value_every`, shuffled (the
        layout and the sample type of sb3-contrib's ``MaskableRolloutBuffer.get``)."""
        assert self.full, ""
        if not self.generator_ready:
            keep = decision_steps(self.action_masks)
            keep |= (np.arange(self.buffer_size)[:, None] + np.arange(self.n_envs)[None, :]) % self.forced_value_every == 0
            self._kept = np.flatnonzero(self.swap_and_flatten(keep[..., None])[:, 0])
            for name in ("observations", "actions", "values", "log_probs", "advantages", "returns", "action_masks"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        indices = np.random.permutation(self._kept)
        size = len(indices) if batch_size is None else batch_size
        for start in range(0, len(indices), size):
            yield self._get_samples(indices[start : start + size])
