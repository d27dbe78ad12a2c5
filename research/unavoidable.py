#!/usr/bin/env python
"""The episodes of a suite that the privileged planner does not make collision-free: what hits what.

    python research/unavoidable.py --suite realistic            # obstacle speeds only (seconds)
    python research/unavoidable.py --suite realistic --rerun    # first contacts (as long as the card)
    python research/unavoidable.py --suite realistic --stronger planner:samples=64,horizon=25

Reads ``baselines/<suite>/planner.json``, reruns the planner (the card's settings) on the card's episodes of
each entry with a planner collision (the same batch as the card, so the same numbers: the planner's
perturbations are drawn for the whole batch), checks that the same episodes collide, and prints, for each, the first contact: robot-robot or robot-obstacle, and for a robot-obstacle
contact the obstacle's speed against the robots' top speed ``u_max`` (an obstacle faster than the robots,
aimed at them, cannot be outrun). Without ``--rerun`` it only compares, per such episode, the fastest
obstacle's speed at the start with ``u_max``, and the same share among the episodes the planner keeps free.
``--stronger SPEC`` then runs a planner with more compute (SPEC) on those episodes alone (one batch) and says
which of them still collide.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.physics import config as C
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.tools.policy import make_policy
from nullspace_formation.tools.scoring import SuiteEntry, load_suite

#: the scorecards it reads are those of baselines/, beside this folder
BASELINES = Path(__file__).resolve().parents[1] / "baselines"


def first_contacts(entry: SuiteEntry, seeds: list[int], spec: str) -> list[dict]:
    pol = make_policy(spec)
    kw = {**pol.env_kwargs, "terminate_on_collision": False}
    if entry.n_robots is not None:
        kw["n_robots"] = entry.n_robots
    t = FormationTask(len(seeds), entry.source(), **kw)
    t.reset_envs(np.arange(len(seeds)), seeded_generators(seeds, len(seeds)))
    n, b = t.n, len(seeds)
    c_rob, c_obs = t.batch.cfg[:, C.COLL_ROB], t.batch.cfg[:, C.COLL_OBS]
    on = t.batch.obs_kind != 0
    out: list[dict | None] = [None] * b
    for k in range(int(t.horizon.max())):
        t.step(pol.act(t.obs, t))
        p = t.state.pos[:, :n]
        d_rr = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + np.eye(n) * 1e9
        d_ro = np.where(on[:, None], np.linalg.norm(p[:, :, None] - t.ev.obs_pos[:, None], axis=-1), np.inf)
        for i in np.flatnonzero(t.ev.collision):
            if out[i] is not None:
                continue
            rr = d_rr[i].min() < c_rob[i]
            ro = d_ro[i].min() < c_obs[i]
            row = {"seed": seeds[i], "t_s": round((k + 1) * t.dt, 1), "robot_robot": bool(rr), "robot_obstacle": bool(ro),
                   "u_max": float(t.u_max[i, 0])}  # fmt: skip
            if ro:
                j = int(np.unravel_index(np.argmin(d_ro[i]), d_ro[i].shape)[1])
                row["obstacle_speed"] = float(np.linalg.norm(t.ev.obs_vel[i, j]))
                row["obstacle_faster"] = row["obstacle_speed"] > row["u_max"]
            out[i] = row
    return [r for r in out if r is not None]


def fastest_obstacles(entry: SuiteEntry, seeds: list[int]) -> np.ndarray:
    """Per episode: the fastest active obstacle's speed at the start over the robots' ``u_max``."""
    t = FormationTask(len(seeds), entry.source(), n_robots=entry.n_robots)
    t.reset_envs(np.arange(len(seeds)), seeded_generators(seeds, len(seeds)))
    speed = np.where(t.batch.obs_kind != 0, np.linalg.norm(t.ev.obs_vel, axis=-1), 0.0)
    return speed.max(axis=1, initial=0.0) / t.u_max[:, 0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", required=True)
    ap.add_argument("--rerun", action="store_true", help="rerun the planner for the first contacts")
    ap.add_argument("--stronger", default=None, metavar="SPEC", help="a planner:NAME=VALUE,... to try on them")
    args = ap.parse_args()
    card = json.loads((BASELINES / args.suite / "planner.json").read_text())
    opts = card.get("made_by", {}).get("planner", {}).get("settings")
    spec = "planner" if not opts else "planner:" + ",".join(
        f"{k}={v}" for k, v in opts.items() if k != "env_steps_per_control_step_per_episode")  # fmt: skip
    st = load_suite(args.suite)
    if not args.rerun:
        for e in st.entries:
            eps = [r for r in card["policy_episodes"] if r["entry"] == e.label]
            ratio = fastest_obstacles(e, [r["seed"] for r in eps])
            hit = np.array([r["collided"] for r in eps]) > 0
            for name, m in (("planner collides", hit), ("planner collision-free", ~hit)):
                print(f"{args.suite} {e.label}: {name}: {m.sum()} episodes, with an obstacle faster than the "
                      f"robots (speed > u_max) in {(ratio[m] > 1).sum()}; fastest obstacle / u_max median "
                      f"{np.median(ratio[m]) if m.any() else float('nan'):.2f}")  # fmt: skip
            seeds = [r["seed"] for r in eps if r["collided"]]
            if args.stronger and seeds:
                from nullspace_formation.tools.scoring import run_episodes

                rows = run_episodes(e, seeds, make_policy(args.stronger))
                left = [r["seed"] for r in rows if r["collided"]]
                print(f"{args.suite} {e.label}: {args.stronger} on those {len(seeds)} episodes: {len(left)} still "
                      f"collide {left}", flush=True)  # fmt: skip
        return
    rows = []
    for e in st.entries:
        eps = [r for r in card["policy_episodes"] if r["entry"] == e.label]
        hit = sorted(r["seed"] for r in eps if r["collided"])
        if hit:
            found = first_contacts(e, [r["seed"] for r in eps], spec)
            if sorted(r["seed"] for r in found) != hit:
                raise SystemExit(f"{e.label}: the rerun collides in other episodes than the card ({hit})")
            for r in found:
                rows.append({"entry": e.label, **r})
                print(rows[-1], flush=True)
    faster = sum(1 for r in rows if r.get("obstacle_faster"))
    print(f"{args.suite}: {len(rows)} episodes the planner does not make collision-free; first contact "
          f"robot-robot in {sum(r['robot_robot'] for r in rows)}, robot-obstacle in "
          f"{sum(r['robot_obstacle'] for r in rows)}, of them with an obstacle faster than the robots in {faster}")


if __name__ == "__main__":
    main()
