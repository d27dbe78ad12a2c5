"""Run by .ci/run inside a throwaway venv holding only the built wheel, from a directory outside the checkout."""

import gymnasium as gym

import nullspace_formation

assert "site-packages" in nullspace_formation.__file__, nullspace_formation.__file__
env = gym.make("NullSpaceFormation-v0", scenario="paper_exp1")
env.reset(seed=0)
_, reward, terminated, truncated, _ = env.step(env.action_space.sample())
print(f"gym.make + step: reward {reward:.4f}, terminated {terminated}, truncated {truncated}")
