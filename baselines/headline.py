#!/usr/bin/env python
"""The headline table of baselines/README.md, from the scorecards (JSON) of baselines/<suite>/.

    python baselines/headline.py            # prints the markdown; --write puts it at the top of README.md

Per suite: the paper's baseline, ``baseline_plus``, the planners (``planner``: MPPI; ``planner_fixed``:
``planner:samples=32,horizon=20,fixed=1``; ``planner_observed``: the same with ``observed=1``) and the learned policies
(``distilled_realistic``, ``choice_realistic``, ``choice_finetuned_realistic``, ``choice_search_realistic``: that
policy with ``:search=4``, ``choice_quick_search_realistic``: ``choice_quick_realistic`` with it, ``choice_ppo_realistic`` (``python
train.py``'s) and ``choice_ppo_search_realistic`` (it with ``:search=4``), ``shared_mixed_n``, ``ppo_realistic``), each with its collision rate, success rate and RMS errors (mean
over the episodes, 95% bootstrap CI of the mean), and the share of the baseline's colliding episodes that it
makes collision-free. A card not made yet shows as n/a. Every card scores the suite's seeds from the first
scoring seed on, so the cards pair up on the episodes they all have (a card made at a larger episode count
contributes its first ones).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from nullspace_formation.tools.scoring import paired_bootstrap_ci

HERE = Path(__file__).resolve().parent
SUITES = ("paper", "standard", "realistic", "large")
POLICIES = (("baseline", "paper baseline"), ("baseline_plus", "`baseline_plus`"), ("planner", "`planner` (privileged)"),
            ("planner_fixed", "`planner`, fixed candidates (privileged)"),
            ("planner_observed", "`planner`, fixed candidates, from what a policy observes"),
            ("distilled_realistic", "distilled (`distilled_realistic`)"),
            ("choice_realistic", "choice student near obstacles (`choice_realistic`)"),
            ("choice_finetuned_realistic", "that student fine-tuned on the outcome (`choice_finetuned_realistic`)"),
            ("choice_search_realistic", "that student searching its 4 best-ranked picks (`choice_search_realistic`)"),
            ("choice_quick_search_realistic", "a 12-min choice student searching its 4 best-ranked picks (`choice_quick_realistic`)"),
            ("choice_ppo_realistic", "`python train.py`'s choice policy (`choice_ppo_realistic`)"),
            ("choice_ppo_search_realistic", "that policy searching its 4 best-ranked picks (`choice_ppo_search_realistic`)"),
            ("shared_mixed_n", "shared per-robot (`shared_mixed_n`)"), ("ppo_realistic", "PPO (`ppo_realistic`)"))  # fmt: skip
COLUMNS = (("collided", "collision rate", 2), ("success", "success", 2), ("rms_shape_m", "RMS shape (m)", 3),
           ("rms_shape_rad", "RMS shape (rad)", 3), ("rms_centroid_m", "RMS centroid (m)", 3),
           ("rms_theta_rad", "RMS theta (rad)", 3))  # fmt: skip
BEGIN, END = "<!-- headline:begin -->", "<!-- headline:end -->"


def load_card(suite: str, name: str) -> dict | None:
    p = HERE / suite / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def episodes(suite: str, name: str) -> list[dict] | None:
    """The policy's episode rows (the baseline's from any card: every card pairs with it)."""
    if name == "baseline":
        for other in ("baseline", "planner", "baseline_plus", "distilled_realistic", "shared_mixed_n", "ppo_realistic"):
            card = load_card(suite, other)
            if card is not None:
                return card["baseline_episodes"]
        return None
    card = load_card(suite, name)
    return None if card is None else card["policy_episodes"]


def cell(values: np.ndarray, digits: int) -> str:
    lo, hi = paired_bootstrap_ci(values)
    if values.size == 1 or lo == hi:
        return f"{values.mean():.{digits}f}"
    return f"{values.mean():.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def suite_table(suite: str) -> tuple[str, dict]:
    rows = {name: episodes(suite, name) for name, _ in POLICIES}
    # the episodes every card scored (cards made at another episode count share the first seeds of each entry)
    keys = {name: [(r["entry"], r["seed"]) for r in eps] for name, eps in rows.items() if eps is not None}
    common = set.intersection(*map(set, keys.values())) if keys else set()
    for name, eps in rows.items():
        if eps is not None:
            rows[name] = [r for r in eps if (r["entry"], r["seed"]) in common]
    ref = [(r["entry"], r["seed"]) for r in rows["baseline"]] if rows["baseline"] else None
    for name, eps in rows.items():
        if eps is not None and ref is not None and [(r["entry"], r["seed"]) for r in eps] != ref:
            raise ValueError(f"baselines/{suite}/{name}.json scores its episodes in another order than the baseline")
    n_ep = len(ref) if ref is not None else 0
    head = "| policy | " + " | ".join(c[1] for c in COLUMNS) + " | baseline collisions made collision-free |"
    lines = [head, "|---|" + "---:|" * (len(COLUMNS) + 1)]
    base_hit = np.array([r["collided"] for r in rows["baseline"]]) > 0 if rows["baseline"] else None
    facts: dict = {"episodes": n_ep}
    for name, label in POLICIES:
        eps = rows[name]
        if eps is None:
            lines.append(f"| {label} | " + " | ".join("n/a" for _ in COLUMNS) + " | n/a |")
            continue
        cells = [cell(np.array([r[m] for r in eps], dtype=float), d) for m, _, d in COLUMNS]
        hit = np.array([r["collided"] for r in eps]) > 0
        if name == "baseline" or base_hit is None or not base_hit.any():
            freed = "-" if name == "baseline" or base_hit is None else "0 of 0"
        else:
            k = int((base_hit & ~hit).sum())
            freed = f"{k} of {int(base_hit.sum())} ({k / base_hit.sum():.0%})"
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {freed} |")
    have = [np.array([r["collided"] for r in eps]) > 0 for eps in rows.values() if eps is not None]
    if have:
        facts["collide_under_every_policy"] = int(np.logical_and.reduce(have).sum())
        facts["policies"] = [n for n, eps in rows.items() if eps is not None]
    return "\n".join(lines), facts


def headline() -> str:
    parts = ["`python baselines/headline.py --write` (from the JSON scorecards in `baselines/<suite>/`; mean over "
             "the scoring episodes that every card of the suite has, 95% bootstrap CI of the mean in brackets; n/a: "
             "card not made yet)", ""]
    for suite in SUITES:
        table, facts = suite_table(suite)
        unav = facts.get("collide_under_every_policy")
        note = "" if unav is None else (f" {unav} of {facts['episodes']} episodes collide under every policy "
                                        f"with a card ({', '.join(facts['policies'])}).")  # fmt: skip
        parts += [f"**`{suite}`** ({facts['episodes']} episodes).{note}", "", table, ""]
    return "\n".join(parts).rstrip() + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help=f"replace the text between {BEGIN} and {END} in "
                    "baselines/INTRO.md, then rewrite baselines/README.md from it and the cards")  # fmt: skip
    args = ap.parse_args()
    text = headline()
    print(text)
    if args.write:
        p = HERE / "INTRO.md"
        s = p.read_text()
        if BEGIN not in s or END not in s:
            raise SystemExit(f"{p}: no {BEGIN} ... {END} markers to replace")
        a, rest = s.split(BEGIN, 1)
        p.write_text(a + BEGIN + "\n" + text + END + rest.split(END, 1)[1])
        from make_scorecards import write_index  # (beside this script) README.md = INTRO.md + the cards

        write_index()

if __name__ == "__main__":
    main()
