#!/usr/bin/env python
"""How far a trained policy's scores move when the math library takes another code path, as on another CPU.

    python benchmarks/score_repro.py                              # the committed PPO policy on `realistic`
    python benchmarks/score_repro.py --policy runs/ppo/best_model.zip --suite standard --seeds 1000000:32

Scores the policy twice for each inference precision, float32 (SB3's ``model.predict``, what scoring did
before) and float64 (what ``nsf score`` does): once in a child process as this machine runs it, once in a
child with ``MKL_CBWR=COMPATIBLE``, which makes MKL use its generic kernels, as a CPU of another family
would use its own (it moves float32 actions by up to 2.4e-7, as an AVX-512 Intel CPU against an AVX2 AMD one
does). Prints, per precision, the largest relative difference of every metric between the two, the
outcome flags that flipped, and (``--card``) the same against a committed scorecard.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(policy: str, suite: str, seeds: str, precision: str, out: str) -> None:
    from nullspace_formation.tools import policy as P
    from nullspace_formation.tools import scoring

    if precision == "float32":  # the old path: SB3's own predict on float32 normalised observations
        real = P.load_sb3_policy

        def float32_policy(path):
            spec = real(path)
            p = Path(path)
            meta_path, norm_path = P.sidecars(p)
            meta = P.read_meta(meta_path, p)
            model = P.load_model(p, meta_path, meta)
            from nullspace_formation.frontends.sb3 import make_vec_env

            norm = P.load_vecnormalize(norm_path, make_vec_env(1, **meta["env_kwargs"]))

            def act(obs, task):
                return model.predict(norm.normalize_obs(obs), deterministic=True)[0]

            return P.PolicySpec(spec.name, act, spec.env_kwargs)

        P.load_sb3_policy = float32_policy
    res = scoring.score(policy, suite, seeds=seeds, show=False)
    Path(out).write_text(json.dumps(res))


def max_rel(got: dict, want: dict) -> dict[str, float]:
    worst: dict[str, float] = {}
    for g, w in zip(got["policy_episodes"], want["policy_episodes"], strict=True):
        for k, v in w.items():
            if k in ("entry", "seed"):
                continue
            d = abs(g[k] - v) / max(abs(v), abs(g[k]), 1e-300) if g[k] != v else 0.0
            worst[k] = max(worst.get(k, 0.0), d)
    return worst


def flips(got: dict, want: dict) -> int:
    from nullspace_formation.tools.scoring import OUTCOME_FLAGS

    return sum(g[k] != w[k] for g, w in zip(got["policy_episodes"], want["policy_episodes"], strict=True)
               for k in OUTCOME_FLAGS)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default=str(ROOT / "baselines/ppo_realistic/ppo_realistic.zip"))
    ap.add_argument("--suite", default="realistic")
    ap.add_argument("--seeds", default="1000000:128")
    ap.add_argument("--card", default=None, help="a committed scorecard json to compare with as well")
    ap.add_argument("--keep", default=None, metavar="DIR", help="keep the four scorecards (json) in DIR")
    ap.add_argument("--compare", nargs=2, metavar=("A.json", "B.json"),
                    help="only compare two scorecards (e.g. a card before and after re-scoring) and exit")
    ap.add_argument("--child", nargs=2, metavar=("PRECISION", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.policy, args.suite, args.seeds, *args.child)
        return
    if args.compare:
        a, b = (json.loads(Path(f).read_text()) for f in args.compare)
        rel = max_rel(b, a)
        print(f"{args.compare[0]} -> {args.compare[1]}: outcome flags flipped {flips(b, a)}")
        print("largest relative difference per episode metric: "
              + ", ".join(f"{m} {v:.1e}" for m, v in rel.items()))  # fmt: skip
        for m, sa in a["summary"].items():
            sb = b["summary"][m]
            if (sa["policy"], sa["diff"]) != (sb["policy"], sb["diff"]):
                print(f"  {m}: policy {sa['policy']!r} -> {sb['policy']!r}, diff {sa['diff']!r} -> {sb['diff']!r}")
        return
    from rich.console import Console
    from rich.table import Table

    from nullspace_formation.tools.scoring import CROSS_CPU_ATOL, CROSS_CPU_RTOL, scorecard_differences

    card = json.loads(Path(args.card).read_text()) if args.card else None
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        if args.keep:
            tmp = args.keep
            Path(tmp).mkdir(parents=True, exist_ok=True)
        for precision in ("float32", "float64"):
            for path, extra in (("native", {}), ("generic", {"MKL_CBWR": "COMPATIBLE"})):
                out = Path(tmp) / f"{precision}_{path}.json"
                cmd = [sys.executable, __file__, "--policy", args.policy, "--suite", args.suite, "--seeds", args.seeds,
                       "--child", precision, str(out)]  # fmt: skip
                subprocess.run(cmd, check=True, env={**os.environ, **extra})
                res[precision, path] = json.loads(out.read_text())
    cols = {f"{pr}: native vs generic MKL": (res[pr, "generic"], res[pr, "native"]) for pr in ("float32", "float64")}
    if card is not None:
        cols.update({f"{pr} here vs the card": (res[pr, "native"], card) for pr in ("float32", "float64")})
    t = Table(title=f"{Path(args.policy).name} on {args.suite} ({args.seeds}): largest relative difference of "
                    "each per-episode metric")  # fmt: skip
    t.add_column("metric")
    for c in cols:
        t.add_column(c, justify="right")
    metrics = [k for k in res["float64", "native"]["policy_episodes"][0] if k not in ("entry", "seed")]
    rels = {c: max_rel(a, b) for c, (a, b) in cols.items()}
    for m in metrics:
        t.add_row(m, *(f"{rels[c][m]:.1e}" for c in cols))
    t.add_row("outcome flags flipped", *(str(flips(a, b)) for a, b in cols.values()))
    t.add_row(f"within rtol {CROSS_CPU_RTOL:g} / atol {CROSS_CPU_ATOL:g}",
              *("yes" if not scorecard_differences(a, b, CROSS_CPU_RTOL, CROSS_CPU_ATOL) else "no"
                for a, b in cols.values()))  # fmt: skip
    Console(width=160).print(t)
    for precision in ("float32", "float64"):
        s = res[precision, "native"]["summary"]["primary_cost"]
        print(f"{precision}: primary cost diff {s['diff']!r}, policy {s['policy']!r}")


if __name__ == "__main__":
    main()
