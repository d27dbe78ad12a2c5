#!/usr/bin/env python
"""Choose the planner's settings on validation seeds (never the scoring seeds): a small grid, its log.

    python research/tune_planner.py                       # the committed log: research/planner_tuning.{json,md}
    python research/tune_planner.py --episodes 8 --configs "samples=8,horizon=10" "samples=16,horizon=15"

Each configuration runs the planner on ``--episodes`` validation episodes (seeds from
``VALIDATION_SEED_START``) of each scenario, paired with the paper's baseline on the same seeds; the log
keeps, per configuration and scenario, the mean primary cost, collision rate, success, the RMS errors and the
planner's compute (simulated env-steps per control step and episode, wall ms per control step for the batch).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from nullspace_formation.tools.planner import describe
from nullspace_formation.tools.policy import make_policy
from nullspace_formation.tools.scoring import VALIDATION_SEED_START, SuiteEntry, run_episodes

HERE = Path(__file__).resolve().parent
METRICS = ("primary_cost", "collided", "success", "rms_shape_m", "rms_shape_rad", "rms_centroid_m", "rms_theta_rad")
#: the committed log's grid: less compute, the default, half the authority, a 10x hotter temperature
CONFIGS = (
    "samples=8,horizon=10",
    "samples=16,horizon=15",
    "samples=16,horizon=15,residual_scale=0.5",
    "samples=16,horizon=15,temperature=0.5",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", nargs="+", default=["random", "realistic"])
    ap.add_argument("--episodes", type=int, default=8, help="validation episodes per scenario")
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), help="planner options NAME=VALUE,...")
    ap.add_argument("--out", default=str(HERE / "planner_tuning"), help="writes OUT.json and OUT.md")
    args = ap.parse_args()
    seeds = list(range(VALIDATION_SEED_START, VALIDATION_SEED_START + args.episodes))
    entries = [SuiteEntry(s) for s in args.scenarios]
    base = {e.label: run_episodes(e, seeds, make_policy("baseline")) for e in entries}
    log = {"command": "python research/tune_planner.py " + " ".join(
        f"--{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(args).items() if k != "out"),
        "seeds": [seeds[0], len(seeds)], "machine": platform.platform(), "baseline": {}, "configs": []}  # fmt: skip
    for label, rows in base.items():
        log["baseline"][label] = {m: float(np.mean([r[m] for r in rows])) for m in METRICS}
    t_all = time.time()
    for c, opts in enumerate(args.configs):
        spec = make_policy("planner:" + opts)
        res = {"options": opts, "settings": describe(spec.act.settings), "scenarios": {}}
        for e in entries:
            t0 = time.time()
            spec.act.stats.update(control_steps=0, env_steps=0, wall_s=0.0)
            rows = run_episodes(e, seeds, spec)
            st = spec.act.stats
            summ = {m: float(np.mean([r[m] for r in rows])) for m in METRICS}
            b = base[e.label]
            summ["avoided"] = int(sum(1 for r, q in zip(rows, b, strict=True) if q["collided"] and not r["collided"]))
            summ["baseline_collided"] = int(sum(q["collided"] for q in b))
            summ["wall_ms_per_control_step"] = 1000 * st["wall_s"] / max(1, st["control_steps"])
            summ["wall_s"] = round(time.time() - t0, 1)
            res["scenarios"][e.label] = summ
            print(f"[{c + 1}/{len(args.configs)}] {opts:45s} {e.label:10s} cost {summ['primary_cost']:7.2f} "
                  f"(baseline {log['baseline'][e.label]['primary_cost']:.2f}) collided {summ['collided']:.2f} "
                  f"avoided {summ['avoided']}/{summ['baseline_collided']} {summ['wall_ms_per_control_step']:.0f} ms/step "
                  f"{summ['wall_s']} s", flush=True)  # fmt: skip
        res["mean_primary_cost"] = float(np.mean([v["primary_cost"] for v in res["scenarios"].values()]))
        log["configs"].append(res)
    best = min(log["configs"], key=lambda r: r["mean_primary_cost"])
    log["best"] = best["options"]
    log["wall_s"] = round(time.time() - t_all, 1)
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps(log, indent=1))
    lines = [f"# Planner tuning (validation seeds {seeds[0]}:{len(seeds)})", "", f"`{log['command']}`", "",
             "| options | env-steps / control step / episode | " + " | ".join(
                 f"{s} cost | {s} collided | {s} avoided | {s} ms/step" for s in base) + " |",
             "|---|---:|" + "---:|" * (4 * len(base))]  # fmt: skip
    lines.append("| baseline | 0 | " + " | ".join(
        f"{log['baseline'][s]['primary_cost']:.2f} | {log['baseline'][s]['collided']:.2f} | - | -" for s in base) + " |")
    for r in log["configs"]:
        sc = r["scenarios"]
        lines.append(f"| `{r['options']}` | {r['settings']['env_steps_per_control_step_per_episode']} | " + " | ".join(
            f"{sc[s]['primary_cost']:.2f} | {sc[s]['collided']:.2f} | {sc[s]['avoided']}/{sc[s]['baseline_collided']} | "
            f"{sc[s]['wall_ms_per_control_step']:.0f}" for s in base) + " |")  # fmt: skip
    lines += ["", f"Lowest mean primary cost: `{log['best']}`. Total {log['wall_s']} s."]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
