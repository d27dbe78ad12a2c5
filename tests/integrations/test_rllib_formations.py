"""RLlib: B formations as one ``MultiAgentEnv`` (``frontends.rllib_formations``): formation ``b`` plays the
PettingZoo env's episodes seeded ``s + b`` bit for bit, its robots leave the dicts when it ends, the episode ends
when every formation has, and bad actions are errors naming the problem. Runs where ray[rllib] is installed
(the CI job ``rllib``)."""

from __future__ import annotations

import numpy as np
import pytest
from envtools import crowded_family

pytest.importorskip("ray.rllib", reason="the CI job 'rllib' installs ray[rllib]")

from nullspace_formation.frontends.pettingzoo_env import parallel_env  # noqa: E402
from nullspace_formation.frontends.rllib_formations import FormationsMultiAgentEnv  # noqa: E402

B, N, HORIZON = 4, 3, 30
KW = {"scenario": crowded_family(), "action_mode": "direct"}  # collisions end formations early


def test_formations_are_the_pettingzoo_envs_bit_for_bit():
    env = FormationsMultiAgentEnv({"num_formations": B, "max_episode_steps": HORIZON, **KW})
    singles = [parallel_env(max_episode_steps=HORIZON, **KW) for _ in range(B)]
    assert env.possible_agents[:4] == ["f0_robot_0", "f0_robot_1", "f0_robot_2", "f1_robot_0"]
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    for episode in range(3):  # the second reset is unseeded: each formation goes on with its own stream
        obs, infos = env.reset(seed=9 if episode == 0 else None)
        first = [s.reset(seed=9 + b if episode == 0 else None)[0] for b, s in enumerate(singles)]
        assert sorted(obs) == sorted(env.possible_agents) == sorted(infos)
        assert all(np.array_equal(obs[f"f{b}_robot_{i}"], first[b][f"robot_{i}"]) for b in range(B) for i in range(N))
        for _ in range(HORIZON):
            acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
            obs, rew, term, trunc, infos = env.step(acts)
            for b, s in enumerate(singles):
                mine = [f"f{b}_robot_{i}" for i in range(N)]
                if not s.agents:  # the formation ended: its robots are in no dict
                    assert not any(a in d for a in mine for d in (obs, rew, term, trunc, infos))
                    continue
                o, r, te, tr, _ = s.step({f"robot_{i}": acts[mine[i]] for i in range(N)})
                for i, a in enumerate(mine):
                    k = f"robot_{i}"
                    assert np.array_equal(obs[a], o[k]) and rew[a] == r[k] and term[a] == te[k] and trunc[a] == tr[k]
                if te["robot_0"] or tr["robot_0"]:
                    ends["terminated" if te["robot_0"] else "truncated"] += 1
                    assert not any(a in env.agents for a in mine)
            ended = not any(s.agents for s in singles)
            assert (term["__all__"] or trunc["__all__"]) == ended
            if ended:
                break
        assert ended and not env.agents
    assert ends["terminated"] > 0 and ends["truncated"] > 0  # collisions, and the horizon
    with pytest.raises(RuntimeError, match="every formation has ended; call reset"):
        env.step({})


def test_bad_actions_are_errors_naming_the_problem():
    with pytest.raises(ValueError, match="num_formations must be an integer >= 1"):
        FormationsMultiAgentEnv({"num_formations": 0})
    with pytest.raises(ValueError, match="action_mode 'residual' or 'direct'"):
        FormationsMultiAgentEnv({"num_formations": 2, "action_mode": "choice"})
    env = FormationsMultiAgentEnv({"num_formations": 2, "max_episode_steps": HORIZON})
    env.reset(seed=0)
    zero = {a: np.zeros(2, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="unknown agent 'robot_0'"):
        env.step({**zero, "robot_0": np.zeros(2)})
    with pytest.raises(ValueError, match=r"action of f1_robot_2 must have shape \(2,\), got \(3,\)"):
        env.step({**zero, "f1_robot_2": np.zeros(3)})
    with pytest.raises(ValueError, match=r"actions missing for agents \['f0_robot_1'\]"):
        env.step({a: v for a, v in zero.items() if a != "f0_robot_1"})
    with pytest.raises(ValueError, match="unknown options"):
        env.reset(options={"reset_mask": None})
