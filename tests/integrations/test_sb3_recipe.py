"""Stable-Baselines3: the block of docs/integrations.md ("Stable-Baselines3") trains PPO on the SB3 adapter."""

from __future__ import annotations

import numpy as np
import pytest
from docblocks import recipe

pytest.importorskip("stable_baselines3", reason="the 'train' extra installs Stable-Baselines3")


def test_sb3_recipe_trains():
    ns: dict = {}
    exec(compile(recipe("sb3"), "docs/integrations.md", "exec"), ns)
    model, venv = ns["model"], ns["venv"]
    assert model.num_timesteps == 4096
    assert venv.num_envs == 16 and venv.observation_space.shape == (55,)
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (16, 6) and np.all(np.isfinite(action))
