#!/usr/bin/env python
"""PPO with RLlib (new API stack) on one formation: the native vector env in every env runner.

    python examples/rllib_ppo.py --env-runners 2 --envs-per-runner 64 --iterations 20
    python examples/rllib_ppo.py --address 127.0.0.1:6379 --env-runners 2    # join a running Ray cluster

Each env runner builds its envs with ``gym.make_vec("nullspace_formation:NullSpaceFormation-v0",
num_envs=..., vectorization_mode=VECTOR_ENTRY_POINT, **env_config)``: one batched core call steps all of a
runner's environments. The ``module:id`` form of the id makes gymnasium import the package in the runner
processes (on any node), which registers the env; the bare ``NullSpaceFormation-v0`` is unknown there.
RLlib's env runners expect gymnasium's default autoreset (``NEXT_STEP``), the native env's default.

Each iteration prints its env steps and their rate (env steps sampled by all runners, over the iteration's
wall time, PPO update included); ``--json`` writes them to a file.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import ray
from ray.rllib.algorithms.ppo import PPOConfig

ENV_ID = "nullspace_formation:NullSpaceFormation-v0"


def build_config(env_runners: int, envs_per_runner: int, rollout: int, env_config: dict) -> PPOConfig:
    batch = max(1, env_runners) * envs_per_runner * rollout
    return (
        PPOConfig()
        .environment(ENV_ID, env_config=env_config)
        .env_runners(num_env_runners=env_runners, num_envs_per_env_runner=envs_per_runner,
                     gym_env_vectorize_mode=gym.VectorizeMode.VECTOR_ENTRY_POINT, num_cpus_per_env_runner=1,
                     rollout_fragment_length=rollout)  # fmt: skip
        .learners(num_learners=0)  # the learner runs in this (driver) process
        .training(train_batch_size_per_learner=batch, minibatch_size=min(batch, 1024), num_epochs=4, lr=3e-4,
                  gamma=0.99, lambda_=0.95)  # fmt: skip
        .rl_module(model_config={"fcnet_hiddens": [64, 64], "fcnet_activation": "tanh"})
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--address", default=None,
                    help="Ray cluster to join (host:port of its head, or 'auto'); default: a local Ray")  # fmt: skip
    ap.add_argument("--env-runners", type=int, default=2, help="0: sample in the driver")
    ap.add_argument("--envs-per-runner", type=int, default=64)
    ap.add_argument("--rollout", type=int, default=64, help="steps of each env per runner and iteration")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--json", default=None, help="write the per-iteration steps and rates here")
    args = ap.parse_args()

    ray.init(address=args.address)
    env_config = {"scenario": args.scenario, "terminate_on_collision": False}
    algo = build_config(args.env_runners, args.envs_per_runner, args.rollout, env_config).build_algo()
    rows = []
    for it in range(args.iterations):
        t0 = time.perf_counter()
        result = algo.train()
        dt = time.perf_counter() - t0
        steps = int(result["env_runners"]["num_env_steps_sampled"])
        ret = result["env_runners"].get("episode_return_mean")
        sampling = result.get("timers", {}).get("env_runner_sampling_timer", float("nan"))  # RLlib's, smoothed
        rows.append({"iteration": it, "env_steps": steps, "seconds": dt, "env_steps_per_s": steps / dt,
                     "sampling_seconds": sampling, "episode_return_mean": ret})  # fmt: skip
        print(f"iteration {it}: {steps} env steps in {dt:.1f} s ({steps / dt:.0f} env steps/s with the update; "
              f"sampling {sampling:.2f} s), episode return mean {ret}", flush=True)  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "nodes": len(ray.nodes()), "iterations": rows}, f, indent=1)
    algo.stop()
    ray.shutdown()


if __name__ == "__main__":
    main()
