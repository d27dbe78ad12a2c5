"""``python same_scores.py A.json B.json``: two ``nsf score`` files give the same scores (every number but the
measured times); exits 1 naming the first difference."""

import json
import sys

#: keys of measured wall-clock or CPU time, which differ between any two runs
TIMED = ("seconds", "time_s", "compute", "per_step", "wall", "elapsed", "date", "machine")


def strip(x):
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items() if not any(t in k for t in TIMED)}
    if isinstance(x, list):
        return [strip(v) for v in x]
    return x


a, b = (strip(json.load(open(p))) for p in sys.argv[1:3])
if a != b:
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            sys.exit(f"the scores differ at {k!r}: {str(a.get(k))[:300]} against {str(b.get(k))[:300]}")
print("the same scores with and without the prebuilt kernels")
