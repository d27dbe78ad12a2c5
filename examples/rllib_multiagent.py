#!/usr/bin/env python
"""PPO with RLlib (new API stack), one policy shared by every robot: the PettingZoo env as a MultiAgentEnv.

    python examples/rllib_multiagent.py --env-runners 2 --iterations 20
    python examples/rllib_multiagent.py --address 127.0.0.1:6379    # join a running Ray cluster

Each robot ``robot_0 .. robot_{N-1}`` is an agent with its own observation and its own ``(u, omega)``
residual; all map to the one policy ``shared`` (parameter sharing), and each gets the team reward. The env
is ``nullspace_formation.parallel_env(**env_config)`` behind RLlib's ``ParallelPettingZooEnv``, registered by
name with ``register_env``: Ray ships the creator to the env runners, which import the package to run it.
"""

from __future__ import annotations

import argparse
import json
import time

import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

ENV_NAME = "nullspace_formation_robots"


def make_env(env_config: dict) -> ParallelPettingZooEnv:
    import nullspace_formation  # in the env runner's process

    return ParallelPettingZooEnv(nullspace_formation.parallel_env(**env_config))


def build_config(env_runners: int, envs_per_runner: int, rollout: int, env_config: dict) -> PPOConfig:
    register_env(ENV_NAME, make_env)
    batch = max(1, env_runners) * envs_per_runner * rollout  # env steps; each has N agent steps
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .env_runners(num_env_runners=env_runners, num_envs_per_env_runner=envs_per_runner,
                     num_cpus_per_env_runner=1, rollout_fragment_length=rollout)  # fmt: skip
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, episode, **kw: "shared")
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"shared": RLModuleSpec()}),
                   model_config={"fcnet_hiddens": [64, 64], "fcnet_activation": "tanh"})  # fmt: skip
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=batch, minibatch_size=min(batch, 512), num_epochs=4, lr=3e-4)
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--address", default=None,
                    help="Ray cluster to join (host:port of its head, or 'auto'); default: a local Ray")  # fmt: skip
    ap.add_argument("--env-runners", type=int, default=2, help="0: sample in the driver")
    ap.add_argument("--envs-per-runner", type=int, default=1)
    ap.add_argument("--rollout", type=int, default=256, help="env steps of each env per runner and iteration")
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
