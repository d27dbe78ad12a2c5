"""RLlib: ``examples/rllib_ppo.py`` (the native vector env in each env runner) and
``examples/rllib_multiagent.py`` (one policy shared by the robots) train on a local Ray, with remote env
runners that build the env from its ``module:id`` (docs/integrations.md, "RLlib"). Runs where ray[rllib] is
installed (the CI job ``rllib``, in a virtual env of its own: ray pins gymnasium 1.2.2)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray.rllib", reason="the CI job 'rllib' installs ray[rllib]")

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _run(script: str, tmp_path: Path, *args: str) -> dict:
    out = tmp_path / f"{script}.json"
    proc = subprocess.run([sys.executable, str(EXAMPLES / script), "--iterations", "2", "--json", str(out), *args],
                          capture_output=True, text=True, timeout=1800)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return json.loads(out.read_text())


def test_rllib_ppo_on_the_native_vector_env_in_a_remote_env_runner(tmp_path):
    res = _run("rllib_ppo.py", tmp_path, "--env-runners", "1", "--envs-per-runner", "64", "--rollout", "32",
               "--count-first-episodes")  # fmt: skip
    rows = res["iterations"]
    # one runner x 64 environments x 32 steps per iteration; RLlib does not count NEXT_STEP's reset steps and
    # steps all environments until the count is reached, so up to 63 more
    assert all(64 * 32 <= row["env_steps"] < 64 * 33 for row in rows), [row["env_steps"] for row in rows]
    assert rows[1]["env_steps_total"] == rows[0]["env_steps"] + rows[1]["env_steps"]
    # stagger_episodes=True (the recipe's default, seeded by --seed): first episodes end from the first
    # iterations, and the callback's curve comes back through RLlib's metrics
    for row in rows:
        for key in ("episodes", "first_episodes", "return", "collision_rate", "success_rate"):
            assert key in row, key
        assert row["episodes"] == row["first_episodes"]  # --count-first-episodes: no whole episode yet
    ended = [row for row in rows if row["episodes"]]
    assert ended, "no staggered first episode ended in 2 x 32 steps of 64 environments"
    for row in ended:
        assert math.isfinite(row["return"]) and row["return"] <= 0.0
        assert 0.0 <= row["collision_rate"] <= 1.0 and 0.0 <= row["success_rate"] <= 1.0
    assert res["curve"] and res["curve"][-1]["episodes"] >= 1  # the final table's rows


def test_rllib_shared_policy_over_the_robots_in_a_remote_env_runner(tmp_path):
    res = _run("rllib_multiagent.py", tmp_path, "--env-runners", "1", "--rollout", "64")
    steps = [row["env_steps"] for row in res["iterations"]]
    assert all(s >= 64 for s in steps)
    assert all(row["formation_steps"] == row["env_steps"] for row in res["iterations"])  # one formation an env


def test_rllib_shared_policy_over_the_robots_of_a_batch_of_formations(tmp_path):
    """``--formations 8``: one env of 8 formations per runner (FormationsMultiAgentEnv); an env step steps all."""
    res = _run("rllib_multiagent.py", tmp_path, "--env-runners", "1", "--formations", "8", "--rollout", "16",
               "--max-episode-steps", "24")  # fmt: skip
    for row in res["iterations"]:
        assert row["env_steps"] >= 16 and row["formation_steps"] == 8 * row["env_steps"]
    assert res["iterations"][-1]["episode_return_mean"] is not None  # a lockstep episode of 24 steps ended
