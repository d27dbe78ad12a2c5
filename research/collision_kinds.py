#!/usr/bin/env python
"""Which pairs collide under a policy: robot-robot (two formation robots) or robot-obstacle, and how fast the
obstacles that are hit move.

    python research/collision_kinds.py --scenario random --seeds 500000:128
    python research/collision_kinds.py --scenario random --seeds 500000:128 --inter-robot-avoidance  # baseline_plus
    python research/collision_kinds.py --scenario realistic --seeds 1000000:128 \
        --policy baselines/distilled_realistic/distilled_realistic.zip

Runs the policy (``--policy``, any ``nsf score --policy``; the analytical baseline by default) over whole
episodes (no termination) and prints, among the episodes with a collision, the share with a robot-robot
contact, with a robot-obstacle contact, and with robot-robot only; then the episodes with a robot-obstacle
contact by the speed of the obstacle at its first contact. Collision thresholds are the scenario's (0.4 m
between robots, 0.35 m to an obstacle centre by default).
"""

from __future__ import annotations

import argparse

import numpy as np

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.physics import config as C
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.tools.policy import make_policy
from nullspace_formation.tools.scoring import parse_seeds

#: obstacle speed bins (m/s): static, slower than a robot (u_max = 0.75), up to 1.2, faster
SPEED_BINS = (0.0, 0.01, 0.75, 1.2, np.inf)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--seeds", default="500000:128", metavar="START:COUNT")
    ap.add_argument("--policy", default="baseline", help="a policy spec of nsf score (default: baseline)")
    ap.add_argument("--inter-robot-avoidance", action="store_true", help="the baseline_plus controller")
    args = ap.parse_args()
    if args.inter_robot_avoidance and args.policy != "baseline":
        ap.error("--inter-robot-avoidance is --policy baseline_plus: give one of them")
    start, count = parse_seeds(args.seeds, 128)
    policy = make_policy("baseline_plus" if args.inter_robot_avoidance else args.policy)
    t = FormationTask(count, args.scenario, **{**policy.env_kwargs, "terminate_on_collision": False})
    t.reset_envs(np.arange(count), seeded_generators(list(range(start, start + count)), count))
    n = t.n
    rr = np.zeros(count, bool)
    ro = np.zeros(count, bool)
    hit_speed = np.full(count, np.nan)  # the speed of the obstacle of each episode's first robot-obstacle contact
    c_rob = t.batch.cfg[:, C.COLL_ROB]
    c_obs = t.batch.cfg[:, C.COLL_OBS]
    on = t.batch.obs_kind != 0
    for _ in range(int(t.horizon.max())):
        t.step(policy.act(t.obs, t))
        p = t.state.pos[:, :n]
        d_rr = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + np.eye(n) * 1e9
        rr |= d_rr.min(axis=(1, 2)) < c_rob
        d_ro = np.linalg.norm(p[:, :, None] - t.ev.obs_pos[:, None], axis=-1)
        d_ro = np.where(on[:, None], d_ro, np.inf)
        new = (d_ro.min(axis=(1, 2)) < c_obs) & ~ro
        for b in np.flatnonzero(new):
            o = np.unravel_index(np.argmin(d_ro[b]), d_ro[b].shape)[1]
            hit_speed[b] = np.hypot(*t.ev.obs_vel[b, o])
        ro |= new
    hit = rr | ro
    k = max(int(hit.sum()), 1)
    print(f"{args.scenario}, seeds {start}:{count}, {policy.name}: {hit.sum()} episodes with a collision "
          f"({hit.mean():.2f}); among them robot-robot {rr.sum() / k:.2f}, robot-obstacle {ro.sum() / k:.2f}, "
          f"robot-robot only {(rr & ~ro).sum() / k:.2f}")
    counts, _ = np.histogram(hit_speed[ro], bins=SPEED_BINS)
    bins = ", ".join(f"[{lo:g}, {hi:g}) m/s: {c}" for lo, hi, c in zip(SPEED_BINS[:-1], SPEED_BINS[1:], counts, strict=True))
    print(f"episodes with a robot-obstacle contact ({int(ro.sum())}) by the speed of the obstacle hit first: {bins}")


if __name__ == "__main__":
    main()
