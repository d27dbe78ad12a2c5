#!/usr/bin/env python
"""PPO with RLlib (new API stack) on one formation: the native vector env in every env runner.

    python examples/rllib_ppo.py --env-runners 2 --envs-per-runner 64 --iterations 20
    python examples/rllib_ppo.py --address 127.0.0.1:6379 --env-runners 2    # join a running Ray cluster

Each env runner builds its envs with ``gym.make_vec("nullspace_formation:NullSpaceFormation-v0",
num_envs=..., vectorization_mode=VECTOR_ENTRY_POINT, **env_config)``: one batched core call steps all of a
runner's environments. The ``module:id`` form of the id makes gymnasium import the package in the runner
processes (on any node), which registers the env; the bare ``NullSpaceFormation-v0`` is unknown there.
RLlib's env runners expect gymnasium's default autoreset (``NEXT_STEP``), the native env's default.

The learning curve: the callback :class:`LearningCurveCallback` runs in the env runners and, as each episode
ends, logs its return, whether it collided and whether it succeeded (the scorer's definition, as
``nullspace_formation.tools.curve`` records it) into RLlib's metrics, which bring them back to this process.
``env_config`` has ``stagger_episodes=True`` (``--no-stagger`` turns it off): the first episode of each
environment ends after a seeded number of steps 1..horizon, so that the environments' episodes end spread
over the iterations instead of all together every horizon. Those cut-short first episodes are left out of the
curve (``--count-first-episodes`` counts them), so its rows start once the first whole episodes end (one
horizon, 500 steps per environment for the ``random`` family, in). Each iteration prints its env steps and
their rate (env steps sampled by all runners, over the iteration's wall time, PPO update included) and the
episodes that ended in it: their number, mean return, collision rate and success rate; at the end a Markdown
table of a few rows (each the episodes of a run of iterations) and the first -> last row line. ``--json``
writes the iterations to a file.

The policy: RLlib's default PPO module with a state-independent log-std (``free_log_std``) that starts at
``--log-std-init`` (-1.5, std 0.22): in the default ``residual`` action mode the zero action is the
analytical controller, so a small initial exploration starts near it.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import gymnasium as gym
import numpy as np
import ray
import torch
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core import DEFAULT_MODULE_ID

from nullspace_formation.tools.curve import curve_table, episode_outcome

ENV_ID = "nullspace_formation:NullSpaceFormation-v0"
CURVE = "nsf_curve"  # the callback's metrics: result["env_runners"][CURVE][population][one of SUMS]
SUMS = ("episodes", "return", "collided", "success")


class LearningCurveCallback(RLlibCallback):
    """In each env runner: every ended episode's return, collided and success into the runner's metrics.

    An episode reaches ``on_episode_end`` in chunks (RLlib cuts the ongoing episodes at every ``sample()``);
    the earlier ones come as ``prev_episode_chunks``. Each chunk's infos start with the info of its first
    observation (the reset's, or the last step of the chunk before), then one per step. Logged as sums
    (``reduce="sum"``, per iteration and over the runners), so that the driver's means weigh every episode
    alike; the first episode of each sub-environment goes to the ``first`` population, the others to
    ``whole``."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._ended: set[int] = set()  # the sub-environments whose first episode has ended

    def on_episode_end(self, *, episode, prev_episode_chunks=None, metrics_logger=None, env=None, env_index,
                       **kwargs) -> None:  # fmt: skip
        chunks = [*(prev_episode_chunks or []), episode]
        infos = [info for c in chunks for info in c.get_infos()[1:]]
        ret = float(sum(c.get_return() for c in chunks))
        dt = float(env.unwrapped.task.dt)  # the native vector env's step: the 10 s success window
        collided, success = episode_outcome(np.array([i["collision"] for i in infos]),
                                            np.stack([i["shape_error"] for i in infos]),
                                            np.stack([i["posture_error"] for i in infos]), dt)  # fmt: skip
        population = "whole" if env_index in self._ended else "first"
        self._ended.add(env_index)
        for name, value in (("episodes", 1.0), ("return", ret), ("collided", float(collided)),
                            ("success", float(success))):  # fmt: skip
            metrics_logger.log_value((CURVE, population, name), value, reduce="sum")


def build_config(env_runners: int, envs_per_runner: int, rollout: int, env_config: dict, seed: int | None = 0,
                 lr: float = 3e-4, num_epochs: int = 4, minibatch: int = 1024,
                 vf_clip: float = 1e4) -> PPOConfig:  # fmt: skip
    batch = max(1, env_runners) * envs_per_runner * rollout
    return (
        PPOConfig()
        .environment(ENV_ID, env_config=env_config)
        .env_runners(num_env_runners=env_runners, num_envs_per_env_runner=envs_per_runner,
                     gym_env_vectorize_mode=gym.VectorizeMode.VECTOR_ENTRY_POINT, num_cpus_per_env_runner=1,
                     rollout_fragment_length=rollout)  # fmt: skip
        .learners(num_learners=0)  # the learner runs in this (driver) process
        .training(train_batch_size_per_learner=batch, minibatch_size=min(batch, minibatch),
                  num_epochs=num_epochs, lr=lr, gamma=0.99, lambda_=0.95, vf_clip_param=vf_clip)  # fmt: skip
        .rl_module(model_config={"fcnet_hiddens": [64, 64], "fcnet_activation": "tanh", "free_log_std": True,
                                 "vf_share_layers": False})  # fmt: skip
        .callbacks(LearningCurveCallback)
        .debugging(seed=seed)  # seeds the env runners' first reset (so the staggered lengths) and torch
    )


def set_initial_log_std(algo, value: float) -> None:
    """Set the policy's free log-std to ``value`` in the learner and send the weights to the env runners."""

    def fill(learner) -> None:
        with torch.no_grad():
            for name, p in learner.module[DEFAULT_MODULE_ID].named_parameters():
                if name.endswith("log_std"):
                    p.fill_(value)

    algo.learner_group.foreach_learner(fill)
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)


def curve_stats(result: dict, count_first: bool) -> dict:
    """The iteration's ended episodes: their number, mean return, collision and success rates (NaN: none)."""
    got = result["env_runners"].get(CURVE, {})

    def total(population: str, name: str) -> float:  # a sum without values this iteration is NaN (or missing)
        v = float(got.get(population, {}).get(name, 0.0))
        return v if math.isfinite(v) else 0.0

    pops = ("whole", "first") if count_first else ("whole",)
    tot = {k: sum(total(p, k) for p in pops) for k in SUMS}
    n = int(round(tot["episodes"]))
    mean = (lambda k: tot[k] / n) if n else (lambda k: math.nan)
    return {"episodes": n, "first_episodes": int(round(total("first", "episodes"))),
            "return": mean("return"), "collision_rate": mean("collided"), "success_rate": mean("success"),
            "sums": tot}  # fmt: skip


def table_rows(rows: list[dict], points: int) -> list[dict]:
    """At most ``points`` rows of LearningCurve's columns, each the episodes of a run of consecutive
    iterations (from the first iteration with an episode), weighted by episode."""
    start = next((i for i, r in enumerate(rows) if r["episodes"]), len(rows))
    if start == len(rows):
        return []
    spans = [s for s in np.array_split(np.arange(start, len(rows)), min(points, len(rows) - start)) if len(s)]
    out = []
    for span in spans:
        sums = {k: sum(rows[i]["_sums"][k] for i in span) for k in SUMS}
        n = sums["episodes"]
        out.append({"env_steps": rows[span[-1]]["env_steps_total"], "episodes": int(round(n)),
                    "return": sums["return"] / n if n else math.nan,
                    "collision_rate": sums["collided"] / n if n else math.nan,
                    "success_rate": sums["success"] / n if n else math.nan})  # fmt: skip
    return out


def _num(v) -> float:
    return math.nan if v is None else float(v)


def _finite_or_none(row: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()
            if not k.startswith("_")}  # fmt: skip


def write_json(path: str, args: argparse.Namespace, rows: list[dict], table: list[dict], seconds: float):
    out = {"args": vars(args), "nodes": len(ray.nodes()), "seconds": seconds,
           "iterations": [_finite_or_none(r) for r in rows], "curve": [_finite_or_none(r) for r in table]}
    with open(path, "w") as f:
        json.dump(out, f, indent=1)


def _fmt(v, spec: str) -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--address", default=None,
                    help="Ray cluster to join (host:port of its head, or 'auto'); default: a local Ray")  # fmt: skip
    ap.add_argument("--env-runners", type=int, default=2, help="0: sample in the driver")
    ap.add_argument("--envs-per-runner", type=int, default=64)
    ap.add_argument("--rollout", type=int, default=64, help="steps of each env per runner and iteration")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--seed", type=int, default=0, help="RLlib's seed: the envs' first reset and torch")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--num-epochs", type=int, default=4, help="PPO epochs over each iteration's batch")
    ap.add_argument("--minibatch", type=int, default=1024, help="PPO minibatch size (env steps)")
    ap.add_argument("--vf-clip", type=float, default=1e4,
                    help="PPO's vf_clip_param (RLlib's 10 cuts the value loss's gradient at these returns)")
    ap.add_argument("--log-std-init", type=float, default=-1.5, help="the policy's initial log-std")
    ap.add_argument("--no-stagger", action="store_true", help="without stagger_episodes (all end together)")
    ap.add_argument("--count-first-episodes", action="store_true",
                    help="count the (staggered, cut-short) first episode of each env in the curve too")
    ap.add_argument("--points", type=int, default=5, help="rows of the final table")
    ap.add_argument("--json", default=None, help="write the per-iteration steps, rates and curve here")
    args = ap.parse_args()

    ray.init(address=args.address)
    env_config = {"scenario": args.scenario, "terminate_on_collision": False,
                  "stagger_episodes": not args.no_stagger}  # fmt: skip
    config = build_config(args.env_runners, args.envs_per_runner, args.rollout, env_config, seed=args.seed,
                          lr=args.lr, num_epochs=args.num_epochs, minibatch=args.minibatch,
                          vf_clip=args.vf_clip)  # fmt: skip
    algo = config.build_algo()
    set_initial_log_std(algo, args.log_std_init)
    rows, total, t_start = [], 0, time.perf_counter()
    for it in range(args.iterations):
        t0 = time.perf_counter()
        result = algo.train()
        dt = time.perf_counter() - t0
        steps = int(result["env_runners"]["num_env_steps_sampled"])
        total += steps
        ret = result["env_runners"].get("episode_return_mean")  # RLlib's: every episode, over its window
        sampling = result.get("timers", {}).get("env_runner_sampling_timer", float("nan"))  # RLlib's, smoothed
        c = curve_stats(result, args.count_first_episodes)
        learner = result.get("learners", {}).get(DEFAULT_MODULE_ID, {})  # RLlib's learner stats, for diagnosis
        rows.append({"iteration": it, "env_steps": steps, "env_steps_total": total, "seconds": dt,
                     "env_steps_per_s": steps / dt, "sampling_seconds": sampling, "episode_return_mean": ret,
                     "episodes": c["episodes"], "first_episodes": c["first_episodes"], "return": c["return"],
                     "collision_rate": c["collision_rate"], "success_rate": c["success_rate"],
                     "vf_explained_var": _num(learner.get("vf_explained_var")), "entropy": _num(learner.get("entropy")),
                     "_sums": c["sums"]})  # fmt: skip
        print(f"iteration {it}: {steps} env steps ({total:,} in all) in {dt:.1f} s ({steps / dt:.0f} env "
              f"steps/s with the update; sampling {sampling:.2f} s) | episodes {c['episodes']} (first ended "
              f"{c['first_episodes']}) | return {_fmt(c['return'], '.1f')} | collision rate "
              f"{_fmt(c['collision_rate'], '.3f')} | success rate {_fmt(c['success_rate'], '.3f')}",
              flush=True)  # fmt: skip
        if args.json:  # after every iteration, so that an interrupted run leaves its curve so far
            write_json(args.json, args, rows, [], time.perf_counter() - t_start)
    wall = time.perf_counter() - t_start
    table = table_rows(rows, args.points)
    print(f"\n{total:,} env steps in {wall:.0f} s; episodes ended per row "
          f"({'first episodes counted' if args.count_first_episodes else 'first episodes left out'}):\n")
    print(curve_table(table), flush=True)
    if args.json:
        write_json(args.json, args, rows, table, wall)
    algo.stop()
    ray.shutdown()


if __name__ == "__main__":
    main()
