#!/usr/bin/env python
"""Does the observation's frame matter to a student of the observed planner? The same labelled decisions,
fitted in the world's frame and in the reference's (``observation_frame="reference"``), scored closed-loop.

    python research/frame_probe.py --pairs runs/choice_v1/teacher/pairs_0.npz --episodes 128

The pairs are a ``train.py --init-from planner`` round's (``OUT/teacher/pairs_K.npz``, world frame); their
observations are turned into the reference's frame for the second student (the costs do not depend on the
frame). Each student is fitted as the teacher start fits it (``tools/teacher.fit``) and validated on the
validation seeds ``500000:EPISODES`` alone. Prints a table.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from nullspace_formation.rl.frames import to_reference_frame  # noqa: E402
from nullspace_formation.tools.scoring import VALIDATION_SEED_START, SuiteEntry, run_episodes, summarize  # noqa: E402
from nullspace_formation.tools.teacher import Pairs, fit, student_logits  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", nargs="+", required=True, help="OUT/teacher/pairs_K.npz files (world frame)")
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--inter-robot-avoidance", action="store_true")
    ap.add_argument("--batch-size", type=int, default=4096)
    ap.add_argument("--frames", nargs="+", default=["world", "reference"])
    args = ap.parse_args()
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import VecNormalize

    from nullspace_formation.frontends.sb3 import make_vec_env
    from nullspace_formation.tools.choice_search import TaskChoiceRanker
    from nullspace_formation.tools.policy import PolicySpec

    parts = []
    for f in args.pairs:
        with np.load(f) as z:
            parts.append(Pairs.from_arrays({k: z[k] for k in z.files}))
    world = Pairs.join(parts)
    console = Console()
    base = {"scenario": "realistic", "action_mode": "choice", "residual_scale": 1.0, "decision_gate": 1.0}
    if args.inter_robot_avoidance:
        base["controller"] = {"inter_robot_avoidance": True}
    seeds = list(range(VALIDATION_SEED_START, VALIDATION_SEED_START + args.episodes))
    rows = []
    for frame in args.frames:
        pairs = world
        if frame == "reference":
            n, k = 3, 4
            obs, vobs = world.obs.copy(), world.value_obs.copy()
            to_reference_frame(obs, n, k)
            to_reference_frame(vobs, n, k)
            # the running sums of every visited observation cannot be turned: use those of the value samples
            pairs = Pairs(obs, world.costs, vobs, world.value_returns, world.running_returns, len(vobs),
                          vobs.astype(np.float64).sum(0), (vobs.astype(np.float64) ** 2).sum(0))  # fmt: skip
        else:
            vobs = world.value_obs
            pairs = Pairs(world.obs, world.costs, vobs, world.value_returns, world.running_returns, len(vobs),
                          vobs.astype(np.float64).sum(0), (vobs.astype(np.float64) ** 2).sum(0))  # fmt: skip
        kw = {**base, "observation_frame": frame}
        venv = VecNormalize(make_vec_env(2, seed=0, **kw), gamma=0.98)
        model = MaskablePPO("MlpPolicy", venv, policy_kwargs={"net_arch": list(args.net_arch)}, seed=0, device="cpu")
        t0 = time.time()
        losses = fit(model, pairs, venv, epochs=args.epochs, batch_size=args.batch_size, learning_rate=1e-3, regret_weight=1.0,
                     temperature=0.05, seed=0)  # fmt: skip
        logits = student_logits(model, venv)
        ranker = TaskChoiceRanker(lambda o, lg=logits: lg(o).astype(np.float64), pairs.obs.shape[1], frame)
        acting = {k: v for k, v in kw.items() if k != "scenario"}
        res = run_episodes(SuiteEntry("realistic", None, None), seeds, PolicySpec(frame, ranker, acting))
        s = summarize(res, res)
        rows.append((frame, len(pairs.obs), losses["best_pick_share"], s["success"]["policy"], s["collided"]["policy"],
                     float(np.mean([r["rms_centroid_m"] for r in res])), time.time() - t0))  # fmt: skip
        console.print(f"{frame}: done in {time.time() - t0:.0f} s")
    t = Table(title=f"student of the observed planner by observation frame - validation 500000:{args.episodes}")
    for c in ("frame", "decisions", "best pick (train)", "success", "collisions", "RMS centroid (m)", "wall (s)"):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(r[0], f"{r[1]:,}", f"{r[2]:.2f}", f"{r[3]:.3f}", f"{r[4]:.3f}", f"{r[5]:.3f}", f"{r[6]:.0f}")
    console.print(t)


if __name__ == "__main__":
    main()
