"""TorchRL: ``examples/torchrl_ppo.py`` trains PPO on each form of the env (docs/integrations.md, "TorchRL"):
``GymEnv``, ``GymWrapper`` over the native vector env (``autoreset_mode=DISABLED``) and ``PettingZooWrapper``.
Runs where TorchRL is installed (the CI job ``integrations``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from example_scripts import load_example

torchrl = pytest.importorskip("torchrl", reason="the CI job 'integrations' installs TorchRL")

HORIZON = 16
ROOT = Path(__file__).resolve().parents[2]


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
    """The vector form's script, run as a process: TorchRL's resets keep the episodes staggered, and the curve
    has episodes in every row."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "torchrl_ppo.py"), "--form", "vector", "--num-envs", "4",
         "--frames", "1024", "--frames-per-batch", "256", "--max-episode-steps", str(HORIZON)],
        capture_output=True, text=True, timeout=1800,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    rows = [line for line in out.stdout.splitlines() if line.startswith("env steps ")]
    assert [line.split("|")[0].split()[-1] for line in rows] == ["128", "256", "384", "512", "640", "768", "896",
                                                                 "1,024"]  # fmt: skip
    assert all("episodes" in line for line in rows)  # none says "no episode ended"
    assert "first -> last row" in out.stdout
