#!/usr/bin/env python
"""Write the scorecards of baselines/: every policy given on every suite, JSON + one markdown table.

    python baselines/make_scorecards.py                          # baseline, baseline_plus, zero, random on every suite
    python baselines/make_scorecards.py --policies runs/ppo/best_model.zip --suites realistic --tag ppo
    python baselines/make_scorecards.py --policies runs/choice/student.npz:search=4 --suites realistic --tag choice_search
    python baselines/make_scorecards.py --planner --policies                 # only the (expensive) planner
    python baselines/make_scorecards.py --planner planner:samples=32,horizon=20,fixed=1 --tag planner_fixed --policies

Each scorecard is `nsf score --policy P --suite S --out baselines/S/P.json` (default scoring seeds
1000000:EPISODES, the suite's default episode count). baselines/README.md collects the markdown tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as nsf score: torch's idle workers sleep (tools/cli.py)

from nullspace_formation.tools.choice_search import split_search_spec  # noqa: E402
from nullspace_formation.tools.scoring import markdown_table, score  # noqa: E402

HERE = Path(__file__).resolve().parent
SUITES = ("paper", "standard", "realistic", "large")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policies", nargs="*", default=["baseline", "baseline_plus", "zero", "random"])
    ap.add_argument("--planner", nargs="?", const="planner", default=None, metavar="SPEC",
                    help="also the privileged planner (expensive: minutes per suite), with its default settings or "
                    "SPEC = planner:NAME=VALUE,... (its card is then planner.json, or TAG.json with --tag)")  # fmt: skip
    ap.add_argument("--suites", nargs="+", default=list(SUITES))
    ap.add_argument("--tag", default=None, help="file name for a PATH.zip or PATH.npz policy (default: its stem) or for the "
                    "planner given with --planner (default: planner)")  # fmt: skip
    ap.add_argument("--seeds", default=None, metavar="START:COUNT", help="as nsf score (default: the suite's)")
    args = ap.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    policies = list(args.policies) + ([args.planner] if args.planner else [])
    for suite in args.suites:
        for pol in policies:
            file, opts = split_search_spec(pol)  # a choice policy that searches: PATH.npz:search=M
            name = Path(file).stem if opts is None else Path(file).stem + "_" + opts.replace("=", "").replace(",", "_")
            if args.tag and file.endswith((".zip", ".npz")):
                name = args.tag
            if pol.startswith("planner"):
                name = args.tag or "planner"
            if args.seeds and not args.tag:  # a --tag is the card's whole name
                name += "_seeds_" + args.seeds.replace(":", "_")
            out = HERE / suite / f"{name}.json"
            t0 = time.time()
            res = score(pol, suite, seeds=args.seeds, out=str(out), show=True)
            seeds = f" --seeds {args.seeds}" if args.seeds else ""
            res["made_by"] = {"command": f"nsf score --policy {pol} --suite {suite}{seeds} --out {out.relative_to(HERE.parent)}",
                              "wall_s": round(time.time() - t0, 1), "commit": commit, "machine": platform.platform()}
            if pol.startswith("planner"):
                res["made_by"]["planner"] = planner_compute(pol, suite, res)
            out.write_text(json.dumps(res, indent=1))
            (HERE / suite / f"{name}.md").write_text(
                f"### {name} vs baseline on `{suite}` (seeds {res['seeds'][0]}:{res['seeds'][1]} per entry)\n\n"
                f"`{res['made_by']['command']}` ({res['made_by']['wall_s']} s, commit {commit})\n\n"
                + markdown_table(res) + "\n")


def planner_compute(spec: str, suite: str, res: dict) -> dict:
    """The planner's settings and compute on this suite: simulated env-steps per control step and episode, and
    wall ms per control step (all the suite's episodes of an entry planned together in one batch; the card's
    wall time, which includes the baseline's run, a fraction of a second)."""
    from nullspace_formation.tools.planner import describe, parse_planner_spec
    from nullspace_formation.tools.scoring import _dt, _horizon_s, load_suite

    st = load_suite(suite)
    steps = sum(int(round(_horizon_s(e) / _dt(e))) for e in st.entries)
    settings = describe(parse_planner_spec(spec))
    wall = res["made_by"]["wall_s"]
    return {"settings": settings, "control_steps": steps, "episodes_per_batch": res["seeds"][1],
            "env_steps_per_control_step": settings["env_steps_per_control_step_per_episode"] * res["seeds"][1],
            "wall_ms_per_control_step": round(1000 * wall / steps, 1),
            "wall_ms_per_control_step_per_episode": round(1000 * wall / steps / res["seeds"][1], 2)}  # fmt: skip


def index_text() -> str:
    """baselines/README.md: the intro (baselines/INTRO.md) then every scorecard table, suite by suite."""
    parts = [(HERE / "INTRO.md").read_text().rstrip() + "\n"] if (HERE / "INTRO.md").exists() else ["# Scorecards\n"]
    for suite in SUITES:
        cards = sorted((HERE / suite).glob("*.md")) if (HERE / suite).exists() else []
        if cards:
            parts.append(f"\n## Suite `{suite}`\n")
            parts += ["\n" + c.read_text() for c in cards]
    return "".join(parts)


def write_index() -> None:
    (HERE / "README.md").write_text(index_text())


if __name__ == "__main__":
    main()
    write_index()
