#!/usr/bin/env python
"""How much of a planner's action is a function of the state: the ceiling of what a student can imitate.

    python research/label_noise.py                                   # MPPI, the nsf distill teacher's size
    python research/label_noise.py --teacher planner:samples=32,horizon=20,fixed=1

Planner A (``--teacher``, seed 0) drives ``--episodes`` training episodes of ``--scenario`` (seeds 0:EPISODES);
at every visited state planner B, the same settings with seed 1, labels the same state too. The per-dimension
correlation of the two labels is the share of a label's variance that the state determines: a student fitted by
mean squared error can explain no more of a label than that (the rest is the planner's own random draws).
Printed for all states, and for those with an observed obstacle within 1.5 m of a robot and those without.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.rl.observation import nearest_source_distance
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.scenarios.family import load_any
from nullspace_formation.tools.planner import Planner, parse_planner_spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--teacher", default="planner:samples=32,horizon=20")
    ap.add_argument("--scenario", default="realistic")
    ap.add_argument("--episodes", type=int, default=64)
    args = ap.parse_args()
    first = parse_planner_spec(args.teacher)
    a_plan = Planner(first)
    b_plan = Planner(parse_planner_spec(args.teacher + ("," if ":" in args.teacher else ":") + "seed=1"))
    if first.seed == 1:
        raise SystemExit("--teacher: give seed 0 (planner B takes seed 1)")
    task = FormationTask(args.episodes, load_any(args.scenario), **a_plan.env_kwargs(), terminate_on_collision=False)
    task.reset_envs(np.arange(args.episodes), seeded_generators(list(range(args.episodes)), args.episodes))
    steps = int(task.horizon.max())
    console = Console()
    console.print(f"{args.episodes} episodes of {args.scenario}, two planners label each of {steps} steps: about "
                  f"{args.episodes * steps * 2 * first.env_steps_per_control_step / 2.7e5 / 60:.0f} min on 2 cores")  # fmt: skip
    la, lb, near = [], [], []
    t0 = time.time()
    for t in range(steps):
        obs = task.obs.copy()
        a = np.asarray(a_plan(obs, task)).copy()
        la.append(a)
        lb.append(np.asarray(b_plan(obs, task)).copy())
        near.append(nearest_source_distance(obs, task.n, task.k_obs).min(axis=1) < 1.5)
        task.step(a)
        if (t + 1) % 100 == 0:
            console.print(f"  step {t + 1} of {steps}, {time.time() - t0:.0f} s")
    la, lb, near = np.concatenate(la), np.concatenate(lb), np.concatenate(near)
    table = Table(title=f"{args.teacher}: two seeds' labels of the same states ({args.scenario}, seeds 0:{args.episodes})")
    for c in ("states", "count", "mean square label", "correlation over dimensions: mean [min, max]"):
        table.add_column(escape(c), justify="right")
    for name, m in (("all", np.ones(len(la), bool)), ("obstacle within 1.5 m", near), ("none within 1.5 m", ~near)):
        x, y = la[m], lb[m]
        corr = ((x - x.mean(0)) * (y - y.mean(0))).mean(0) / (x.std(0) * y.std(0))
        table.add_row(name, f"{m.sum():,}", f"{np.mean(x**2):.4f}", f"{corr.mean():.2f} [{corr.min():.2f}, {corr.max():.2f}]")
    console.print(table)


if __name__ == "__main__":
    main()
