"""Env-steps/s of the native vector env in each of gymnasium's autoreset modes.

    .venv/bin/python benchmarks/autoreset_modes.py                        # B = 4096, 5 rounds
    .venv/bin/python benchmarks/autoreset_modes.py --batch-sizes 256,4096 --rounds 3 --seconds 1

The workload of ``benchmarks/throughput.py`` (``envs/bench_3obs.toml``, residual mode, random actions drawn
beforehand, the whole step): ``NEXT_STEP`` starts the new episodes inside the step's compiled pass;
``SAME_STEP`` copies the ended sub-environments' last observation and info out, then restarts them in a second
compiled call; ``DISABLED`` is timed with the user's ``reset(options={"reset_mask": ...})`` after each step in
which an episode ended (what a learner of that mode pays). Each point runs in its own subprocess; the modes
take turns in each round, so that a load that comes and goes on a shared machine falls on all of them. The
table reports the best and the median over the rounds of the wall-clock rate, and the median of the rate per
CPU-second of the process (all its threads): the cost of a step, which other processes on a shared machine
disturb less than the wall clock.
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
from throughput import POOL, fmt_rate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "NullSpaceFormation-v0"
MODES = ("NextStep", "SameStep", "Disabled")


def run_point(cfg: dict) -> dict:
    import gymnasium as gym
    import numpy as np

    import nullspace_formation  # noqa: F401  (registers the env)

    bsz, mode = cfg["B"], cfg["mode"]
    # NEXT_STEP is the default: passing no kwarg for it lets the script time a build without autoreset_mode too
    kw = {} if mode == "NextStep" else {"autoreset_mode": mode}
    env = gym.make_vec(ENV_ID, num_envs=bsz, vectorization_mode="vector_entry_point", scenario=cfg["scenario"],
                       action_mode="residual", **kw)  # fmt: skip
    env.reset(seed=0)
    pool = np.random.default_rng(0).uniform(-1, 1, (POOL,) + env.action_space.shape).astype(np.float32)
    it = [0]

    def step():
        _, _, te, tr, _ = env.step(pool[it[0] % POOL])
        it[0] += 1
        if mode == "Disabled":
            done = te | tr
            if done.any():
                env.reset(options={"reset_mask": done})

    for _ in range(5):  # warm-up: cache load, first touch
        step()
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < cfg["seconds"]:
        for _ in range(4):
            step()
        n += 4
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"rate": n * bsz / wall, "cpu_rate": n * bsz / cpu}


def spawn(cfg: dict) -> dict:
    env = dict(os.environ)
    env.setdefault("PYTHONPATH", str(ROOT / "src"))
    out = subprocess.run([sys.executable, __file__, "--worker", json.dumps(cfg)], capture_output=True, text=True,
                         cwd=ROOT, env=env)  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(f"point {cfg} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch-sizes", default="4096", help="comma-separated B")
    ap.add_argument("--rounds", type=int, default=5, help="rounds; each times every mode once")
    ap.add_argument("--seconds", type=float, default=1.5, help="seconds per timed point")
    ap.add_argument("--scenario", default="bench_3obs", help="scenario or family under envs/")
    ap.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {', '.join(MODES)}")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(run_point(json.loads(args.worker))))
        return 0
    print(f"CPU: {cpu_model()}; load average before: {load_average()}")
    print("| B | autoreset_mode | best env-steps/s | median env-steps/s | median env-steps per CPU-s |")
    print("|---|---|---|---|---|")
    for bsz in (int(b) for b in args.batch_sizes.split(",")):
        modes = args.modes.split(",")
        if not set(modes) <= set(MODES):
            ap.error(f"--modes: each of {MODES}, got {modes}")
        res: dict[str, list[dict]] = {m: [] for m in modes}
        for _ in range(args.rounds):
            for mode in modes:
                cfg = {"B": bsz, "mode": mode, "seconds": args.seconds, "scenario": args.scenario}
                res[mode].append(spawn(cfg))
        for mode in modes:
            wall = [r["rate"] for r in res[mode]]
            cpu = statistics.median(r["cpu_rate"] for r in res[mode])
            print(f"| {bsz} | {mode} | {fmt_rate(max(wall))} | {fmt_rate(statistics.median(wall))} | {fmt_rate(cpu)} |")
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
