"""Tianshou: the adapter :class:`~nullspace_formation.frontends.tianshou.TianshouVectorEnv` and the recipe
``examples/tianshou_ppo.py`` (docs/integrations.md, "Tianshou").

The adapter's tests need no Tianshou: they drive it as Tianshou's ``Collector`` does (step the ready
environments, reset the finished ones by id in the step they end) and compare it bit for bit with single
envs. The training test runs where Tianshou is installed (the CI job ``integrations``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID, crowded_family, same

from nullspace_formation.frontends.tianshou import TianshouVectorEnv
from nullspace_formation.rl.observation import obs_size

ROOT = Path(__file__).resolve().parents[2]
B, HORIZON = 4, 30
KW = {"scenario": crowded_family(), "action_mode": "direct"}  # collisions and truncations both end episodes


def _adapter(**kw) -> TianshouVectorEnv:
    venv = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point", max_episode_steps=HORIZON, **kw)
    return TianshouVectorEnv(venv)


def test_collector_protocol_is_the_single_envs_bit_for_bit():
    env = _adapter(**KW)
    singles = [gym.make(ENV_ID, max_episode_steps=HORIZON, **KW) for _ in range(B)]
    assert len(env) == B and env.action_space == singles[0].action_space
    assert env.observation_space == singles[0].observation_space
    env.seed(11)
    obs, infos = env.reset()
    assert infos.shape == (B,) and infos.dtype == object
    for i, s in enumerate(singles):
        o, info = s.reset(seed=11 + i)
        assert np.array_equal(obs[i], o) and infos[i]["env_id"] == i
        assert same({k: v for k, v in infos[i].items() if k != "env_id"}, info)
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(3 * HORIZON):
        act = rng.uniform(-1, 1, (B, 6)).astype(np.float32)
        obs, rew, term, trunc, infos = env.step(act)
        for i, s in enumerate(singles):
            o, r, te, tr, info = s.step(act[i])
            assert np.array_equal(obs[i], o) and rew[i] == r and term[i] == te and trunc[i] == tr
            assert same({k: v for k, v in infos[i].items() if k != "env_id"}, info)
        done = np.flatnonzero(term | trunc)
        ends["terminated"] += int(term.sum())
        ends["truncated"] += int((trunc & ~term).sum())
        if done.size:  # the collector resets the finished ones at once: their next episode, no reset step
            obs_d, info_d = env.reset(env_id=done)
            assert obs_d.shape == (done.size, obs.shape[1]) and [d["env_id"] for d in info_d] == done.tolist()
            for j, i in enumerate(done):
                o, _ = singles[i].reset()
                assert np.array_equal(obs_d[j], o)
    assert ends["terminated"] > 0 and ends["truncated"] > 0
    env.close()


def test_a_subset_of_environments_steps_alone_in_its_results():
    env = _adapter()
    env.reset(seed=0)
    full = _adapter()
    full.reset(seed=0)
    act = np.full((2, 6), 0.5, np.float32)
    obs, rew, term, trunc, infos = env.step(act, id=[1, 3])
    fobs, frew, *_ = full.step(np.stack([np.zeros(6), act[0], np.zeros(6), act[1]]).astype(np.float32))
    assert obs.shape == (2, obs_size(3, 4)) and rew.shape == term.shape == trunc.shape == infos.shape == (2,)
    assert np.array_equal(obs, fobs[[1, 3]]) and np.array_equal(rew, frew[[1, 3]])
    assert [d["env_id"] for d in infos] == [1, 3]


def test_bad_input_is_named():
    with pytest.raises(TypeError, match="native vector env"):
        TianshouVectorEnv(gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID)]))
    env = _adapter()
    env.reset(seed=0)
    with pytest.raises(IndexError, match=r"\[0, 4\)"):
        env.step(np.zeros((1, 6), np.float32), id=[4])
    with pytest.raises(ValueError, match="1 actions for 2 environment ids"):
        env.step(np.zeros((1, 6), np.float32), id=[0, 1])
    with pytest.raises(ValueError, match="seed"):
        env.reset(env_id=[0], seed=3)


def test_tianshou_ppo_example_trains(tmp_path):
    pytest.importorskip("tianshou", reason="the CI job 'integrations' installs Tianshou")
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "tianshou_ppo.py"), "--num-envs", "8", "--epochs", "2",
         "--epoch-steps", "1024", "--collect-steps", "512", "--test-episodes", "2", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=1800,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert "env steps" in out.stdout and (tmp_path / "policy.pth").exists()
    assert "| env steps | episodes | return | collision rate | success rate |" in out.stdout  # the curve
