"""The semi-MDP rollout buffer (tools/semi_mdp.py) against its formula written out decision by decision, and
against SB3's own GAE where every step is a decision."""

from __future__ import annotations

import numpy as np
import pytest

th = pytest.importorskip("torch")
pytest.importorskip("sb3_contrib")
from gymnasium import spaces  # noqa: E402
from stable_baselines3.common.buffers import RolloutBuffer  # noqa: E402

from nullspace_formation.tools.semi_mdp import DecisionRolloutBuffer  # noqa: E402

GAMMA, LAM = 0.9, 0.8


def _buffer(cls, rewards, values, starts, decide):
    t, e = rewards.shape
    buf = cls(t, spaces.Box(-1, 1, (1,)), spaces.Discrete(3), gae_lambda=LAM, gamma=GAMMA, n_envs=e)
    buf.reset()
    buf.rewards[:], buf.values[:], buf.episode_starts[:] = rewards, values, starts
    if hasattr(buf, "action_masks"):
        buf.action_masks[:] = 1.0
        buf.action_masks[..., 1:] = decide[..., None]
    return buf


def _reference(rewards, values, starts, decide, last, dones):
    """The module docstring's formula, one decision (or forced step) at a time: advantages (unnormalised) and
    value targets."""
    t_len, n_envs = rewards.shape
    adv, ret = np.zeros_like(rewards), np.zeros_like(rewards)
    for e in range(n_envs):
        for t in reversed(range(t_len)):
            g, disc, nxt = 0.0, 1.0, None
            for j in range(t, t_len):
                g += disc * rewards[j, e]
                disc *= GAMMA
                if j + 1 == t_len:
                    g += disc * last[e] * (1 - dones[e])
                    nxt = "end"
                    break
                if starts[j + 1, e]:
                    break
                if decide[j + 1, e]:
                    nxt = j + 1
                    break
            if decide[t, e]:
                more = disc * LAM * adv[nxt, e] if isinstance(nxt, int) else 0.0
                bootstrap = disc * values[nxt, e] if isinstance(nxt, int) else 0.0
                adv[t, e] = g + bootstrap - values[t, e] + more
                ret[t, e] = adv[t, e] + values[t, e]
            else:
                ret[t, e] = g + (disc * (values[nxt, e] + adv[nxt, e]) if isinstance(nxt, int) else 0.0)
    return adv, ret


def test_decisions_bootstrap_with_gamma_to_the_k_and_forced_steps_learn_values():
    rng = np.random.default_rng(0)
    t_len, n_envs = 12, 3
    rewards = rng.normal(size=(t_len, n_envs)).astype(np.float32)
    values = rng.normal(size=(t_len, n_envs)).astype(np.float32)
    decide = rng.random((t_len, n_envs)) < 0.4
    decide[0] = True
    starts = np.zeros((t_len, n_envs), dtype=np.float32)
    starts[0] = 1.0
    starts[7, 1] = 1.0  # an episode ends inside a forced stretch of env 1
    decide[6:8, 1] = False
    last, dones = rng.normal(size=n_envs).astype(np.float32), np.array([0.0, 0.0, 1.0])
    buf = _buffer(DecisionRolloutBuffer, rewards, values, starts, decide)
    buf.compute_returns_and_advantage(th.as_tensor(last), dones)
    adv, ret = _reference(rewards.astype(float), values.astype(float), starts, decide, last.astype(float), dones)
    np.testing.assert_allclose(buf.returns, ret, rtol=1e-5, atol=1e-5)
    a = adv[decide]
    np.testing.assert_allclose(buf.advantages[decide], (a - a.mean()) / (a.std() + 1e-8), rtol=1e-4, atol=1e-5)
    assert np.all(buf.advantages[~decide] == 0)
    assert buf.decision_share == pytest.approx(decide.mean())


def test_with_every_step_a_decision_it_is_sb3s_gae():
    rng = np.random.default_rng(1)
    rewards = rng.normal(size=(9, 2)).astype(np.float32)
    values = rng.normal(size=(9, 2)).astype(np.float32)
    starts = np.zeros((9, 2), dtype=np.float32)
    starts[[0, 4], [0, 1]] = 1.0
    decide = np.ones((9, 2), dtype=bool)
    last, dones = th.as_tensor(rng.normal(size=2).astype(np.float32)), np.array([0.0, 1.0])
    ours = _buffer(DecisionRolloutBuffer, rewards, values, starts, decide)
    sb3 = _buffer(RolloutBuffer, rewards, values, starts, decide)
    ours.compute_returns_and_advantage(last, dones)
    sb3.compute_returns_and_advantage(last, dones)
    np.testing.assert_allclose(ours.returns, sb3.returns, rtol=1e-5, atol=1e-6)
    a = sb3.advantages
    np.testing.assert_allclose(ours.advantages, (a - a.mean()) / (a.std() + 1e-8), rtol=1e-4, atol=1e-5)


def test_minibatches_hold_the_decisions_and_a_share_of_the_forced_steps():
    t_len, n_envs = 16, 2
    decide = np.zeros((t_len, n_envs), dtype=bool)
    decide[[0, 5, 6], 0] = True
    decide[[3, 9], 1] = True
    z = np.zeros((t_len, n_envs), dtype=np.float32)
    buf = _buffer(DecisionRolloutBuffer, z, z, z, decide)
    buf.observations[:, :, 0] = np.arange(t_len)[:, None] + 100 * np.arange(n_envs)[None, :]  # which step it is
    buf.full = True
    buf.compute_returns_and_advantage(th.zeros(n_envs), np.zeros(n_envs))
    got = np.concatenate([b.observations[:, 0].numpy() for b in buf.get(batch_size=5)])
    steps, envs = (got % 100).astype(int), (got // 100).astype(int)
    forced_kept = ((steps + envs) % buf.forced_value_every == 0) & ~decide[steps, envs]
    assert decide[steps, envs].sum() == decide.sum()  # every decision, once
    assert np.all(decide[steps, envs] | forced_kept) and len(set(got)) == len(got)
    assert forced_kept.sum() == sum(((t + e) % buf.forced_value_every == 0) and not decide[t, e]
                                    for t in range(t_len) for e in range(n_envs))  # fmt: skip
