#!/usr/bin/env python
"""What the learned ranking adds to a choice policy's search: its M best-ranked candidates against M random ones.

    python research/search_prior.py                                  # M = 1 2 4 8, realistic, 500000:256 (~4 min)
    python research/search_prior.py --search 4 --seeds 500000:128 --out runs/search_prior.json

For each M, the choice policy (``--policy``, default ``choice_finetuned_realistic``) is scored on the validation
seeds as ``nsf score --policy PATH.npz:search=M`` scores it (tools/choice_search.py: at its gated steps the M
candidates are rolled out with the observed planner's model and the cheapest is acted on), and then with the
same gate and search but the M candidates drawn at random at every step (without replacement, seeded) instead
of ranked by the policy. Both search the same number of candidates, so the difference is what the learned
ranking is worth. M = 1 with a random ranking is a random candidate at the gated steps, without search.

Prints one row per run and a summary table; ``--out`` writes them as JSON. Validation seeds only: this is the
table the committed setting (``search=4``) was chosen on, see research/NOTES.md.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from nullspace_formation.tools.choice_policy import ChoicePolicy
from nullspace_formation.tools.choice_search import ChoiceSearch, SearchSettings
from nullspace_formation.tools.policy import PolicySpec, acting_kwargs, read_choice_policy
from nullspace_formation.tools.scoring import (
    _dt,
    _horizon_s,
    load_suite,
    parse_validation_seeds,
    run_episodes,
)

#: the committed policies live in baselines/, beside this folder
BASELINES = Path(__file__).resolve().parents[1] / "baselines"
POLICY = BASELINES / "choice_finetuned_realistic" / "choice_finetuned_realistic.npz"


@dataclass
class RandomRanking(ChoicePolicy):
    """The choice policy's gate and candidates, with logits drawn uniformly at random at every call."""

    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def logits(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.random((len(obs), self.candidates.shape[0]))


def rates(rows: list[dict]) -> dict[str, float]:
    """Collision and success rates and the mean of the episodes' RMS centroid errors, as ``nsf score`` has them."""
    return {key: float(np.mean([r[col] for r in rows]))
            for key, col in (("collisions", "collided"), ("success", "success"), ("rms_centroid_m", "rms_centroid_m"))}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default=str(POLICY), help="a choice policy PATH.npz (default: %(default)s)")
    ap.add_argument("--suite", default="realistic")
    ap.add_argument("--seeds", default="500000:256", metavar="START:COUNT", help="validation seeds (default: %(default)s)")
    ap.add_argument("--search", type=int, nargs="+", default=[1, 2, 4, 8], metavar="M")
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    args = ap.parse_args()
    start, count = parse_validation_seeds(args.seeds, 256)
    seeds = list(range(start, start + count))
    policy, meta = read_choice_policy(args.policy)
    suite = load_suite(args.suite)
    for m in args.search:
        ChoiceSearch(policy, SearchSettings(candidates=m))  # every M checked before the first run
    console = Console()
    steps = sum(int(round(_horizon_s(e) / _dt(e))) for e in suite.entries)
    rows = []
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console) as prog:  # fmt: skip
        bar = prog.add_task(f"{2 * len(args.search)} runs of {count} episodes", total=2 * len(args.search) * steps)
        for m in args.search:
            for ranking in ("learned", "random"):
                ranked = policy if ranking == "learned" else RandomRanking(
                    policy.obs_mean, policy.obs_scale, policy.layers, policy.candidates, policy.gate,
                    np.random.default_rng(start + m))  # fmt: skip
                search = ChoiceSearch(ranked, SearchSettings(candidates=m))
                spec = PolicySpec(f"search={m}", search, acting_kwargs(meta["env_kwargs"]))
                t0 = time.perf_counter()
                episodes = []
                for e in suite.entries:
                    episodes += run_episodes(e, seeds, spec, progress=lambda k: prog.advance(bar, k))
                row = {"search": m, "ranking": ranking, **rates(episodes),
                       "gated_share": search.stats["gated"] / (search.stats["control_steps"] * count),
                       "wall_s": round(time.perf_counter() - t0, 1)}  # fmt: skip
                prog.console.print(json.dumps(row))
                rows.append(row)
    table = Table(title=f"{Path(args.policy).stem} searching M candidates on {args.suite} {start}:{count}")
    for col in ("M", "ranking", "collisions", "success", "RMS centroid (m)", "gated steps", "wall (s)"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(str(r["search"]), r["ranking"], f"{r['collisions']:.3f}", f"{r['success']:.3f}",
                      f"{r['rms_centroid_m']:.3f}", f"{r['gated_share']:.2f}", f"{r['wall_s']:.0f}")  # fmt: skip
    console.print(table)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"policy": args.policy, "suite": args.suite, "seeds": [start, count],
                                              "rows": rows}, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
