"""TorchRL: ``examples/torchrl_ppo.py`` trains PPO on each form of the env (docs/integrations.md, "TorchRL"):
``GymEnv``, ``GymWrapper`` over the native vector env (``autoreset_mode=DISABLED``) and ``PettingZooWrapper``.
Runs where TorchRL is installed (the CI job ``integrations``)."""

from __future__ import annotations

import numpy as np
import pytest
from example_scripts import load_example

torchrl = pytest.importorskip("torchrl", reason="the CI job 'integrations' installs TorchRL")

HORIZON = 16


@pytest.mark.parametrize("form", ["single", "vector", "pettingzoo"])
def test_torchrl_ppo_trains_on_each_form(form):
    example = load_example("torchrl_ppo")
    out = example.train(form, frames=1024, frames_per_batch=256, num_envs=4, epochs=2, minibatch=64, seed=0,
                        max_episode_steps=HORIZON, terminate_on_collision=False)  # fmt: skip
    assert out["frames"] == 1024
    assert len(out["returns"]) == 4 and np.all(np.isfinite(out["returns"]))  # episodes ended in every batch
    data = out["last"]
    group = ("robot",) if form == "pettingzoo" else ()
    done = data["next", "done"].squeeze(-1)
    # every episode is HORIZON steps: TorchRL's own resets (DISABLED for the vector env) add no step
    steps = data["next", "step_count"].squeeze(-1)
    assert done.any() and (steps[done] == HORIZON).all() and (steps <= HORIZON).all()
    reward = data["next"][group + ("reward",)]
    assert np.isfinite(reward.numpy()).all() and (reward <= 0).all()  # costs
    if form == "pettingzoo":  # the team reward: every robot gets the same one
        assert (reward == reward[..., :1, :]).all()
