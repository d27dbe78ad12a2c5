#!/usr/bin/env python
"""PPO with RLlib (new API stack), one policy shared by every robot: the PettingZoo env as a MultiAgentEnv.

    python examples/rllib_multiagent.py --env-runners 2 --iterations 20
    python examples/rllib_multiagent.py --env-runners 1 --formations 64 --rollout 64 --iterations 20
    python examples/rllib_multiagent.py --address 127.0.0.1:6379    # join a running Ray cluster

Each robot ``robot_0 .. robot_{N-1}`` is an agent with its own observation and its own ``(u, omega)``
residual; all map to the one policy ``shared`` (parameter sharing), and each gets the team reward. By default
the env is ``nullspace_formation.parallel_env(**env_config)`` behind RLlib's ``ParallelPettingZooEnv``, one
formation per env; with ``--formations B`` it is
:class:`~nullspace_formation.frontends.rllib_formations.FormationsMultiAgentEnv`, B formations stepped in one
core call, whose agents ``f<b>_robot_<i>`` span them (RLlib's own ``num_envs_per_env_runner`` makes copies of
an env instead). Either is registered by name with ``register_env``: Ray ships the creator to the env runners,
which import the package to run it. ``--rollout`` counts env steps, each of which steps every formation of an
env; the rates printed count formation steps (agent steps / N).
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


def make_env(env_config: dict):
    """``ParallelPettingZooEnv`` of one formation, or with ``num_formations`` the batched multi-agent env."""
    if "num_formations" in env_config:
        from nullspace_formation.frontends.rllib_formations import FormationsMultiAgentEnv  # in the runner

        return FormationsMultiAgentEnv(env_config)
    import nullspace_formation  # in the env runner's process

    return ParallelPettingZooEnv(nullspace_formation.parallel_env(**env_config))


def build_config(env_runners: int, envs_per_runner: int, rollout: int, env_config: dict) -> PPOConfig:
    register_env(ENV_NAME, make_env)
    batch = max(1, env_runners) * envs_per_runner * rollout  # env steps; each has N agent steps per formation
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
    ap.add_argument("--formations", type=int, default=0,
                    help="B > 0: one env of B formations (FormationsMultiAgentEnv); 0: one PettingZoo formation")  # fmt: skip
    ap.add_argument("--rollout", type=int, default=256, help="env steps of each env per runner and iteration")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--max-episode-steps", type=int, default=None, help="default: the scenario's horizon")
    ap.add_argument("--json", default=None, help="write the per-iteration steps and rates here")
    args = ap.parse_args()

    ray.init(address=args.address)
    env_config = {"scenario": args.scenario, "terminate_on_collision": False}
    if args.max_episode_steps is not None:
        env_config["max_episode_steps"] = args.max_episode_steps
    if args.formations:
        env_config["num_formations"] = args.formations
    algo = build_config(args.env_runners, args.envs_per_runner, args.rollout, env_config).build_algo()
    rows = []
    for it in range(args.iterations):
        t0 = time.perf_counter()
        result = algo.train()
        dt = time.perf_counter() - t0
        runners = result["env_runners"]
        steps = int(runners["num_env_steps_sampled"])
        agent_steps = runners.get("num_agent_steps_sampled", {})
        robots = {str(agent).rsplit("_", 1)[-1] for agent in agent_steps}  # robot_<i>, f<b>_robot_<i>: N of them
        formation_steps = int(sum(agent_steps.values())) // max(1, len(robots))
        ret = runners.get("episode_return_mean")
        sampling = result.get("timers", {}).get("env_runner_sampling_timer", float("nan"))  # RLlib's, smoothed
        rows.append({"iteration": it, "env_steps": steps, "formation_steps": formation_steps, "seconds": dt,
                     "env_steps_per_s": steps / dt, "formation_steps_per_s": formation_steps / dt,
                     "sampling_seconds": sampling, "sampling_formation_steps_per_s": formation_steps / sampling,
                     "episode_return_mean": ret})  # fmt: skip
        print(f"iteration {it}: {steps} env steps, {formation_steps} formation steps in {dt:.1f} s "
              f"({formation_steps / dt:.0f} formation steps/s with the update; sampling {sampling:.2f} s, "
              f"{formation_steps / sampling:.0f} formation steps/s), episode return mean {ret}", flush=True)  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "nodes": len(ray.nodes()), "iterations": rows}, f, indent=1)
    algo.stop()
    ray.shutdown()


if __name__ == "__main__":
    main()
