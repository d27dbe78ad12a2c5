"""The distribution of the native vector env's per-step times (where a mean hides a tail).

    .venv/bin/python benchmarks/step_times.py                                         # TBB, the default
    NUMBA_THREADING_LAYER=omp OMP_WAIT_POLICY=ACTIVE .venv/bin/python benchmarks/step_times.py
    .venv/bin/python benchmarks/step_times.py --neighbour        # beside a bursty CPU load
    PYTHONPATH=/path/to/other/checkout/src .venv/bin/python benchmarks/step_times.py   # another revision

``gym.make_vec`` of B = 4096 (``--batch``) environments of ``envs/bench_3obs.toml``, random actions, 150
warm-up steps, then ``--steps`` steps each timed alone. Prints the percentiles and the mean of the step time
and the env-steps/s of the mean. The threading layers differ in the tail of slow steps (steps in which a
worker thread woke late and the calling thread did most of the work), which a mean or a best repeat hides.

``--neighbour`` runs another process beside the loop that is busy for 0.2-2 ms, then sleeps for 1-5 ms
(uniform, seeded), over and over: about a quarter of one core, in bursts, like a neighbour on a shared
machine that delays the waking of a sleeping worker thread: the case for which ``core.run_parallel`` hands
out a parallel loop's chunks one at a time on TBB. Compare revisions by running them alternately.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import gymnasium as gym
import numba
import numpy as np

import nullspace_formation  # noqa: F401  (registers the env)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--neighbour", action="store_true", help="a bursty CPU load beside the loop")
    args = ap.parse_args()
    neighbour = subprocess.Popen([sys.executable, "-c", NEIGHBOUR]) if args.neighbour else None
    try:
        run(args)
    finally:
        if neighbour is not None:
            neighbour.kill()
            neighbour.wait()


#: The ``--neighbour`` process: busy 0.2-2 ms, asleep 1-5 ms, until killed (or orphaned, or after an hour).
NEIGHBOUR = """
import os, random, time
rng = random.Random(1)
parent = os.getppid()
stop = time.monotonic() + 3600
while os.getppid() == parent and time.monotonic() < stop:
    end = time.perf_counter() + rng.uniform(0.2, 2.0) * 1e-3
    while time.perf_counter() < end:
        pass
    time.sleep(rng.uniform(1.0, 5.0) * 1e-3)
"""


def run(args: argparse.Namespace) -> None:
    b = args.batch
    env = gym.make_vec("NullSpaceFormation-v0", num_envs=b, vectorization_mode="vector_entry_point",
                       scenario="bench_3obs")  # fmt: skip
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pool = [rng.uniform(-1, 1, env.action_space.shape).astype(np.float32) for _ in range(16)]
    for i in range(150):
        env.step(pool[i % 16])
    ts = np.empty(args.steps)
    for i in range(args.steps):
        t0 = time.perf_counter()
        env.step(pool[i % 16])
        ts[i] = time.perf_counter() - t0
    us = ts * 1e6
    p = np.percentile(us, [10, 50, 75, 90, 99])
    where = " beside the neighbour" if args.neighbour else ""
    print(f"B = {b}, threading layer {numba.threading_layer()}{where}: step µs p10 {p[0]:.0f}, median {p[1]:.0f}, "
          f"p75 {p[2]:.0f}, p90 {p[3]:.0f}, p99 {p[4]:.0f}; mean {us.mean():.0f} "
          f"({b / ts.mean():,.0f} env-steps/s)")  # fmt: skip
    env.close()


if __name__ == "__main__":
    main()
