"""First use after a fresh install: import, first ``env.step`` and first large vector step, on an empty cache.

    python benchmarks/cold_start.py                       # a fresh venv with the package installed from here
    python benchmarks/cold_start.py --python .venv/bin/python   # an existing interpreter, empty cache

What is measured, in a fresh process started outside the repository, with ``NSF_CACHE_DIR`` and
``NUMBA_CACHE_DIR`` pointing to a new empty directory (so nothing compiled before is found):

1. ``import nullspace_formation`` (seconds);
2. the first ``env.step``: ``gym.make("NullSpaceFormation-v0")`` + ``reset`` + ``step`` (seconds; the kernels
   compile here);
3. the first large vector env step after that: ``gym.make_vec(..., num_envs=1024,
   vectorization_mode="vector_entry_point")`` + ``reset`` + ``step`` (seconds; the parallel kernels);
4. the peak RSS of that process (MiB);

each as wall-clock and as CPU seconds of the process (all its threads).

Then the same once more with the cache filled (what every later process pays). Without ``--python`` a new
venv is made in a temporary directory and the package is installed into it from this checkout with pip
(its dependencies from the package index; torch is not needed). The machine's load average is printed
beside the numbers: on a shared machine compile times grow with it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: runs in the measured interpreter; prints one JSON line
PROBE = r"""
import json, resource, sys, time
t0, c0 = time.perf_counter(), time.process_time()
import nullspace_formation
t_import, c_import = time.perf_counter() - t0, time.process_time() - c0
import gymnasium as gym
import numpy as np
t0, c0 = time.perf_counter(), time.process_time()
env = gym.make("NullSpaceFormation-v0")
env.reset(seed=0)
env.step(env.action_space.sample())
t_env, c_env = time.perf_counter() - t0, time.process_time() - c0
print("first env.step done", file=sys.stderr, flush=True)
b = int(sys.argv[1])
t0, c0 = time.perf_counter(), time.process_time()
venv = gym.make_vec("NullSpaceFormation-v0", num_envs=b, vectorization_mode="vector_entry_point")
venv.reset(seed=0)
venv.step(np.zeros(venv.action_space.shape, dtype=np.float32))
t_vec, c_vec = time.perf_counter() - t0, time.process_time() - c0
import numba
print(json.dumps({"import_s": t_import, "env_step_s": t_env, "vector_step_s": t_vec,
                  "import_cpu_s": c_import, "env_step_cpu_s": c_env, "vector_step_cpu_s": c_vec,
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "threading_layer": numba.threading_layer(), "module": nullspace_formation.__file__}))
"""


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def make_venv(where: Path) -> Path:
    print(f"creating a venv in {where} and installing {ROOT} into it (pip) ...", flush=True)
    t0 = time.perf_counter()
    venv.create(where, with_pip=True)
    py = where / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", str(ROOT)], check=True)
    print(f"  installed in {time.perf_counter() - t0:.0f} s", flush=True)
    return py


def probe(py: str, cache: Path, batch: int, cwd: Path) -> dict:
    env = dict(os.environ, NSF_CACHE_DIR=str(cache), NUMBA_CACHE_DIR=str(cache))
    if not os.environ.get("COLD_START_KEEP_PYTHONPATH"):
        env.pop("PYTHONPATH", None)  # the installed package, not a checkout's
    out = subprocess.run([py, "-c", PROBE, str(batch)], env=env, cwd=cwd, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"the probe failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--python", help="interpreter that has the package installed (default: a new venv)")
    ap.add_argument("--batch", type=int, default=1024, help="B of the large vector env (default 1024)")
    ap.add_argument("--keep-pythonpath", action="store_true",
                    help="pass PYTHONPATH through to the measured interpreter (e.g. to measure a checkout's src/)")
    args = ap.parse_args(argv)
    if args.keep_pythonpath:
        os.environ["COLD_START_KEEP_PYTHONPATH"] = "1"
    with tempfile.TemporaryDirectory(prefix="nsf-cold-") as tmp:
        tmp = Path(tmp)
        # absolute (not resolved: a venv's python is a symlink to the base interpreter): the probe runs elsewhere
        py = os.path.abspath(args.python) if args.python else str(make_venv(tmp / "venv"))
        cache = tmp / "cache"
        cache.mkdir()
        rows = []
        for label in ("cold (empty cache)", "warm (cache filled)"):
            print(f"{label}: import, gym.make + reset + step, gym.make_vec B = {args.batch} + reset + step "
                  f"(load average {_load()}) ...", flush=True)
            t0 = time.perf_counter()
            r = probe(py, cache, args.batch, tmp)
            r["label"], r["wall_s"], r["load"] = label, time.perf_counter() - t0, _load()
            rows.append(r)
            print(f"  {r['wall_s']:.0f} s", flush=True)
    print(f"\nPython: {py}\nPackage: {rows[0]['module']}; threading layer {rows[0]['threading_layer']}")
    print("\nWall-clock seconds, CPU seconds of the process in parentheses (on a shared machine the CPU "
          "seconds are the steadier number).")
    print(f"\n| run | import (s) | first env.step (s) | first vector step, B = {args.batch} (s) | "
          "peak RSS (MiB) | load average after |")
    print("|---|---:|---:|---:|---:|---|")
    for r in rows:
        print(f"| {r['label']} | {r['import_s']:.2f} ({r['import_cpu_s']:.2f}) | {r['env_step_s']:.1f} "
              f"({r['env_step_cpu_s']:.1f}) | {r['vector_step_s']:.1f} ({r['vector_step_cpu_s']:.1f}) | "
              f"{r['peak_rss_mib']:.0f} | {r['load']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
