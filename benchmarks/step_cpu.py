"""CPU time per env-step of the single env and the native vector env, for A/B comparisons on a shared machine.

Wall-clock throughput (``benchmarks/throughput.py``) swings with the other processes on a busy machine; the
CPU time that this process spends per step (``time.process_time``: every thread of the process) swings much
less. Run it on the two versions alternately and compare the medians::

    python benchmarks/step_cpu.py --rounds 5          # prints one JSON line

Workload as ``throughput.py``: ``envs/bench_3obs.toml``, residual mode, random actions from a pool.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import gymnasium as gym
import numpy as np

import nullspace_formation  # noqa: F401  (registers the env)

ENV_ID = "NullSpaceFormation-v0"


def cpu_per_step(step, steps: int) -> float:
    t = time.process_time()
    for i in range(steps):
        step(i)
    return (time.process_time() - t) / steps


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--single-steps", type=int, default=3000)
    p.add_argument("--vector-steps", type=int, default=40)
    p.add_argument("--num-envs", type=int, default=4096)
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    env = gym.make(ENV_ID, scenario="bench_3obs")
    env.reset(seed=0)
    pool = rng.uniform(-1, 1, (16, *env.action_space.shape)).astype(np.float32)

    def single(i):
        _, _, term, trunc, _ = env.step(pool[i % 16])
        if term or trunc:
            env.reset()

    venv = gym.make_vec(ENV_ID, num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                        scenario="bench_3obs")  # fmt: skip
    venv.reset(seed=0)
    vpool = rng.uniform(-1, 1, (4, *venv.action_space.shape)).astype(np.float32)

    def vector(i):
        venv.step(vpool[i % 4])

    single(0)
    vector(0)  # compile or load the kernels
    s, v = [], []
    for _ in range(args.rounds):
        s.append(cpu_per_step(single, args.single_steps))
        v.append(cpu_per_step(vector, args.vector_steps) / args.num_envs)
    print(json.dumps({"single_us_per_step": round(statistics.median(s) * 1e6, 3),
                      f"vector{args.num_envs}_us_per_env_step": round(statistics.median(v) * 1e6, 4),
                      "single_all": [round(x * 1e6, 3) for x in s],
                      "vector_all": [round(x * 1e6, 4) for x in v]}))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
