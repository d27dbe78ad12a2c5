#!/usr/bin/env python
"""The learning curve of a ``train.py`` choice run: the policy alone and the policy searching its best-ranked
picks, round by round of the teacher phase and validation by validation of PPO.

    python docs/make_choice_curve.py runs/train --out docs/figures/choice_curve.png

Reads ``RUN/eval_log.json`` (every validation of the run: the teacher rounds first, at step 0, then PPO's) and
``RUN/teacher/log.json`` (which validations were teacher rounds); writes a PNG and prints the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def points(run: Path) -> list[dict]:
    """One row per validation: its label, the policy's and the search's success and collision rates, and the
    baseline's."""
    history = json.loads((run / "eval_log.json").read_text())["history"]
    teacher = json.loads((run / "teacher" / "log.json").read_text())["rounds"] if (run / "teacher" / "log.json").exists() else []
    rows = []
    for i, rec in enumerate(history):
        label = f"round {teacher[i]['round']}" if i < len(teacher) else f"PPO {rec['timesteps'] / 1e6:.0f} M"
        rows.append({"label": label, "success": rec["success_rate"], "collisions": rec["collision_rate"],
                     "search_success": rec.get("search_success_rate"), "search_collisions": rec.get("search_collision_rate"),
                     "search_m": rec.get("search_m"), "baseline_success": rec["baseline_success_rate"],
                     "baseline_collisions": rec["baseline_collision_rate"]})  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a train.py --out folder of a choice run")
    ap.add_argument("--out", type=Path, default=Path("docs/figures/choice_curve.png"))
    args = ap.parse_args()
    rows = points(args.run)
    x = range(len(rows))
    m = next((r["search_m"] for r in rows if r["search_m"]), None)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    for ax, key, title in ((axes[0], "collisions", "collision rate"), (axes[1], "success", "success rate")):
        ax.plot(x, [r[key] for r in rows], "o-", label="the policy alone")
        if m:
            ax.plot(x, [r[f"search_{key}"] for r in rows], "s-", label=f"searching its {m} best-ranked picks")
        ax.axhline(rows[0][f"baseline_{key}"], color="k", ls="--", lw=1, label="the paper's controller")
        ax.set_title(title)
        ax.set_xticks(list(x), [r["label"] for r in rows], rotation=45, ha="right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{args.run}: validation seeds, teacher rounds then PPO")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print("| validation | collisions | success | searching: collisions | searching: success |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        s_c = "-" if r["search_collisions"] is None else f"{r['search_collisions']:.3f}"
        s_s = "-" if r["search_success"] is None else f"{r['search_success']:.3f}"
        print(f"| {r['label']} | {r['collisions']:.3f} | {r['success']:.3f} | {s_c} | {s_s} |")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
