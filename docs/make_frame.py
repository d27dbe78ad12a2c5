"""Render the frame of docs/env.md: ``docs/figures/env_frame.png``.

    .venv/bin/python docs/make_frame.py                               # paper_exp1, t = 8 s, zero residual
    .venv/bin/python docs/make_frame.py --scenario random --seed 3 --steps 150 --out /tmp/frame.png

The frame is ``env.render()`` of ``gym.make("NullSpaceFormation-v0", render_mode="rgb_array")`` after
``--steps`` steps of the zero action (the analytical controller).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from matplotlib import image as mpimg

import nullspace_formation  # noqa: F401  (registers the env)

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper_exp1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=80)
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures" / "env_frame.png"))
    args = ap.parse_args(argv)
    env = gym.make("NullSpaceFormation-v0", scenario=args.scenario, render_mode="rgb_array")
    env.reset(seed=args.seed)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(args.steps):
        _, _, terminated, truncated, _ = env.step(zero)
        if terminated or truncated:
            break
    frame = env.render()
    env.close()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    mpimg.imsave(out, frame)
    print(f"wrote {out} ({frame.shape[1]} x {frame.shape[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
