"""Two revisions of the package, A/B in one run: the points of ``benchmarks/throughput.py`` alternately.

    git archive HEAD~1 src | tar -x -C /tmp/before      # the revision to compare against
    python benchmarks/ab.py --before /tmp/before/src     # this checkout's src/ against it

Each round runs every point once for each revision (in its own subprocess, ``throughput.py --worker``, the
revision by ``PYTHONPATH``), the revisions' order alternating from round to round, so that the machine's drift
falls on both. Points: the single env with its defaults and zero actions (``single-default``), gymnasium's
CartPole-v1 (the same interpreter for both: a yardstick of the machine's speed during each revision's
points), and the native vector env at B = 4096 on ``bench_3obs`` (``native``; ``native-B`` at another B).
Prints env-steps/s of the best and the median repeat per revision and point, and their ratios. Compile each
revision's kernels into its kernel cache beforehand (``nsf compile`` with that ``PYTHONPATH``): a point's
warm-up is not timed, but a compile in it makes the round long. ``--cache-before`` / ``--cache-after`` set
``NSF_CACHE_DIR`` for each.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import load_average  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
POINTS = {"single-default": 1, "cartpole": 1, "native": 4096}


def batch(point: str) -> int:
    """B of a point: ``native-64`` is the native vector env at B = 64."""
    kind, _, b = point.partition("-") if point.startswith("native-") else (point, "", "")
    return int(b) if b else POINTS[kind]


def run(point: str, src: str, cache: str | None, seconds: float, repeats: int) -> list[float]:
    kind = "native" if point.startswith("native") else point
    cfg = {"kind": kind, "B": batch(point), "seconds": seconds, "repeats": repeats, "scenario": "bench_3obs"}
    env = dict(os.environ, PYTHONPATH=src)
    if cache:
        env["NSF_CACHE_DIR"] = cache
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "throughput.py"), "--worker", json.dumps(cfg)],
                         capture_output=True, text=True, env=env, cwd=ROOT)  # fmt: skip
    if out.returncode != 0:
        raise SystemExit(f"{point} ({src}) failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])["rates"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", required=True, help="src/ folder of the revision to compare against")
    ap.add_argument("--after", default=str(ROOT / "src"), help="src/ folder of the new revision (default: here)")
    ap.add_argument("--cache-before", help="NSF_CACHE_DIR of the revision before (default: the user cache)")
    ap.add_argument("--cache-after", help="NSF_CACHE_DIR of the new revision (default: the user cache)")
    ap.add_argument("--points", default=",".join(POINTS),
                    help=f"comma-separated, of {list(POINTS)} and native-B (the native vector env at B)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=1.0, help="seconds per timed repeat")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats per point and round")
    args = ap.parse_args(argv)
    revs = {"before": (args.before, args.cache_before), "after": (args.after, args.cache_after)}
    points = [p for p in args.points.split(",") if p]
    rates: dict[tuple[str, str], list[float]] = {}
    print(f"load average at the start: {load_average()}", flush=True)
    for r in range(args.rounds):
        order = ["before", "after"] if r % 2 == 0 else ["after", "before"]
        for kind in points:
            for rev in order:
                got = run(kind, *revs[rev], args.seconds, args.repeats)
                rates.setdefault((kind, rev), []).extend(got)
                print(f"round {r + 1} {kind:15s} {rev:6s} best {max(got):>12,.0f}", flush=True)
    print(f"load average at the end: {load_average()}\n")
    print("| point | B | before: best (median) | after: best (median) | after / before (best) | (median) |")
    print("|---|---:|---:|---:|---:|---:|")
    for kind in points:
        b, a = rates[(kind, "before")], rates[(kind, "after")]
        print(f"| {kind} | {batch(kind)} | {max(b):,.0f} ({statistics.median(b):,.0f}) | {max(a):,.0f} "
              f"({statistics.median(a):,.0f}) | {max(a) / max(b):.2f} | {statistics.median(a) / statistics.median(b):.2f} |")
    if "cartpole" in points and "single-default" in points:
        for rev in ("before", "after"):
            s, c = rates[("single-default", rev)], rates[("cartpole", rev)]
            print(f"\n{rev}: single env / CartPole-v1 = {max(s) / max(c):.2f} (best), "
                  f"{statistics.median(s) / statistics.median(c):.2f} (median)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
