#!/usr/bin/env python
"""Throughput of the batched multi-agent TorchRL env (``frontends.torchrl_env``) against the native vector env
it stands beside, at the same B, on the same scenario, in one process, in alternating rounds (the machine's
speed drifts: each round times every front end once).

    python benchmarks/torchrl_env.py [--batch-size 1024] [--rounds 5] [--seconds 1.5] [--out docs/benchmarks.md]

Each ``OMP_WAIT_POLICY`` of ``--omp-wait-policies`` (default: unset, then ``PASSIVE``) runs in a subprocess of
its own: torch's OpenMP workers spin for a while after each parallel torch operation (TorchRL's masked merge of
a partial reset is one) unless the variable says ``PASSIVE``, and spinning workers take the second core from
the kernels' own threads.

Needs torch and TorchRL (the CI job ``integrations``'s venv). Workload: ``envs/bench_3obs.toml`` (3 robots, 3
obstacles; ``terminate_on_collision=True``), residual mode, random actions in [-1, 1] drawn beforehand (one
pool of 16, the same for every front end), the whole step with the resets of ended episodes:

- ``native vector env``: ``step`` of ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` (its own
  next-step autoreset);
- ``TorchRL env, step_and_maybe_reset``: what TorchRL's collectors call every step (the step, ``step_mdp``,
  then a partial reset of the ended environments through ``"_reset"`` masks);
- ``TorchRL env, rollout``: ``env.rollout(64, policy, break_when_any_done=False)``, which also stacks the 64
  steps' tensordicts into one;
- ``GymWrapper over the native vector env``: TorchRL's own wrapper of the native vector env
  (``autoreset_mode="Disabled"``: TorchRL resets by masks), one agent per formation, ``step_and_maybe_reset``:
  what TorchRL's step and reset machinery costs without the robots' observations.

Reports env-steps/s (agent-steps/s = x N) as the median and the best of the rounds, and each row's median
over the native median of its subprocess; ``--out`` writes the block of the page and its results file
(benchmarks/results/torchrl_env.json, benchmarks/tables.py).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_model, load_average  # noqa: E402
from tables import block, save, stats, write_block  # noqa: E402

SCENARIO = "bench_3obs"
POOL = 16
ROLLOUT = 64


def timed(step, steps_per_call: int, batch: int, seconds: float) -> float:
    """Env-steps/s of ``step()`` called for about ``seconds`` (one call = ``steps_per_call`` batched steps)."""
    n = 0
    t0 = time.perf_counter()
    while True:
        step()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n * steps_per_call * batch / dt


def front_ends(b: int) -> dict:
    """name -> (one call, batched steps per call), each warmed up."""
    import gymnasium as gym
    import numpy as np
    import torch
    from torchrl.envs import GymWrapper

    import nullspace_formation  # noqa: F401  (registers the env)
    from nullspace_formation.frontends.torchrl_env import NullSpaceFormationTorchRLEnv

    rng = np.random.default_rng(0)
    pool = rng.uniform(-1, 1, (POOL, b, 6)).astype(np.float32)
    venv = gym.make_vec("NullSpaceFormation-v0", num_envs=b, vectorization_mode="vector_entry_point",
                        scenario=SCENARIO)  # fmt: skip
    venv.reset(seed=0)
    env = NullSpaceFormationTorchRLEnv(b, seed=0, scenario=SCENARIO)
    tpool = [torch.from_numpy(a.reshape(b, 3, 2)) for a in pool]
    it = [0]

    def native():
        venv.step(pool[it[0] % POOL])
        it[0] += 1

    cur = [env.reset()]

    def step_and_maybe_reset():
        cur[0].set(("agents", "action"), tpool[it[0] % POOL])
        it[0] += 1
        cur[0] = env.step_and_maybe_reset(cur[0])[1]

    def policy(td):
        it[0] += 1
        return td.set(("agents", "action"), tpool[it[0] % POOL])

    def rollout():
        env.rollout(ROLLOUT, policy, break_when_any_done=False)

    wrapped = GymWrapper(gym.make_vec("NullSpaceFormation-v0", num_envs=b, vectorization_mode="vector_entry_point",
                                      scenario=SCENARIO, autoreset_mode=gym.vector.AutoresetMode.DISABLED))  # fmt: skip
    wrapped.set_seed(0)
    gpool = [torch.from_numpy(a) for a in pool]
    wcur = [wrapped.reset()]

    def gym_wrapper():
        wcur[0].set("action", gpool[it[0] % POOL])
        it[0] += 1
        wcur[0] = wrapped.step_and_maybe_reset(wcur[0])[1]

    calls = {"native vector env": (native, 1), "TorchRL env, step_and_maybe_reset": (step_and_maybe_reset, 1),
             f"TorchRL env, rollout of {ROLLOUT} steps": (rollout, ROLLOUT),
             "GymWrapper over the native vector env, step_and_maybe_reset": (gym_wrapper, 1)}  # fmt: skip
    for f, _ in calls.values():
        for _ in range(5):
            f()
    return calls


def measure(b: int, rounds: int, seconds: float) -> dict:
    """The rows of one process: every front end timed once per round."""
    import torch
    import torchrl

    import nullspace_formation

    calls = front_ends(b)
    rates: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, (f, k) in calls.items():
            rates[name].append(timed(f, k, b, seconds))
    native = statistics.median(rates["native vector env"])
    policy = os.environ.get("OMP_WAIT_POLICY", "unset")
    rows = [{"front_end": name, "omp_wait_policy": policy, "B": b, "env_steps_per_s": stats(r),
             "agent_steps_per_s": 3 * stats(r)["median"], "vs_native": statistics.median(r) / native}
            for name, r in rates.items()]  # fmt: skip
    versions = (f"torch {torch.__version__} ({torch.get_num_threads()} threads), torchrl {torchrl.__version__}, "
                f"nullspace_formation {nullspace_formation.__version__}")  # fmt: skip
    return {"rows": rows, "versions": versions}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch-size", type=int, default=1024)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=1.5)
    ap.add_argument("--omp-wait-policies", nargs="+", default=["unset", "PASSIVE"])
    ap.add_argument("--out", default=None)
    ap.add_argument("--point", action="store_true", help=argparse.SUPPRESS)  # one subprocess's rows, as JSON
    args = ap.parse_args()
    if args.point:
        print(json.dumps(measure(args.batch_size, args.rounds, args.seconds)))
        return
    load_before = load_average()
    rows, versions = [], ""
    for policy in args.omp_wait_policies:
        env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
        if policy != "unset":
            env["OMP_WAIT_POLICY"] = policy
        cmd = [sys.executable, __file__, "--point", "--batch-size", str(args.batch_size), "--rounds",
               str(args.rounds), "--seconds", str(args.seconds)]  # fmt: skip
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        point = json.loads(out.stdout.strip().splitlines()[-1])
        rows += point["rows"]
        versions = point["versions"]
    data = {"B": args.batch_size, "rounds": args.rounds, "seconds": args.seconds,
            "date": time.strftime("%Y-%m-%d %H:%M"), "versions": versions,
            "machine": f"{cpu_model()}, load average {load_before} before, {load_average()} after", "rows": rows}  # fmt: skip
    text = block("torchrl_env", data)
    print(text)
    if args.out:
        write_block("torchrl_env", text, args.out)
        print(f"wrote {args.out} and {save('torchrl_env', data, args.out)}")


if __name__ == "__main__":
    sys.exit(main())
