"""First use after a fresh install: import, first ``env.step`` and first large vector step, on an empty cache.

    python benchmarks/cold_start.py                       # builds the wheel, installs it into a fresh venv
    python benchmarks/cold_start.py --wheel dist/nullspace_formation-0.1.0-py3-none-any.whl   # that wheel
    python benchmarks/cold_start.py --python .venv/bin/python   # an existing interpreter, empty cache

What is measured, in a fresh process started outside the repository, with ``NSF_CACHE_DIR`` and
``NUMBA_CACHE_DIR`` pointing to a new empty directory (so nothing compiled before is found):

1. ``import nullspace_formation`` (seconds);
2. the first ``env.step``: ``gym.make("NullSpaceFormation-v0")`` + ``reset`` + ``step`` (seconds);
3. the first large vector env step after that: ``gym.make_vec(..., num_envs=1024,
   vectorization_mode="vector_entry_point")`` + ``reset`` + ``step`` (seconds; the parallel kernels);
4. the peak RSS of that process (MiB), and how many kernels it loaded from the prebuilt ones of the wheel,
   loaded from the kernel cache, or compiled (``nullspace_formation.sim.runtime.SOURCES``);

each as wall-clock and as CPU seconds of the process (all its threads). The rows:

- ``prebuilt, cold``: the wheel's prebuilt kernels (portable CPU model), empty cache: what a new user pays;
- ``prebuilt, warm``: the same again, the cache as the first process left it;
- ``compiled, cold`` (unless ``--no-compile-row``): ``NSF_PREBUILT=0``, a new empty cache: every kernel compiles
  for the host CPU (what a checkout, an editable install or another platform pays; ``nsf compile`` ahead of
  time);
- then (unless ``--no-speed``) the steady state of the portable kernels against the host's (the cache the
  ``compiled`` row filled), alternating: the single env (``gym.make`` defaults, zero actions) and the native
  vector env at B = 4096 (``bench_3obs``, random actions), steps/s of the best and the median repeat.

Without ``--wheel`` or ``--python`` the wheel is built from this checkout first (``pip wheel . --no-deps``, which
compiles the prebuilt kernels: ``setup.py``), then installed into a new venv in a temporary directory with its
dependencies from the package index (torch is not needed). VMAS's first step (``vmas.make_env`` +
``reset`` + ``step``, 3 agents, ``navigation``, CPU) is timed beside it when this interpreter can import
vmas. The machine's load average is printed beside the numbers: on a shared machine times grow with it.
"""

from __future__ import annotations

import argparse
import glob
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
from nullspace_formation.sim import runtime
t0, c0 = time.perf_counter(), time.process_time()
env = gym.make("NullSpaceFormation-v0")
env.reset(seed=0)
env.step(env.action_space.sample())
t_env, c_env = time.perf_counter() - t0, time.process_time() - c0
single = dict(runtime.SOURCES)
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
                  "sources_single": single, "sources": dict(runtime.SOURCES),
                  "prebuilt_dir": str(runtime.prebuilt_dir()),
                  "threading_layer": numba.threading_layer(), "module": nullspace_formation.__file__}))
"""

#: steady state of one front end in the measured interpreter (kernels already in the cache); one JSON line
SPEED = r"""
import json, sys, time
import gymnasium as gym, numpy as np
import nullspace_formation
from nullspace_formation.sim import runtime
kind, seconds, repeats = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
if kind == "single":
    env = gym.make("NullSpaceFormation-v0")
    env.reset(seed=0)
    a = np.zeros(env.action_space.shape, dtype=np.float32)
    b = 1
    def step():
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
else:
    b = 4096
    env = gym.make_vec("NullSpaceFormation-v0", num_envs=b, vectorization_mode="vector_entry_point",
                       scenario="bench_3obs")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pool = rng.uniform(-1, 1, (16,) + env.action_space.shape).astype(np.float32)
    it = [0]
    def step():
        env.step(pool[it[0] % 16])
        it[0] += 1
t0 = time.perf_counter()
while time.perf_counter() - t0 < 0.5:
    step()
rates = []
for _ in range(repeats):
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(4):
            step()
        n += 4
    rates.append(n * b / (time.perf_counter() - t0))
print(json.dumps({"rates": rates, "sources": dict(runtime.SOURCES)}))
"""

#: VMAS's first step, when importable
VMAS_PROBE = r"""
import json, time
t0 = time.perf_counter()
import vmas, torch
env = vmas.make_env("navigation", num_envs=1, device="cpu", continuous_actions=True, n_agents=3, seed=0)
env.reset()
env.step([torch.zeros((1, 2)) for _ in env.agents])
print(json.dumps({"first_step_s": time.perf_counter() - t0, "vmas": vmas.__version__}))
"""


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def build_wheel(where: Path) -> Path:
    print(f"building the wheel of {ROOT} (compiles the prebuilt kernels: a few minutes) ...", flush=True)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--wheel-dir", str(where),
                    str(ROOT)], check=True)  # fmt: skip
    wheel = Path(sorted(glob.glob(str(where / "nullspace_formation-*.whl")))[-1])
    print(f"  {wheel.name} ({wheel.stat().st_size / 2**20:.1f} MiB) in {time.perf_counter() - t0:.0f} s", flush=True)
    return wheel


def make_venv(where: Path, wheel: Path) -> Path:
    print(f"creating a venv in {where} and installing {wheel.name} into it (pip) ...", flush=True)
    t0 = time.perf_counter()
    venv.create(where, with_pip=True)
    py = where / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", str(wheel)], check=True)
    print(f"  installed in {time.perf_counter() - t0:.0f} s", flush=True)
    return py


def _env(cache: Path, prebuilt: bool) -> dict:
    env = dict(os.environ, NSF_CACHE_DIR=str(cache), NUMBA_CACHE_DIR=str(cache))
    env["NSF_PREBUILT"] = "1" if prebuilt else "0"
    for name in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES"):
        env.pop(name, None)
    if not os.environ.get("COLD_START_KEEP_PYTHONPATH"):
        env.pop("PYTHONPATH", None)  # the installed package, not a checkout's
    return env


def _run(py: str, code: str, args: list[str], env: dict, cwd: Path) -> dict:
    out = subprocess.run([py, "-c", code, *args], env=env, cwd=cwd, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"the probe failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--python", help="interpreter that has the package installed (default: a new venv)")
    ap.add_argument("--wheel", help="the wheel to install into the new venv (default: build one from here)")
    ap.add_argument("--batch", type=int, default=1024, help="B of the large vector env (default 1024)")
    ap.add_argument("--no-compile-row", action="store_true", help="skip the row that compiles every kernel")
    ap.add_argument("--no-speed", action="store_true", help="skip the portable-against-host steady state")
    ap.add_argument("--speed-rounds", type=int, default=3, help="alternating rounds of the steady state")
    ap.add_argument("--keep-pythonpath", action="store_true",
                    help="pass PYTHONPATH through to the measured interpreter (e.g. to measure a checkout's src/)")
    args = ap.parse_args(argv)
    if args.keep_pythonpath:
        os.environ["COLD_START_KEEP_PYTHONPATH"] = "1"
    with tempfile.TemporaryDirectory(prefix="nsf-cold-") as tmp:
        tmp = Path(tmp)
        if args.python:
            # absolute (not resolved: a venv's python is a symlink to the base interpreter): the probe runs elsewhere
            py = os.path.abspath(args.python)
        else:
            wheel = Path(args.wheel).resolve() if args.wheel else build_wheel(tmp / "dist")
            py = str(make_venv(tmp / "venv", wheel))
        portable, host = tmp / "cache-prebuilt", tmp / "cache-compiled"
        portable.mkdir()
        host.mkdir()
        runs = [("prebuilt, cold (empty cache)", portable, True), ("prebuilt, warm (cache as left)", portable, True)]
        if not args.no_compile_row:
            runs.append(("compiled, cold (NSF_PREBUILT=0, empty cache)", host, False))
        rows = []
        for label, cache, prebuilt in runs:
            print(f"{label}: import, gym.make + reset + step, gym.make_vec B = {args.batch} + reset + step "
                  f"(load average {_load()}) ...", flush=True)
            t0 = time.perf_counter()
            r = _run(py, PROBE, [str(args.batch)], _env(cache, prebuilt), tmp)
            r["label"], r["wall_s"], r["load"] = label, time.perf_counter() - t0, _load()
            rows.append(r)
            print(f"  {r['wall_s']:.0f} s; kernels {r['sources']}", flush=True)
        vmas = None
        probe = subprocess.run([sys.executable, "-c", VMAS_PROBE], capture_output=True, text=True, cwd=tmp)
        if probe.returncode == 0:
            vmas = json.loads(probe.stdout.strip().splitlines()[-1])
        speed = {}
        if not args.no_speed and not args.no_compile_row:
            print("steady state, portable (prebuilt) against host-tuned (compiled) kernels, alternating ...",
                  flush=True)  # fmt: skip
            for _ in range(args.speed_rounds):
                for kind in ("single", "vector"):
                    for name, cache, prebuilt in (("portable", portable, True), ("host", host, False)):
                        r = _run(py, SPEED, [kind, "1.0", "3"], _env(cache, prebuilt), tmp)
                        speed.setdefault((kind, name), []).extend(r["rates"])
    print(f"\nPython: {py}\nPackage: {rows[0]['module']}; prebuilt kernels: {rows[0]['prebuilt_dir']}; "
          f"threading layer {rows[0]['threading_layer']}")
    print("\nWall-clock seconds, CPU seconds of the process in parentheses (on a shared machine the CPU "
          "seconds are the steadier number). Kernels: prebuilt loaded / loaded from the cache / compiled.")
    print(f"\n| run | import (s) | first env.step (s) | first vector step, B = {args.batch} (s) | kernels | "
          "peak RSS (MiB) | load average after |")
    print("|---|---:|---:|---:|---|---:|---|")
    for r in rows:
        k = r["sources"]
        print(f"| {r['label']} | {r['import_s']:.2f} ({r['import_cpu_s']:.2f}) | {r['env_step_s']:.1f} "
              f"({r['env_step_cpu_s']:.1f}) | {r['vector_step_s']:.1f} ({r['vector_step_cpu_s']:.1f}) | "
              f"{k['prebuilt']} / {k['cache']} / {k['compiled']} | {r['peak_rss_mib']:.0f} | {r['load']} |")
    if vmas:
        print(f"\nVMAS {vmas['vmas']} (`navigation`, 3 agents, CPU), first step in a fresh process: "
              f"{vmas['first_step_s']:.1f} s.")
    if speed:
        import statistics

        print("\nSteady state (steps/s, best repeat, median in parentheses):\n")
        print("| front end | portable (prebuilt) | host-tuned (compiled) | portable / host (best) |")
        print("|---|---:|---:|---:|")
        for kind, name in (("single", "`gym.make` defaults, zero actions"), ("vector", "native vector env, B = 4096")):
            p, h = speed[(kind, "portable")], speed[(kind, "host")]
            print(f"| {name} | {max(p):,.0f} ({statistics.median(p):,.0f}) | {max(h):,.0f} "
                  f"({statistics.median(h):,.0f}) | {max(p) / max(h):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
