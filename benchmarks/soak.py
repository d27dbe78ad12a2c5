#!/usr/bin/env python
"""Soak test: a million fuzzed env-steps or more, no non-finite value, no memory growth.

    python benchmarks/soak.py                           # 1,000,000 env-steps, seed 0
    python benchmarks/soak.py --steps 5000000 --seed 3 --out runs/soak.json

Every round draws a random scenario and a random env configuration, builds the env, runs it and closes it:

- the scenario: the `random` or the `realistic` family with random ranges (reference kinds and sizes, 0-8
  obstacles, obstacle speeds up to 2 m/s), random options (actuator limits, the first-order dynamic model
  with 1-10 substeps, sensing noise on positions, headings and obstacles, a delay of 0-3 steps) and N = 3-6;
  now and then a fixed scenario (`paper_exp1`, `paper_exp2`, `paper_fig12`);
- the env: both action modes, a random residual scale (0-5), K = 0-6 obstacle slots, with and without
  termination on collision, the proximity reward on or off, episodes of 20-500 steps (so autoresets are
  frequent);
- the actions: uniform in [-1, 1], the extremes +-1 (bang-bang, per entry), zeros, and finite values far
  outside the box (+-1e6, +-1e300 or the float32 extreme, which the env clips), mixed per step, as
  float32 or float64 arrays;
- the front end: the native vector env (`gym.make_vec(..., vectorization_mode="vector_entry_point")`,
  B = 8-256) for most rounds, the single env (`gym.make`) for about 5% of the steps.

After every step it checks that the observations, the rewards and every numeric value of `info` (nested
dicts included) are finite, and that rewards are <= 0 (costs). The resident set size (RSS, from
/proc/self/statm) is sampled after every round; the report gives the least-squares slope of RSS against
env-steps over the second half of the run (the first half includes the caches' warm-up), in MiB per
million env-steps. Exit code 1 if a non-finite value or a positive reward was seen.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import gc
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from machine import cpu_model, load_average  # noqa: E402

ENV_ID = "NullSpaceFormation-v0"
FIXED = ("paper_exp1", "paper_exp2", "paper_fig12")
KINDS = ("sinusoid", "line", "circle", "lemniscate", "waypoints")
FAR = np.array([1e6, -1e6, 1e300, -1e300, 3.0, -3.0])


def rss_mib() -> float:
    """The resident set size of this process (MiB)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):  # not Linux: the peak, an upper bound of the current RSS
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _range(rng, lo, hi):
    a, b = np.sort(rng.uniform(lo, hi, 2))
    return (float(a), float(b))


def random_family(rng):
    from nullspace_formation.scenarios.family import load_any
    from nullspace_formation.scenarios.scenario import Robot, Sensing

    base = load_any(str(rng.choice(["random", "realistic"])))
    kinds = tuple(rng.choice(KINDS, size=int(rng.integers(1, 6)), replace=False))
    c0 = int(rng.integers(0, 9))
    c1 = int(rng.integers(c0, 9))
    ref = dc.replace(base.reference, kinds=kinds, speed=_range(rng, 0.05, 0.7), amplitude=_range(rng, 0.0, 3.0),
                     wavelength=_range(rng, 2.0, 20.0), radius=_range(rng, 1.0, 10.0),
                     lemniscate_size=_range(rng, 1.0, 10.0), segment=_range(rng, 0.5, 8.0),
                     turn_deg=_range(rng, -180.0, 180.0), theta_deg=_range(rng, -180.0, 180.0))  # fmt: skip
    obs = dc.replace(base.obstacles, count=(c0, c1), moving_probability=float(rng.uniform()),
                     speed=_range(rng, 0.0, 2.0), lateral_offset_m=_range(rng, -2.0, 2.0),
                     encounter_time_s=_range(rng, 0.0, 50.0))  # fmt: skip
    robot = Robot(limits=bool(rng.integers(2)), dynamics=bool(rng.integers(2)), substeps=int(rng.integers(1, 11)))
    sensing = Sensing(position_std=float(rng.choice([0.0, 0.02, 0.2])), heading_std=float(rng.choice([0.0, 0.05])),
                      obstacle_position_std=float(rng.choice([0.0, 0.03, 0.3])), delay_steps=int(rng.integers(0, 4)),
                      seed=int(rng.integers(0, 2**31)))  # fmt: skip
    return dc.replace(base, name="soak", reference=ref, obstacles=obs, robot=robot, sensing=sensing)


def random_kwargs(rng) -> dict:
    fixed = rng.uniform() < 0.1
    kw = {"scenario": str(rng.choice(FIXED)) if fixed else random_family(rng),
          "action_mode": str(rng.choice(["residual", "direct"])),
          "residual_scale": float(rng.choice([0.0, 0.3, 1.0, 5.0])),
          "n_nearest_obstacles": int(rng.integers(0, 7)), "terminate_on_collision": bool(rng.integers(2)),
          "w_proximity": float(rng.choice([0.0, 1.0])), "max_episode_steps": int(rng.integers(20, 501))}  # fmt: skip
    if not fixed:
        kw["n_robots"] = int(rng.integers(3, 7))
    return kw


def actions(rng, shape) -> np.ndarray:
    """One step's actions: per entry uniform in [-1, 1] (half), +-1 (a quarter), 0, or far outside the box."""
    a = rng.uniform(-1.0, 1.0, shape)
    u = rng.random(shape)
    a[u < 0.25] = np.sign(a[u < 0.25])
    a[(u >= 0.25) & (u < 0.3)] = 0.0
    far = (u >= 0.3) & (u < 0.35)
    a[far] = rng.choice(FAR, size=int(far.sum()))
    if rng.uniform() < 0.5:  # float32 actions (what most learners send): +-1e300 becomes the float32 extreme
        f32 = np.finfo(np.float32).max
        return np.clip(a, -f32, f32).astype(np.float32)
    return a


def non_finite(tree, path="info") -> list[str]:
    """The numeric leaves of ``tree`` (dicts, arrays, scalars) that hold a NaN or inf."""
    bad = []
    if isinstance(tree, dict):
        for k, v in tree.items():
            bad += non_finite(v, f"{path}.{k}")
    elif isinstance(tree, (np.ndarray, float, np.floating)):
        arr = np.asarray(tree)
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            bad.append(path)
    return bad


def run_vector(kw, rng, steps, b, problems) -> tuple[int, int]:
    import gymnasium as gym

    env = gym.make_vec(ENV_ID, num_envs=b, vectorization_mode="vector_entry_point", **kw)
    obs, info = env.reset(seed=int(rng.integers(0, 2**31)))
    problems += non_finite(obs, "reset obs") + non_finite(info, "reset info")
    done = 0
    ends = 0
    for _ in range(steps):
        obs, rew, term, trunc, info = env.step(actions(rng, env.action_space.shape))
        if not np.all(np.isfinite(obs)):
            problems.append("obs")
        if not np.all(np.isfinite(rew)):
            problems.append("reward")
        if np.any(rew > 0):
            problems.append("positive reward")
        problems += non_finite(info)
        done += b
        ends += int((term | trunc).sum())
    env.close()
    return done, ends


def run_single(kw, rng, steps, problems) -> tuple[int, int]:
    import gymnasium as gym

    env = gym.make(ENV_ID, **kw)
    obs, info = env.reset(seed=int(rng.integers(0, 2**31)))
    ends = 0
    for _ in range(steps):
        obs, rew, term, trunc, info = env.step(actions(rng, env.action_space.shape))
        if not np.all(np.isfinite(obs)) or not math.isfinite(rew):
            problems.append("single obs/reward")
        if rew > 0:
            problems.append("single positive reward")
        problems += non_finite(info, "single info")
        if term or trunc:
            ends += 1
            obs, info = env.reset()
            problems += non_finite(obs, "single reset obs")
    env.close()
    return steps, ends


def slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope dy/dx (0 for fewer than 3 points)."""
    if len(x) < 3 or np.ptp(x) == 0:
        return 0.0
    return float(np.polyfit(x, y, 1)[0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1_000_000, help="env-steps in all (default 1,000,000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--single-share", type=float, default=0.05, help="share of env-steps in the single env")
    ap.add_argument("--out", default=None, help="write the summary as JSON")
    args = ap.parse_args()
    if args.steps < 1 or not 0.0 <= args.single_share <= 1.0:
        ap.error("--steps must be >= 1 and --single-share in [0, 1]")
    from rich.console import Console
    from rich.table import Table

    import nullspace_formation  # noqa: F401  (registers the env)

    console = Console(stderr=True)
    rng = np.random.default_rng(args.seed)
    t0 = time.time()
    load0 = load_average()
    vec_steps = single_steps = episodes = rounds = 0
    problems: list[str] = []
    samples: list[tuple[int, float]] = [(0, rss_mib())]
    next_report = 0.0
    while vec_steps + single_steps < args.steps:
        kw = random_kwargs(rng)
        left = args.steps - vec_steps - single_steps
        if single_steps < args.single_share * (vec_steps + single_steps):
            n, e = run_single(kw, rng, min(left, int(rng.integers(200, 2000))), problems)
            single_steps += n
        else:
            b = int(rng.choice([8, 16, 64, 256]))
            n, e = run_vector(kw, rng, max(1, min(left // b, int(rng.integers(50, 400)))), b, problems)
            vec_steps += n
        episodes += e
        rounds += 1
        gc.collect()
        samples.append((vec_steps + single_steps, rss_mib()))
        if time.time() >= next_report:
            done = vec_steps + single_steps
            console.print(f"{done:>10,d} / {args.steps:,d} env-steps  {rounds:5d} rounds  {episodes:8,d} episodes  "
                          f"{done / (time.time() - t0):9,.0f} steps/s  RSS {samples[-1][1]:7.1f} MiB  "
                          f"problems {len(problems)}")  # fmt: skip
            next_report = time.time() + 10.0
    wall = time.time() - t0
    x = np.array([s[0] for s in samples], dtype=float)
    y = np.array([s[1] for s in samples])
    half = x >= x[-1] / 2
    summary = {
        "env_steps": int(vec_steps + single_steps), "vector_env_steps": int(vec_steps),
        "single_env_steps": int(single_steps), "rounds": rounds, "episodes_ended": int(episodes),
        "non_finite_or_positive": len(problems), "first_problems": problems[:10], "wall_s": round(wall, 1),
        "rss_start_mib": round(float(y[0]), 1), "rss_after_first_round_mib": round(float(y[1]), 1),
        "rss_end_mib": round(float(y[-1]), 1), "rss_max_mib": round(float(y.max()), 1),
        "rss_slope_second_half_mib_per_million_steps": round(slope(x[half], y[half]) * 1e6, 3),
        "seed": args.seed, "cpu": cpu_model(), "cpus": os.cpu_count(), "load_average_before": load0,
        "load_average_after": load_average(),
    }  # fmt: skip
    t = Table(title=f"soak: {summary['env_steps']:,} fuzzed env-steps, seed {args.seed}")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    for k, v in summary.items():
        t.add_row(k, f"{v:,}" if isinstance(v, int) else str(v))
    Console().print(t)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(summary, indent=1))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
