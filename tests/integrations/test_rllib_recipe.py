"""RLlib: ``examples/rllib_ppo.py`` (the native vector env in each env runner) and
``examples/rllib_multiagent.py`` (one policy shared by the robots) train on a local Ray, with remote env
runners that build the env from its ``module:id`` (docs/integrations.md, "RLlib"). Runs where ray[rllib] is
installed (the CI job ``rllib``, in a virtual env of its own: ray pins gymnasium 1.2.2)."""

from __future__ import annotations

import json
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
    res = _run("rllib_ppo.py", tmp_path, "--env-runners", "1", "--envs-per-runner", "4", "--rollout", "32")
    steps = [row["env_steps"] for row in res["iterations"]]
    assert steps == [4 * 32, 4 * 32]  # one runner x 4 environments x 32 steps per iteration


def test_rllib_shared_policy_over_the_robots_in_a_remote_env_runner(tmp_path):
    res = _run("rllib_multiagent.py", tmp_path, "--env-runners", "1", "--rollout", "64")
    steps = [row["env_steps"] for row in res["iterations"]]
    assert all(s >= 64 for s in steps)
