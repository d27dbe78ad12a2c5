"""Stable-Baselines3: the block of docs/integrations.md ("Stable-Baselines3") trains PPO on the SB3 adapter."""

from __future__ import annotations

import numpy as np
import pytest
from docblocks import recipe

from nullspace_formation.rl.observation import obs_size

pytest.importorskip("stable_baselines3", reason="the 'train' extra installs Stable-Baselines3")


def test_sb3_recipe_trains():
    ns: dict = {}
    exec(compile(recipe("sb3"), "docs/integrations.md", "exec"), ns)
    model, venv, curve = ns["model"], ns["venv"], ns["curve"]
    assert model.num_timesteps == 65_536
    assert venv.num_envs == 16 and venv.observation_space.shape == (obs_size(3, 4),)
    # staggered first episodes: the 16 environments' episodes (500 steps after the cut-short first ones, which
    # the curve leaves out) end at different steps, so a row of 1,024 steps each ends other than a multiple of
    # 16 of them; in lockstep every row would end 16 or 32
    assert [r["env_steps"] for r in curve.rows] == [16_384, 32_768, 49_152, 65_536]
    assert any(r["episodes"] % 16 for r in curve.rows)
    for row in curve.rows:
        assert row["episodes"] > 0 and np.isfinite(row["return"])
        assert 0 <= row["collision_rate"] <= 1 and 0 <= row["success_rate"] <= 1
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (16, 6) and np.all(np.isfinite(action))
