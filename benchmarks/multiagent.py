#!/usr/bin/env python
"""Throughput of the multi-agent front ends: the PettingZoo ParallelEnv (one environment) and the batched
agent-slot SB3 VecEnv (B environments x N agents in one core call). Residual mode, 3 robots, 3 obstacles
(envs/bench_3obs.toml), zero residuals, the baseline computed every step, autoreset included.

    python benchmarks/multiagent.py [--seconds 1.5] [--repeats 3] [--out docs/benchmarks.md]

Reports env-steps/s and agent-steps/s (= env-steps/s x N), best of the repeats; ``--out`` writes the block of
the page and its results file (benchmarks/results/multiagent.json, benchmarks/tables.py).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import nullspace_formation
from nullspace_formation.frontends.sb3_agents import make_agent_vec_env

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tables import block, save, write_block  # noqa: E402

SCENARIO = "bench_3obs"


def rate(step, n_items: int, seconds: float, repeats: int) -> float:
    best = 0.0
    for _ in range(repeats):
        k = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            step()
            k += 1
        best = max(best, k * n_items / (time.perf_counter() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=1.5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[64, 1024, 4096])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    rows = []
    pz = nullspace_formation.parallel_env(scenario=SCENARIO)
    pz.reset(seed=0)
    zero = {a: np.zeros(2, np.float32) for a in pz.possible_agents}

    def pz_step():
        if not pz.agents:
            pz.reset()
        pz.step(zero)

    for _ in range(50):
        pz_step()
    r = rate(pz_step, 1, args.seconds, args.repeats)
    rows.append(("PettingZoo ParallelEnv", 1, r, 3 * r))
    for b in args.batch_sizes:
        venv = make_agent_vec_env(b, seed=0, scenario=SCENARIO)
        venv.reset()
        act = np.zeros((venv.num_envs, 2), np.float32)

        def vs(venv=venv, act=act):
            venv.step(act)

        for _ in range(20):
            vs()
        r = rate(vs, b, args.seconds, args.repeats)
        rows.append(("agent-slot SB3 VecEnv", b, r, 3 * r))
    data = {"seconds": args.seconds, "repeats": args.repeats, "date": time.strftime("%Y-%m-%d %H:%M"),
            "rows": [{"front_end": n, "B": b, "env_steps_per_s": r, "agent_steps_per_s": ra} for n, b, r, ra in rows]}
    text = block("multiagent", data)
    print(text)
    if args.out:
        write_block("multiagent", text, args.out)
        print(f"wrote {args.out} and {save('multiagent', data, args.out)}")


if __name__ == "__main__":
    sys.exit(main())
