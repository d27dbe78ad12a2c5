#!/usr/bin/env python
"""The tables of scores in the docs, from the scorecards (JSON) of baselines/<suite>/.

    python baselines/headline.py            # prints the headline table
    python baselines/headline.py --write    # rewrites every generated block of the docs, then baselines/README.md
    python baselines/headline.py --check    # exits 1 naming the files whose blocks differ from the cards

A generated block sits between a marker that says what it holds and ``<!-- scores: end -->``, in README.md,
docs/*.md and baselines/INTRO.md:

- ``<!-- scores: headline -->``: per suite, the paper's baseline, ``baseline_plus``, the planners (``planner``:
  MPPI; ``planner_fixed``: ``planner:samples=32,horizon=20,fixed=1``; ``planner_observed``: the same with
  ``observed=1``) and the shipped policies (:data:`POLICIES`), each with its collision rate, success rate and
  RMS errors (mean over the episodes, 95% bootstrap CI of the mean), and the share of the baseline's colliding
  episodes that it makes collision-free. A card not made yet shows as n/a. Every card scores the suite's seeds
  from the first scoring seed on, so the cards pair up on the episodes they all have (a card made at a larger
  episode count contributes its first ones).
- ``<!-- scores: shipped -->``: the shipped policies on ``realistic`` and ``standard``, best first
  (:func:`ranking`).
- ``<!-- scores: best -->``: which shipped policy is best, which are within noise of it, the best without a
  search, and what ``python train.py`` makes.
- ``<!-- scores: card SUITE/NAME ... -->``: those cards against the policy they were scored against (the
  paper's controller unless the card says otherwise), one row each.
- ``<!-- scores: versus NAME OTHER SUITE ... -->``: two policies' cards paired episode by episode.
- ``<!-- scores: baseline -->``: the paper's controller alone on every suite.

``tests/test_doc_claims.py`` fails when a block differs from what this script makes of the committed cards.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from nullspace_formation.tools.scoring import load_suite, paired_bootstrap_ci, summarize

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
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
#: The learned policies of baselines/ (a card name each; ``_search_`` cards are a policy searching its picks).
SHIPPED = ("choice_search_realistic", "choice_quick_search_realistic", "choice_ppo_search_realistic",
           "choice_finetuned_realistic", "choice_realistic", "choice_ppo_realistic", "distilled_realistic",
           "shared_mixed_n", "ppo_realistic")  # fmt: skip
#: What each shipped card is, in a few words (the "shipped" table).
WHAT = {"choice_search_realistic": "`choice_finetuned_realistic` searching its 4 best-ranked picks",
        "choice_quick_search_realistic": "`choice_quick_realistic` (a 12-min choice student) searching its 4 best-ranked picks",
        "choice_ppo_search_realistic": "`choice_ppo_realistic` searching its 4 best-ranked picks",
        "choice_finetuned_realistic": "a choice student of the observed planner, fine-tuned by PPO",
        "choice_realistic": "a choice student of the observed planner",
        "choice_ppo_realistic": "`python train.py`'s recipe: a choice student, then `MaskablePPO`",
        "distilled_realistic": "`nsf distill`: a residual imitating the planner",
        "shared_mixed_n": "one per-robot PPO residual for N = 3 to 6",
        "ppo_realistic": "a residual PPO on the env's reward",
        "baseline_plus": "the paper's controller with inter-robot avoidance (no learning)",
        "baseline": "the paper's controller (no learning)"}  # fmt: skip
#: The suite the shipped policies were trained for, on which "best" is decided, and the second suite shown.
RANK_SUITE, OTHER_SUITE = "realistic", "standard"
#: The card of the policy ``python train.py`` makes with its defaults, and that policy searching.
TRAIN_PY, TRAIN_PY_SEARCH = "choice_ppo_realistic", "choice_ppo_search_realistic"
COLUMNS = (("collided", "collision rate", 2), ("success", "success", 2), ("rms_shape_m", "RMS shape (m)", 3),
           ("rms_shape_rad", "RMS shape (rad)", 3), ("rms_centroid_m", "RMS centroid (m)", 3),
           ("rms_theta_rad", "RMS theta (rad)", 3))  # fmt: skip
MARK = re.compile(r"<!-- scores: (?P<spec>[^>]*?) -->\n(?P<body>.*?)<!-- scores: end -->", re.S)
END = "<!-- scores: end -->"


# ---------------------------------------------------------------------------------------------------------
# cards
# ---------------------------------------------------------------------------------------------------------
def load_card(suite: str, name: str) -> dict | None:
    p = HERE / suite / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def card(path: str) -> dict:
    """The card ``SUITE/NAME`` (a block's argument); an error naming it when it does not exist."""
    suite, name = path.split("/")
    c = load_card(suite, name)
    if c is None:
        raise FileNotFoundError(f"baselines/{path}.json: no such scorecard")
    return c


def episodes(suite: str, name: str) -> list[dict] | None:
    """The policy's episode rows (the baseline's from any card: every card pairs with it)."""
    if name == "baseline":
        for other in ("baseline", "planner", "baseline_plus", "distilled_realistic", "shared_mixed_n", "ppo_realistic"):
            c = load_card(suite, other)
            if c is not None:
                return c["baseline_episodes"]
        return None
    c = load_card(suite, name)
    return None if c is None else c["policy_episodes"]


def full_card(suite: str, name: str) -> dict | None:
    """``name``'s card on ``suite`` if it scores the suite's default episodes (the cards a ranking compares)."""
    c = load_card(suite, name)
    return c if c is not None and c["seeds"][1] == load_suite(suite).episodes else None


def n_episodes(c: dict) -> str:
    """A card's episodes: ``256``, ``2 x 128`` (two entries), ``4 fixed runs`` (four entries of one episode)."""
    n, k = c["seeds"][1], len(c["entries"])
    return str(n) if k == 1 else f"{k} fixed runs" if n == 1 else f"{k} x {n}"


def against(c: dict) -> str:
    return c.get("against", "baseline")


def is_search(name: str) -> bool:
    return "_search_" in name


def ranking(suite: str = RANK_SUITE) -> list[tuple[str, dict]]:
    """The shipped policies with a card of ``suite``'s default episodes against the paper's controller, lowest
    mean primary cost first (the scorer's one-number summary, docs/scoring.md)."""
    cards = [(n, c) for n in SHIPPED if (c := full_card(suite, n)) is not None and against(c) == "baseline"]
    return sorted(cards, key=lambda nc: nc[1]["summary"]["primary_cost"]["policy"])


def paired(a: dict, b: dict) -> dict:
    """The paired summary of card ``a``'s policy against card ``b``'s on their common episodes."""
    key = [(r["entry"], r["seed"]) for r in a["policy_episodes"]]
    if key != [(r["entry"], r["seed"]) for r in b["policy_episodes"]]:
        raise ValueError(f"{a['policy']} and {b['policy']}: cards of other episodes")
    return summarize(a["policy_episodes"], b["policy_episodes"], seed=a["seeds"][0])


def within_noise(best: dict, others: list[tuple[str, dict]]) -> list[str]:
    """The names of ``others`` whose primary cost is indistinguishable from ``best``'s (paired 95% CI)."""
    return [n for n, c in others if paired(c, best)["primary_cost"]["verdict"] == "indistinguishable"]


# ---------------------------------------------------------------------------------------------------------
# formatting
# ---------------------------------------------------------------------------------------------------------
def cell(values: np.ndarray, digits: int) -> str:
    lo, hi = paired_bootstrap_ci(values)
    if values.size == 1 or lo == hi:
        return f"{values.mean():.{digits}f}"
    return f"{values.mean():.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def diff_cell(s: dict, digits: int, verdict: bool = False) -> str:
    """``policy / other, diff [lo, hi]`` of one metric of a summary (the CI left out when it is a point)."""
    lo, hi = s["ci95"]
    text = f"{s['policy']:.{digits}f} / {s['baseline']:.{digits}f}"
    if lo != hi:
        text += f", {s['diff']:+.{digits}f} [{lo:+.{digits}f}, {hi:+.{digits}f}]"
    return text + (f" {s['verdict']}" if verdict else "")


def command_line(cards: list[str]) -> str:
    files = ", ".join(f"`baselines/{p}.json`" for p in cards)
    return (f"`python baselines/headline.py --write`, from {files} (each card's command: its "
            "`made_by.command`; paired differences with 95% bootstrap CIs)")


# ---------------------------------------------------------------------------------------------------------
# the blocks
# ---------------------------------------------------------------------------------------------------------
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


def shipped() -> str:
    """The shipped policies beside the two controllers, on the default episodes of ``realistic`` and
    ``standard``, in the order of :func:`ranking`."""
    n_rank, n_other = load_suite(RANK_SUITE).episodes, load_suite(OTHER_SUITE).episodes
    ranked = [n for n, _ in ranking()]
    names = ranked + ["baseline_plus", "baseline"]
    lines = [f"`python baselines/headline.py --write`, from the cards `baselines/{RANK_SUITE}/NAME.json` and "
             f"`baselines/{OTHER_SUITE}/NAME.json` ({n_rank} and {n_other} scoring episodes; the paper's controller's "
             "numbers are those of every card, which pairs with it), best first by the primary cost on "
             f"`{RANK_SUITE}`:", "",
             f"| policy | what it is | `{RANK_SUITE}`: collision rate | success | primary cost | "
             f"`{OTHER_SUITE}`: collision rate | success |", "|---|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    for name in names:
        cells = []
        for suite in (RANK_SUITE, OTHER_SUITE):
            c = full_card(suite, "baseline_plus" if name == "baseline" else name)
            side = "baseline" if name == "baseline" else "policy"
            if c is None:
                cells += ["n/a"] * (3 if suite == RANK_SUITE else 2)
                continue
            s = c["summary"]
            cells += [f"{s['collided'][side]:.2f}", f"{s['success'][side]:.2f}"]
            if suite == RANK_SUITE:
                cells.append(f"{s['primary_cost'][side]:.1f}")
        lines.append(f"| `{name}` | {WHAT[name]} | " + " | ".join(cells) + " |")
    left = [f"`{n}` ({load_card(RANK_SUITE, n)['seeds'][1]})" for n in SHIPPED
            if n not in ranked and load_card(RANK_SUITE, n) is not None]  # fmt: skip
    if left:
        lines += ["", f"Not ranked (no card of {n_rank} `{RANK_SUITE}` episodes; its own episode count in brackets): "
                  + ", ".join(left) + "."]  # fmt: skip
    return "\n".join(lines) + "\n"


def best() -> str:
    """What is best, in sentences of fixed form (``tests/test_doc_claims.py`` reads them back)."""
    ranked = ranking()
    n = load_suite(RANK_SUITE).episodes
    (top, top_card), rest = ranked[0], ranked[1:]
    tied = within_noise(top_card, rest)
    alone = [(n_, c) for n_, c in ranked if not is_search(n_)]
    train, train_search = dict(ranked).get(TRAIN_PY), dict(ranked).get(TRAIN_PY_SEARCH)

    def rates(c: dict) -> str:
        s = c["summary"]
        return (f"collisions {s['collided']['policy']:.2f} and success {s['success']['policy']:.2f} (the paper's "
                f"controller: {s['collided']['baseline']:.2f} and {s['success']['baseline']:.2f})")  # fmt: skip

    lines = [f"`python baselines/headline.py --write`, from the cards of `baselines/{RANK_SUITE}/` ({n} scoring "
             "episodes; best: the lowest mean primary cost, docs/scoring.md):", "",
             f"- **Best shipped policy**: `{top}` ({WHAT[top]}): {rates(top_card)}, primary cost "
             f"{top_card['summary']['primary_cost']['policy']:.1f}.",
             "- **Within noise of it** (the paired 95% CI of the primary-cost difference includes 0): "
             + (", ".join(f"`{t}`" for t in tied) if tied else "none") + "."]  # fmt: skip
    if alone:
        a, ac = alone[0]
        lines.append(f"- **Best without a search**: `{a}` ({WHAT[a]}): {rates(ac)}.")
    if train is not None:
        lines.append(f"- **What `python train.py` makes**: `{TRAIN_PY}`, rank {[x for x, _ in ranked].index(TRAIN_PY) + 1} "
                     f"of {len(ranked)}: {rates(train)}"
                     + (f"; searching its 4 best-ranked picks (`{TRAIN_PY_SEARCH}`), "
                        f"{rates(train_search).split(' (')[0]}" if train_search is not None else "") + ".")  # fmt: skip
    return "\n".join(lines) + "\n"


def card_table(paths: list[str]) -> str:
    cards = [card(p) for p in paths]
    others = {against(c) for c in cards}
    if len(others) > 1:
        raise ValueError(f"cards {paths} are against different policies: {sorted(others)}")
    other = others.pop()
    other_label = "the paper's controller" if other == "baseline" else f"`{other}`"
    names = {p.split("/")[1] for p in paths}
    lines = [command_line(paths), "",
             f"| {'card' if len(names) > 1 else 'suite'} (episodes) | collision rate: policy / {other_label}, "
             "difference | success | RMS shape (m) | RMS centroid (m) | primary cost |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for p, c in zip(paths, cards, strict=True):
        suite, name = p.split("/")
        label = f"`{name}` on `{suite}`" if len(names) > 1 else f"`{suite}`"
        s = c["summary"]
        lines.append(f"| {label} ({n_episodes(c)}) | {diff_cell(s['collided'], 2)} | {diff_cell(s['success'], 2)} | "
                     f"{s['rms_shape_m']['policy']:.3f} / {s['rms_shape_m']['baseline']:.3f} | "
                     f"{s['rms_centroid_m']['policy']:.3f} / {s['rms_centroid_m']['baseline']:.3f} | "
                     f"{diff_cell(s['primary_cost'], 1, verdict=True)} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def versus_table(name: str, other: str, suites: list[str]) -> str:
    paths = [f"{s}/{n}" for s in suites for n in (name, other)]
    lines = [command_line(paths), "",
             f"| suite (episodes) | collision rate: `{name}` / `{other}`, difference | success | primary cost |",
             "|---|---|---|---|"]  # fmt: skip
    for s in suites:
        a, b = card(f"{s}/{name}"), card(f"{s}/{other}")
        p = paired(a, b)
        lines.append(f"| `{s}` ({n_episodes(a)}) | {diff_cell(p['collided'], 2)} | {diff_cell(p['success'], 2)} | "
                     f"{diff_cell(p['primary_cost'], 1, verdict=True)} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def baseline_table() -> str:
    cards = [(s, "baseline") for s in SUITES] + [("realistic", "baseline_seeds_1000000_1024")]
    cards = [(s, n, c) for s, n in cards if (c := load_card(s, n)) is not None]
    lines = [command_line([f"{s}/{n}" for s, n, _ in cards]).replace("; paired differences with 95% bootstrap CIs", ""),
             "", "| suite (episodes) | primary cost | collision rate | mean min clearance (m) | RMS shape (m) | "
             "RMS centroid (m) | RMS theta (rad) | success |", "|---|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for s, _, c in cards:
        m = {k: v["baseline"] for k, v in c["summary"].items()}
        lines.append(f"| `{s}` ({n_episodes(c)}) | {m['primary_cost']:.1f} | {m['collided']:.2f} | "
                     f"{m['min_clearance_m']:+.3f} | {m['rms_shape_m']:.3f} | {m['rms_centroid_m']:.3f} | "
                     f"{m['rms_theta_rad']:.3f} | {m['success']:.2f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def block(spec: str) -> str:
    """The text of the block whose marker says ``spec``."""
    kind, *args = spec.split()
    if kind == "headline" and not args:
        return headline()
    if kind == "shipped" and not args:
        return shipped()
    if kind == "best" and not args:
        return best()
    if kind == "card" and args:
        return card_table(args)
    if kind == "versus" and len(args) >= 3:
        return versus_table(args[0], args[1], args[2:])
    if kind == "baseline" and not args:
        return baseline_table()
    raise ValueError(f"<!-- scores: {spec} -->: not a block this script makes")


def render(text: str) -> str:
    """``text`` with every generated block made anew from the cards."""
    return MARK.sub(lambda m: f"<!-- scores: {m['spec']} -->\n{block(m['spec'])}{END}", text)


def files() -> list[Path]:
    """The files that may hold generated blocks."""
    return [ROOT / "README.md", HERE / "INTRO.md", *sorted((ROOT / "docs").glob("*.md"))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="rewrite every generated block, then baselines/README.md "
                    "from baselines/INTRO.md and the cards")  # fmt: skip
    ap.add_argument("--check", action="store_true", help="exit 1 if a generated block or baselines/README.md is stale")
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    # (beside this script) README.md = INTRO.md + the cards
    from make_scorecards import index_text, write_index

    if not (args.write or args.check):
        print(headline())
        return 0
    stale = []
    for p in files():
        text = p.read_text()
        new = render(text)
        if new != text:
            stale.append(p.relative_to(ROOT))
            if args.write:
                p.write_text(new)
    if args.write:
        write_index()
    elif (HERE / "README.md").read_text() != index_text():
        stale.append((HERE / "README.md").relative_to(ROOT))
    print(("rewrote: " if args.write else "stale: ") + (", ".join(map(str, stale)) or "none"))
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
