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


def test_torchrl_vector_form_records_a_curve_of_staggered_episodes():
    """The vector form's curve (``main`` makes it so): TorchRL's resets keep the episodes staggered, and the
    curve has episodes in every row."""
    from nullspace_formation.tools.curve import LearningCurve

    example = load_example("torchrl_ppo")
    curve = LearningCurve(every=256, out=None)
    out = example.train("vector", frames=1024, frames_per_batch=256, num_envs=4, epochs=1, minibatch=64, seed=0,
                        curve=curve, max_episode_steps=HORIZON, terminate_on_collision=False,
                        stagger_episodes=True)  # fmt: skip
    assert out["frames"] == 1024
    assert [r["env_steps"] for r in curve.rows] == [256, 512, 768, 1024]
    assert all(r["episodes"] > 0 and np.isfinite(r["return"]) for r in curve.rows)
