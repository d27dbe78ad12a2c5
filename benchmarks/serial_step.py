"""Single-thread cost of the RL step per environment, for A/B comparisons of kernel changes.

    .venv/bin/python benchmarks/serial_step.py                       # this checkout
    PYTHONPATH=/path/to/other/checkout/src .venv/bin/python benchmarks/serial_step.py   # another revision

``FormationTask`` of B = 512 environments of ``envs/bench_3obs.toml`` on the serial path (the parallel
threshold raised), so that the batch stays in the caches and no thread is involved; one fixed random action
every step, 100 warm-up steps, then 60 repeats of 10 steps. Prints the least, 10th-percentile and median ns
per environment and step. The machine's speed drifts by more than most kernel changes gain, so compare two
revisions by running them alternately several times.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import nullspace_formation
from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.sim import core


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=60)
    args = ap.parse_args()
    core.PARALLEL_MIN_BATCH = 10**9  # the serial path at any B
    b = args.batch
    task = FormationTask(b, "bench_3obs")
    task.reset_envs(np.arange(b), seeded_generators(0, b))
    a = np.random.default_rng(0).uniform(-1, 1, (b, task.action_size)).astype(np.float32)
    for _ in range(100):
        task.step(a)
    ns = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for _ in range(10):
            task.step(a)
        ns.append((time.perf_counter() - t0) / 10 / b * 1e9)
    ns = np.sort(ns)
    src = nullspace_formation.__file__.rsplit("/", 2)[0]
    print(f"{src}: B = {b}, ns per environment and step: least {ns[0]:.0f}, "
          f"p10 {np.percentile(ns, 10):.0f}, median {np.median(ns):.0f}")  # fmt: skip


if __name__ == "__main__":
    main()
