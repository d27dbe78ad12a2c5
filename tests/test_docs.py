"""The README's code runs as written (the PPO call shortened to a few steps)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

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
