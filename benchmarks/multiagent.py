#!/usr/bin/env python
"""Throughput of the multi-agent front ends: the PettingZoo ParallelEnv (one environment) and the batched
agent-slot SB3 VecEnv (B environments x N agents in one core call). Residual mode, 3 robots, 3 obstacles
(envs/bench_3obs.toml), zero residuals, the baseline computed every step, autoreset included.

    python benchmarks/multiagent.py [--seconds 1.5] [--repeats 3] [--out docs/benchmarks.md]

Reports env-steps/s and agent-steps/s (= env-steps/s x N), best of the repeats.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import numpy as np

import nullspace_formation
from nullspace_formation.frontends.sb3_agents import make_agent_vec_env

SCENARIO = "bench_3obs"
BEGIN, END = "<!-- multiagent:begin -->", "<!-- multiagent:end -->"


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
    lines = [f"Command: `python benchmarks/multiagent.py --seconds {args.seconds} --repeats {args.repeats}` "
             f"(best of {args.repeats}; N = 3, 3 obstacles)", "",
             "| front end | B (environments) | env-steps/s | agent-steps/s |", "|---|---:|---:|---:|"]
    lines += [f"| {n} | {b} | {r:,.0f} | {ra:,.0f} |" for n, b, r, ra in rows]
    text = "\n".join(lines)
    print(text)
    if args.out:
        p = Path(args.out)
        doc = p.read_text() if p.exists() else "# Benchmarks\n"
        section = f"{BEGIN}\n## Multi-agent front ends\n\n{text}\n{END}"
        if BEGIN in doc:
            doc = re.sub(re.escape(BEGIN) + r".*?" + re.escape(END), section.replace("\\", "\\\\"), doc, flags=re.S)
        else:
            doc = doc.rstrip() + "\n\n" + section + "\n"
        p.write_text(doc)


if __name__ == "__main__":
    sys.exit(main())
