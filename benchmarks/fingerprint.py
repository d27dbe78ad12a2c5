"""Fingerprint of the environments' outputs: one sha256 per output stream of seeded rollouts.

Two versions of the package that compute the same bits print the same JSON, so a refactoring that must not
change a number is checked by running this before and after and comparing (``--compare``)::

    python benchmarks/fingerprint.py --out /tmp/before.json         # on the old commit
    python benchmarks/fingerprint.py --compare /tmp/before.json     # on the new one: exit 1 on a difference

Rollouts (random actions in [-1, 1] from a fixed seed; autoreset, so episodes end and restart): the native
vector env on the default family at B = 1024 (the parallel kernels) and on ``realistic`` (sensing noise
and delay, dynamics) at B = 600; single envs on both and on the paper's first experiment; the PettingZoo
env. Hashed: observations, rewards, flags and every info array, step by step.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import gymnasium as gym
import numpy as np

import nullspace_formation  # noqa: F401  (registers the env)

ENV_ID = "NullSpaceFormation-v0"


class _Hashes:
    def __init__(self) -> None:
        self.h: dict[str, hashlib._Hash] = {}

    def add(self, key: str, value) -> None:
        if isinstance(value, dict):
            for k in sorted(value):
                self.add(f"{key}.{k}", value[k])
            return
        a = np.ascontiguousarray(np.asarray(value))
        h = self.h.setdefault(key, hashlib.sha256())
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())

    def digest(self) -> dict[str, str]:
        return {k: v.hexdigest()[:16] for k, v in sorted(self.h.items())}


def vector(scenario: str, num_envs: int, steps: int, seed: int) -> dict[str, str]:
    env = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", scenario=scenario)
    rng = np.random.default_rng(seed + 1)
    hs = _Hashes()
    obs, info = env.reset(seed=seed)
    hs.add("obs", obs)
    hs.add("info", info)
    for _ in range(steps):
        a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, rew, term, trunc, info = env.step(a)
        for key, v in (("obs", obs), ("reward", rew), ("terminated", term), ("truncated", trunc), ("info", info)):
            hs.add(key, v)
    env.close()
    return hs.digest()


def single(scenario: str, steps: int, seed: int) -> dict[str, str]:
    env = gym.make(ENV_ID, scenario=scenario)
    rng = np.random.default_rng(seed + 1)
    hs = _Hashes()
    obs, info = env.reset(seed=seed)
    hs.add("obs", obs)
    hs.add("info", info)
    for _ in range(steps):
        obs, rew, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        for key, v in (("obs", obs), ("reward", rew), ("terminated", term), ("truncated", trunc), ("info", info)):
            hs.add(key, v)
        if term or trunc:
            obs, info = env.reset()
            hs.add("reset_obs", obs)
    env.close()
    return hs.digest()


def multiagent(steps: int, seed: int) -> dict[str, str]:
    from nullspace_formation.frontends.pettingzoo_env import parallel_env

    env = parallel_env()
    rng = np.random.default_rng(seed + 1)
    hs = _Hashes()
    obs, info = env.reset(seed=seed)
    hs.add("obs", obs)
    for _ in range(steps):
        if not env.agents:
            obs, info = env.reset()
            hs.add("reset_obs", obs)
        acts = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        for key, v in (("obs", obs), ("reward", rew), ("terminated", term), ("truncated", trunc), ("info", info)):
            hs.add(key, v)
    env.close()
    return hs.digest()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="write the fingerprint JSON here")
    p.add_argument("--compare", help="a fingerprint JSON to compare with: exit 1 on a difference")
    p.add_argument("--steps", type=int, default=300)
    args = p.parse_args(argv)
    fp = {
        "vector_random_1024": vector("random", 1024, args.steps, 0),
        "vector_realistic_600": vector("realistic", 600, args.steps, 7),
        "single_random": single("random", 3 * args.steps, 3),
        "single_realistic": single("realistic", 3 * args.steps, 4),
        "single_paper_exp1": single("paper_exp1", args.steps, 5),
        "pettingzoo": multiagent(args.steps, 6),
    }
    text = json.dumps(fp, indent=1, sort_keys=True)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    if args.compare:
        with open(args.compare) as f:
            ref = json.load(f)
        bad = [f"{run}/{key}" for run in sorted(set(ref) | set(fp))
               for key in sorted(set(ref.get(run, {})) | set(fp.get(run, {})))
               if ref.get(run, {}).get(key) != fp.get(run, {}).get(key)]  # fmt: skip
        for b in bad:
            print("differs:", b)
        print(f"{len(bad)} streams differ" if bad else "identical")
        return 1 if bad else 0
    if not args.out:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
