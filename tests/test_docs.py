"""The README's code runs as written (the PPO call shortened to a few steps)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_readme_python_blocks_run():
    src = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", src, re.S)
    assert len(blocks) >= 3
    code = "\n".join(blocks)
    assert 'PPO("MlpPolicy", venv).learn(100_000)' in code
    code = code.replace('PPO("MlpPolicy", venv).learn(100_000)', 'PPO("MlpPolicy", venv, n_steps=32, batch_size=64).learn(512)')
    code = code.replace("num_envs=1024", "num_envs=16")
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)
    assert ns["frame"].shape == (600, 600, 3) and ns["frame"].dtype == np.uint8
    assert ns["obs"] is not None and not ns["env"].agents  # the PettingZoo loop ran to the episode's end


def test_env_md_shows_autoreset_mode_for_both_vector_forms():
    """docs/env.md's autoreset block runs as written (fewer environments): the native vector env takes
    ``autoreset_mode`` with the env's kwargs, gymnasium's SyncVectorEnv in ``vector_kwargs``; both report it."""
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    text = (ROOT / "docs" / "env.md").read_text()
    block = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if 'vector_kwargs={"autoreset_mode"' in b)
    assert 'vectorization_mode="vector_entry_point",\n                    autoreset_mode=' in block
    ns: dict = {}
    forms = []
    for line_block in block.replace("num_envs=64", "num_envs=2").split("\n\n")[1:]:
        exec(compile("from gymnasium.vector import AutoresetMode\nimport gymnasium as gym\nimport nullspace_formation\n"
                     + line_block, "env.md", "exec"), ns)  # fmt: skip
        forms.append(ns["envs"])
    native, sync = forms
    assert isinstance(sync, gym.vector.SyncVectorEnv) and not isinstance(native, gym.vector.SyncVectorEnv)
    for envs in forms:
        assert envs.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
        envs.close()
    with pytest.raises(gym.error.Error, match="vector_kwargs"):  # what the docs warn about, both ways round
        gym.make_vec("NullSpaceFormation-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})  # fmt: skip
    with pytest.raises(TypeError, match="autoreset_mode"):
        gym.make_vec("NullSpaceFormation-v0", num_envs=2, vectorization_mode="sync", autoreset_mode=AutoresetMode.SAME_STEP)


def test_every_test_the_reliability_page_names_exists():
    """docs/reliability.md names the test behind each promise: each is a test function of that module."""
    text = (ROOT / "docs" / "reliability.md").read_text()
    refs = re.findall(r"`(tests/test_\w+\.py)::(test_\w+)`", text)
    assert len(refs) >= 40
    missing = [f"{f}::{name}" for f, name in refs if not re.search(rf"^def {name}\(", (ROOT / f).read_text(), re.M)]
    assert not missing, f"docs/reliability.md names tests that do not exist: {missing}"
