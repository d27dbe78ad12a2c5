"""Throughput of the gymnasium front ends in env-steps per second; results go to docs/benchmarks.md and
benchmarks/results/throughput.json (formatted by benchmarks/tables.py).

    .venv/bin/python benchmarks/throughput.py                      # every point, section of docs/benchmarks.md
    .venv/bin/python benchmarks/throughput.py --repeats 3 --seconds 0.5 --no-write   # a quick look

What is timed is the whole step a learner pays for: the action check, the analytical controller (the
baseline is computed every step, residual mode), the integration, the observation, the reward and the
autoreset of finished episodes (``reset()`` after ``terminated or truncated`` for the single env; the
vector envs' own autoreset). Workload: ``envs/bench_3obs.toml``, the default family (``envs/random.toml``)
with exactly 3 obstacle slots (``obstacles.count = [3, 3]``; an obstacle drawn to start on the formation is
dropped, so about 2.9 are active on average), 3 robots, residual mode, random actions in [-1, 1] drawn
beforehand (a pool cycled through), ``terminate_on_collision=True``.

Front ends:

- ``gym.make`` single env with its default wrappers (OrderEnforcing, PassiveEnvChecker);
- beside gymnasium's ``CartPole-v1`` (issue 29): ``gym.make("NullSpaceFormation-v0")`` with every default (the
  ``random`` family) and zero actions, and ``gym.make("CartPole-v1")`` with random actions (a constant push
  ends its episodes within about 10 steps), both reset when an episode ends; the two alternate in
  ``--pair-rounds`` rounds of one subprocess each (the machine's speed drifts), and the table reports the
  best and the median repeat over all rounds;
- the native vector env ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` at each B;
- gymnasium's ``SyncVectorEnv`` over B ``gym.make`` envs (``vectorization_mode="sync"``) at B = 64;
- the native vector env again on numba's ``omp`` threading layer (GNU OpenMP, the fallback when TBB cannot be
  loaded; B >= ``core.PARALLEL_MIN_BATCH``; ``--no-omp-rows`` skips them), with ``OMP_WAIT_POLICY=PASSIVE``
  (idle workers sleep: what a user should set with OpenMP) and ``ACTIVE`` (idle workers spin);
- VMAS (when importable): ``simple_spread`` and ``navigation`` with 3 agents on the CPU at the same B values,
  random continuous actions, ``env.step`` only (its episodes do not end within the timed steps: no resets).

Every point runs in its own subprocess (its own peak RSS, no thread pools of one point interfering with
another), is warmed up (JIT compilation or cache load, first touch), then timed in ``--repeats`` repeats of
about ``--seconds`` each. The table reports the best repeat (the least disturbed by other processes on a
shared machine) and the median.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_model, load_average  # noqa: E402
from tables import MARKERS, block, fmt_rate, save, stats  # noqa: E402
from tables import throughput_label as label  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "NullSpaceFormation-v0"
BEGIN, END = MARKERS["throughput"]
HEADING = "## Gymnasium env throughput"
POOL = 16  # random actions drawn beforehand and cycled through


# --------------------------------------------------------------------------------------------------------
# one point (runs in a subprocess)
# --------------------------------------------------------------------------------------------------------
def _time(step, batch: int, seconds: float, repeats: int) -> list[float]:
    """Env-steps/s of ``repeats`` timed repeats of ``step()`` (one call = ``batch`` env-steps)."""
    t0 = time.perf_counter()
    n = 0
    while n < 5 or time.perf_counter() - t0 < min(0.5, seconds):  # warm-up
        step()
        n += 1
    rates = []
    for _ in range(repeats):
        n = 0
        t0 = time.perf_counter()
        while True:
            for _ in range(4):
                step()
            n += 4
            dt = time.perf_counter() - t0
            if dt >= seconds:
                break
        rates.append(n * batch / dt)
    return rates


def run_point(cfg: dict) -> dict:
    kind, bsz, seconds, repeats = cfg["kind"], cfg["B"], cfg["seconds"], cfg["repeats"]
    extra: dict = {}
    if kind.startswith("vmas-"):
        import torch
        import vmas

        env = vmas.make_env(kind[5:], num_envs=bsz, device="cpu", continuous_actions=True, n_agents=3, seed=0)
        env.reset()
        gen = torch.Generator().manual_seed(0)
        pool = [[torch.rand((bsz, 2), generator=gen) * 2 - 1 for _ in env.agents] for _ in range(POOL)]
        it = [0]

        def step():
            env.step(pool[it[0] % POOL])
            it[0] += 1

        extra = {
            "vmas": vmas.__version__,
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
        }
    else:
        import gymnasium as gym
        import numba
        import numpy as np

        import nullspace_formation  # noqa: F401  (registers the env)

        kw = {"scenario": cfg["scenario"], "action_mode": "residual"}
        rng = np.random.default_rng(0)
        if kind in ("single-default", "cartpole", "single"):
            # one env through gym.make: with its defaults and zero actions (beside CartPole's random ones), or
            # the benchmark's scenario with random actions
            env = {"single-default": lambda: gym.make(ENV_ID), "cartpole": lambda: gym.make("CartPole-v1"),
                   "single": lambda: gym.make(ENV_ID, **kw)}[kind]()  # fmt: skip
            env.reset(seed=0)
            if kind == "single-default":
                pool = [np.zeros(env.action_space.shape, dtype=np.float32)] * POOL
            elif kind == "cartpole":
                pool = [int(a) for a in rng.integers(0, 2, POOL)]
            else:
                pool = rng.uniform(-1, 1, (POOL,) + env.action_space.shape).astype(np.float32)
            it = [0]

            def step():
                _, _, te, tr, _ = env.step(pool[it[0] % POOL])
                it[0] += 1
                if te or tr:
                    env.reset()

        else:
            mode = {"native": "vector_entry_point", "sync": "sync"}[kind]
            env = gym.make_vec(ENV_ID, num_envs=bsz, vectorization_mode=mode, **kw)
            env.reset(seed=0)
            pool = rng.uniform(-1, 1, (POOL,) + env.action_space.shape).astype(np.float32)
            it = [0]

            def step():
                env.step(pool[it[0] % POOL])
                it[0] += 1

        # numba starts its threads (and picks their layer) at get_num_threads: TBB must be loadable by then
        nullspace_formation.configure_threads()
        extra = {"numba_threads": numba.get_num_threads()}
        if kind == "native":
            task = env.task
            extra["active_obstacles"] = float((task.batch.obs_kind != 0).sum(axis=1).mean())
    rates = _time(step, bsz, seconds, repeats)
    if kind in ("native", "sync", "single", "single-default") and "numba_threads" in extra:
        import numba

        try:
            extra["threading_layer"] = numba.threading_layer()
        except ValueError:  # no parallel region ran (B below the parallel threshold)
            extra["threading_layer"] = "-"
    return {"rates": rates, "rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, **extra}


# --------------------------------------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------------------------------------
def vmas_available() -> str | None:
    """VMAS's version when it can be imported (in a subprocess: torch is not imported here)."""
    out = subprocess.run([sys.executable, "-c", "import vmas; print(vmas.__version__)"], capture_output=True,
                         text=True, cwd=ROOT)  # fmt: skip
    return out.stdout.strip() if out.returncode == 0 else None


def spawn(cfg: dict, threads: int | None = None) -> dict:
    env = dict(os.environ)
    env.setdefault("PYTHONPATH", str(ROOT / "src"))
    if threads:
        env["NUMBA_NUM_THREADS"] = str(threads)
        env["OMP_NUM_THREADS"] = str(threads)  # torch's intra-op threads (VMAS)
    env.update(cfg.get("environ", {}))
    out = subprocess.run([sys.executable, __file__, "--worker", json.dumps(cfg)], capture_output=True, text=True,
                         cwd=ROOT, env=env)  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(f"point {cfg} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])






def results_data(args, command: str, results: list[tuple[dict, dict]], vmas_version: str | None, loads: tuple) -> dict:
    """What the block of docs/benchmarks.md shows (``benchmarks/tables.py`` formats it): each point's rates as
    their median and best, with the facts of its worker."""
    rows = [{"cfg": cfg, **{k: v for k, v in res.items() if k != "rates"}, **stats(res["rates"])}
            for cfg, res in results]  # fmt: skip
    return {"command": command, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "cpu": cpu_model(),
            "cpu_count": os.cpu_count(), "system": platform.system(), "arch": platform.machine(),
            "python": platform.python_version(), "loads": list(loads), "repeats": args.repeats,
            "seconds": args.seconds, "scenario": args.scenario, "batch_sizes": args.batch_sizes,
            "vmas": "skipped" if args.no_vmas else vmas_version, "rows": rows}  # fmt: skip


def write_section(path: Path, block: str) -> None:
    """Replace this script's block between its markers; never touch the rest of the file."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f"# Benchmarks\n\n{HEADING}\n\n{block}\n")
        return
    text = path.read_text()
    pat = re.compile(re.escape(BEGIN.split(" (")[0]) + r".*?" + re.escape(END), re.S)
    placeholder = re.compile(re.escape(HEADING) + r"\n\n\(to come\)\n")
    if pat.search(text):
        text = pat.sub(lambda _: block, text, count=1)
    elif placeholder.search(text):
        text = placeholder.sub(lambda _: f"{HEADING}\n\n{block}\n", text, count=1)
    else:
        text = text.rstrip("\n") + f"\n\n{HEADING}\n\n{block}\n"
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--batch-sizes", default="1,64,1024,4096", help="comma-separated B of the native vector env"
    )
    ap.add_argument("--sync-batch", type=int, default=64, help="B of gymnasium's SyncVectorEnv (0: skip)")
    ap.add_argument("--seconds", type=float, default=1.5, help="seconds per timed repeat")
    ap.add_argument(
        "--repeats", type=int, default=5, help="timed repeats per point (best and median reported)"
    )
    ap.add_argument("--scenario", default="bench_3obs", help="scenario or family under envs/")
    ap.add_argument("--no-vmas", action="store_true", help="skip VMAS even when it is importable")
    ap.add_argument("--pair-rounds", type=int, default=3,
                    help="rounds of the single env (defaults) and CartPole-v1, alternating (0: skip them)")
    ap.add_argument("--threads", type=int, default=None, help="numba (and torch) threads (default: theirs)")
    ap.add_argument("--no-omp-rows", "--no-spin-rows", dest="spin_rows", action="store_false",
                    help="skip the native env rows on GNU OpenMP (PASSIVE and ACTIVE)")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"), help="markdown file to update")
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(run_point(json.loads(args.worker))))
        return 0
    args.batch_sizes = [int(b) for b in args.batch_sizes.split(",") if b]
    common = {"seconds": args.seconds, "repeats": args.repeats, "scenario": args.scenario}
    sys.path.insert(0, str(ROOT / "src"))
    from nullspace_formation.sim.core import PARALLEL_MIN_BATCH  # smaller batches run no parallel region

    # the package's default and, interleaved with it at each B (the machine's speed drifts), the same env on
    # GNU OpenMP, the fallback layer, with sleeping and with spinning workers
    plan = [{"kind": "single", "B": 1}]
    for _ in range(args.pair_rounds):
        plan += [{"kind": "single-default", "B": 1}, {"kind": "cartpole", "B": 1}]
    for b in args.batch_sizes:
        plan.append({"kind": "native", "B": b})
        if args.spin_rows and b >= PARALLEL_MIN_BATCH:
            plan += [{"kind": "native", "B": b, "environ": {"NUMBA_THREADING_LAYER": "omp", "OMP_WAIT_POLICY": pol}}
                     for pol in ("PASSIVE", "ACTIVE")]  # fmt: skip
    if args.sync_batch:
        plan.append({"kind": "sync", "B": args.sync_batch})
    vmas_version = None if args.no_vmas else vmas_available()
    if vmas_version is None and not args.no_vmas:
        print("VMAS was not found (not importable): timing this env only.")
    elif vmas_version is not None:
        plan += [
            {"kind": f"vmas-{sc}", "B": b} for sc in ("simple_spread", "navigation") for b in args.batch_sizes
        ]
    loads = [load_average()]
    results = []
    for cfg in plan:
        res = spawn({**cfg, **common}, args.threads)
        print(f"{label(cfg):<70} B={cfg['B']:<5} best {fmt_rate(max(res['rates'])):>12} env-steps/s   "
              f"peak RSS {res['rss_mib']:.0f} MiB", flush=True)  # fmt: skip
        same = next((r for c, r in results if c == cfg), None)
        if same is not None:  # another round of an alternating pair: one row of all its repeats
            same["rates"] += res["rates"]
            same["rss_mib"] = max(same["rss_mib"], res["rss_mib"])
        else:
            results.append((cfg, res))
    loads.append(load_average())
    command = "python benchmarks/throughput.py" + (" " + shlex.join(sys.argv[1:]) if sys.argv[1:] else "")
    data = results_data(args, command, results, vmas_version, tuple(loads))
    text = block("throughput", data)
    print()
    print(text)
    if not args.no_write:
        write_section(Path(args.out), text)
        print(f"\nwrote the section between the throughput markers of {args.out}, and {save('throughput', data, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
