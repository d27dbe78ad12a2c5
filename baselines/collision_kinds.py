#!/usr/bin/env python
"""Which pairs collide under the analytical baseline: robot-robot (two formation robots) or robot-obstacle.

    python baselines/collision_kinds.py --scenario random --seeds 500000:128
    python baselines/collision_kinds.py --scenario random --seeds 500000:128 --inter-robot-avoidance  # baseline_plus

Runs the baseline (zero residual) over whole episodes (no termination) and prints, among the episodes with a
collision, the share with a robot-robot contact, with a robot-obstacle contact, and with robot-robot only.
Collision thresholds are the scenario's (0.4 m between robots, 0.35 m to an obstacle centre by default).
"""

from __future__ import annotations

import argparse

import numpy as np

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.physics import config as C
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.tools.scoring import parse_seeds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--seeds", default="500000:128", metavar="START:COUNT")
    ap.add_argument("--inter-robot-avoidance", action="store_true", help="the baseline_plus controller")
    args = ap.parse_args()
    start, count = parse_seeds(args.seeds, 128)
    ctl = {"inter_robot_avoidance": True} if args.inter_robot_avoidance else None
    t = FormationTask(count, args.scenario, terminate_on_collision=False, controller=ctl)
    t.reset_envs(np.arange(count), seeded_generators(list(range(start, start + count)), count))
    n = t.n
    rr = np.zeros(count, bool)
    ro = np.zeros(count, bool)
    c_rob = t.batch.cfg[:, C.COLL_ROB]
    c_obs = t.batch.cfg[:, C.COLL_OBS]
    on = t.batch.obs_kind != 0
    for _ in range(int(t.horizon.max())):
        t.step(np.zeros((count, 2 * n)))
        p = t.state.pos[:, :n]
        d_rr = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + np.eye(n) * 1e9
        rr |= d_rr.min(axis=(1, 2)) < c_rob
        d_ro = np.linalg.norm(p[:, :, None] - t.ev.obs_pos[:, None], axis=-1)
        d_ro = np.where(on[:, None], d_ro, np.inf)
        ro |= d_ro.min(axis=(1, 2)) < c_obs
    hit = rr | ro
    k = max(int(hit.sum()), 1)
    print(f"{args.scenario}, seeds {start}:{count}: {hit.sum()} episodes with a collision ({hit.mean():.2f}); "
          f"among them robot-robot {rr.sum() / k:.2f}, robot-obstacle {ro.sum() / k:.2f}, "
          f"robot-robot only {(rr & ~ro).sum() / k:.2f}")


if __name__ == "__main__":
    main()
