"""Where the native vector env's whole step spends its time, part by part, inside a stepping loop.

    .venv/bin/python benchmarks/step_profile.py                 # B = 4096, both thread counts
    .venv/bin/python benchmarks/step_profile.py --batch 1024 --steps 200

The parts are timed by wrapping the package's own functions (no copy of their code): the compiled RL step
(``transition.transition``: commands, integration, controller, observation, reward, and the new episodes of
the sub-environments that ended last step (NEXT_STEP autoreset), in one parallel region), the action check
(``FormationTask.check_actions``), the draws of those new episodes from the sub-environments' streams
(``Streams.episode_draws``), the batched ``info`` (``FormationTask.infos`` and ``with_masks``); "rest" is what
remains of ``env.step`` (allocating the step's new arrays, Python glue).
Last, the cost of an empty parallel region (waking the worker threads) on the current threading layer.
Parts are timed in the loop, where the compiled step has just streamed the batch through the caches: the
same Python calls cost several times what they cost alone. Workload: ``envs/bench_3obs.toml`` as
``benchmarks/throughput.py``, random actions. The best of ``--repeats`` repeats (by whole-step time) is
reported, for 2 numba threads and for 1.
"""

from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict

import numba
import numpy as np

ACC: dict[str, float] = defaultdict(float)
PARTS = ["compiled step", "action check", "episode draws", "info", "rest", "whole step"]


def instrument() -> None:
    """Wrap the package's functions once with timers that add to ``ACC``."""
    from nullspace_formation.frontends import vector as vector_mod
    from nullspace_formation.rl import streams as streams_mod
    from nullspace_formation.rl import task as task_mod

    def timed(name, fn):
        def wrapper(*a, **k):
            t0 = time.perf_counter()
            out = fn(*a, **k)
            ACC[name] += time.perf_counter() - t0
            return out

        return wrapper

    transition = timed("compiled step", task_mod.transition)

    def counted(*args):
        restarts = args[-1]
        if restarts is not None:
            ACC["episodes reset"] += int(restarts.mask.sum())
        return transition(*args)

    task_mod.transition = counted
    task_mod.FormationTask.check_actions = timed("action check", task_mod.FormationTask.check_actions)
    streams_mod.Streams.episode_draws = timed("episode draws", streams_mod.Streams.episode_draws)
    task_mod.FormationTask.infos = timed("info", task_mod.FormationTask.infos)
    vector_mod.with_masks = timed("info", vector_mod.with_masks)


def profile(batch: int, steps: int, repeats: int, threads: int) -> dict[str, float]:
    import gymnasium as gym

    acc = ACC
    from nullspace_formation import configure_threads

    configure_threads()  # before set_num_threads starts numba's threads
    numba.set_num_threads(threads)
    env = gym.make_vec("NullSpaceFormation-v0", num_envs=batch, vectorization_mode="vector_entry_point",
                       scenario="bench_3obs")  # fmt: skip
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pool = [rng.uniform(-1, 1, env.action_space.shape).astype(np.float32) for _ in range(16)]
    for i in range(max(50, steps // 2)):  # warm-up, and episodes spread over their phases
        env.step(pool[i % 16])
    best: dict[str, float] | None = None
    for _ in range(repeats):
        acc.clear()
        t0 = time.perf_counter()
        for i in range(steps):
            env.step(pool[i % 16])
        wall = time.perf_counter() - t0
        row = {k: v / steps for k, v in acc.items()}
        row["resets per step"] = row.pop("episodes reset", 0.0)
        row["whole step"] = wall / steps
        for k in PARTS[:-2]:
            row.setdefault(k, 0.0)
        row["rest"] = row["whole step"] - sum(row[k] for k in PARTS[:-2])
        if best is None or row["whole step"] < best["whole step"]:
            best = row
    env.close()
    assert best is not None
    return best


@numba.njit(parallel=True)
def _empty_region(x):
    for c in numba.prange(x.shape[0]):
        x[c] += 1.0


def empty_region_us(calls: int = 300) -> float:
    """Median µs of a parallel region that does (almost) nothing: the cost of waking the worker threads."""
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    x = np.zeros(16)
    _empty_region(x)
    times = []
    for _ in range(calls):
        t_end = time.perf_counter() + 0.0002  # 0.2 ms of work on the calling thread, as between two steps
        while time.perf_counter() < t_end:
            pass
        t0 = time.perf_counter()
        _empty_region(x)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    import nullspace_formation  # noqa: F401  (registers the env)

    instrument()
    rows = {t: profile(args.batch, args.steps, args.repeats, t) for t in (2, 1)}
    print(f"Command: `python benchmarks/step_profile.py --batch {args.batch} --steps {args.steps} "
          f"--repeats {args.repeats}`; load average {open('/proc/loadavg').read().split()[:3]}\n")  # fmt: skip
    print("| part | 2 threads: µs / step | 1 thread: µs / step |")
    print("|---|---:|---:|")
    for p in PARTS:
        print(f"| {p} | {rows[2][p] * 1e6:,.0f} | {rows[1][p] * 1e6:,.0f} |")
    wake = empty_region_us()
    layer = numba.threading_layer()
    policy = f", OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}" if layer == "omp" else ""
    print(f"\nAn empty parallel region on {numba.config.NUMBA_NUM_THREADS} threads: {wake:,.0f} µs "
          f"(median of 300; threading layer {layer}{policy})")  # fmt: skip
    for t in (2, 1):
        r = rows[t]
        print(f"\n{t} thread(s): {args.batch / r['whole step']:,.0f} env-steps/s; the compiled step costs "
              f"{r['compiled step'] / args.batch * 1e9 * t:,.0f} ns per environment x threads; "
              f"{r['resets per step']:.1f} episodes reset per step")  # fmt: skip


if __name__ == "__main__":
    main()
