"""skrl: ``examples/skrl_ppo.py`` trains PPO on the native vector env and stores no reset step
(docs/integrations.md, "skrl"). Runs where skrl is installed (the CI job ``integrations``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID
from example_scripts import load_example

skrl = pytest.importorskip("skrl", reason="the CI job 'integrations' installs skrl")

B, HORIZON, ROLLOUT = 4, 20, 64


def test_skrl_ppo_trains_and_stores_each_episode_once(tmp_path):
    from skrl import config

    example = load_example("skrl_ppo")
    agent = example.train(num_envs=B, timesteps=ROLLOUT, rollouts=ROLLOUT, seed=3, out=str(tmp_path),
                          max_episode_steps=HORIZON, terminate_on_collision=False)  # fmt: skip
    assert not np.allclose(agent.policy.log_std_parameter.detach().numpy(), -2.0)  # a PPO update ran
    mem = agent.memory
    done = (mem.get_tensor_by_name("terminated") | mem.get_tensor_by_name("truncated")).numpy()[..., 0]
    obs = mem.get_tensor_by_name("observations").numpy()
    assert done.shape == (ROLLOUT, B)
    for i in range(B):
        # each stored episode is HORIZON transitions long: the step after an end starts the next episode
        assert np.flatnonzero(done[:, i]).tolist() == [HORIZON - 1, 2 * HORIZON - 1, 3 * HORIZON - 1]
        # and its observation is the next episode's first one, as a single env seeded alike plays it
        single = gym.make(ENV_ID, max_episode_steps=HORIZON, terminate_on_collision=False)
        first, _ = single.reset(seed=config.torch.key + i)
        second, _ = single.reset()
        assert np.array_equal(obs[0, i], first) and np.array_equal(obs[HORIZON, i], second)
