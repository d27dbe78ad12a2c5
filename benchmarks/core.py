"""Throughput of the core (controller + integration) in env-steps per second; results go to docs/benchmarks.md
and benchmarks/results/core.json (formatted by benchmarks/tables.py).

    .venv/bin/python benchmarks/core.py --out docs/benchmarks.md          # what `make bench` runs
    .venv/bin/python benchmarks/core.py --batch-sizes 1,4096 --seconds 4   # a quick look, no file written

One env step is what a vector env does per step in residual mode with a zero residual: integrate every robot
over one control period under the analytical baseline's commands (``core.advance``), then run the controller
and the sensors at the new state (``core.evaluate``: references, obstacles, potentials, errors, the baseline
computed every step, clearance). Outputs are preallocated and reused (``out=``), as a vector env uses them.
The fused ``core.step`` (the same numbers in one pass) is timed beside the two calls.

Scenario: ``envs/paper_exp1.toml`` (3 robots; 2 static obstacles and 1 patrolling), replicated B times, the
environments started at states spread evenly over the baseline's 50 s episode, so that a batch holds every
phase of it (about 12 % of robot-steps inside an obstacle's region). Timed segments of at most 100 steps run
from that spread and are reset (untimed) between segments, so the mix does not drift past the horizon.

Each point is warmed up (JIT compilation, first touch of the arrays) and then timed in ``--repeats`` repeats
of about ``--seconds / --repeats`` seconds each; the table gives the median repeat (and the best). With
``--numpy`` (on by default) the benchmark-only plain-numpy prototype (``benchmarks/numpy_prototype.py``) is
timed on the same states, after checking that it computes the same numbers as the core.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import resource
import shlex
import sys
import time
from dataclasses import fields
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numba
import numpy as np
from machine import cpu_model, load_average  # noqa: E402
from tables import MARKERS, block, core_others_line, core_rows, core_target_line, save, stats  # noqa: E402

import nullspace_formation as nsf
from nullspace_formation.scenarios import batching
from nullspace_formation.sim import core

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = MARKERS["core"]
SEGMENT = 100  # steps per timed segment before the batch is reset to its start spread


# --------------------------------------------------------------------------------------------------------
# machine facts
# --------------------------------------------------------------------------------------------------------


def machine() -> dict:
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        usable = os.cpu_count()
    return {
        "cpu": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "usable_cpus": usable,
        "os": f"{platform.system()} {platform.release()} {platform.machine()}",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "numba_threads": numba.get_num_threads(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "unset"),
    }




def cpu_ticks() -> tuple[int, int, int] | None:
    """(busy, total) clock ticks of the whole machine and this process's own ticks (Linux /proc)."""
    try:
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        own = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        idle = f[3] + (f[4] if len(f) > 4 else 0)
        return sum(f[:8]) - idle, sum(f[:8]), int(own[11]) + int(own[12])  # utime + stime
    except (OSError, ValueError, IndexError):
        return None


def others_cpus(start, end) -> float | None:
    """CPUs that other processes kept busy on average between two :func:`cpu_ticks` snapshots."""
    if start is None or end is None or end[1] <= start[1]:
        return None
    ncpu = os.cpu_count() or 1
    busy, total, own = (e - s for s, e in zip(start, end, strict=True))
    return max(0.0, (busy - own) / total * ncpu)


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far (MiB; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --------------------------------------------------------------------------------------------------------
# workload
# --------------------------------------------------------------------------------------------------------
def spread_batch(scenario_path: str, bsz: int) -> tuple[core.Batch, core.State]:
    """B copies of the scenario, environment b started at step ``b H / B`` of the baseline's own run."""
    sc = nsf.load(scenario_path)
    one, st1 = batching.batch_from_scenarios([sc])
    lg = core.rollout(one, st1)
    horizon = lg.inputs.shape[0]
    batch, st = batching.batch_from_scenarios([sc] * bsz)
    ks = (np.arange(bsz) * horizon) // bsz
    st.k[:] = ks
    st.pos[:] = lg.pos[ks, 0]
    st.psi[:] = lg.psi[ks, 0]
    st.vel[:] = np.where((ks > 0)[:, None, None], lg.inputs[np.maximum(ks - 1, 0), 0], 0.0)
    return batch, st


class CoreRunner:
    """Steps a batch with the core; ``fused`` selects ``core.step`` over ``advance`` + ``evaluate``."""

    def __init__(self, batch: core.Batch, start: core.State, fused: bool):
        self.batch, self.start, self.fused = batch, start, fused
        self.a, self.b = start.copy(), start.copy()
        self.ev_a, self.ev_b = core.Evaluation.empty(batch), core.Evaluation.empty(batch)

    def reset(self) -> None:
        self.a.assign(slice(None), self.start)
        core.evaluate(self.a, self.batch, out=self.ev_a)

    def run(self, steps: int) -> None:
        batch = self.batch
        if self.fused:
            for _ in range(steps):
                core.step(self.a, self.ev_a.u_base, batch, out_state=self.b, out_eval=self.ev_b)
                self.a, self.b = self.b, self.a
                self.ev_a, self.ev_b = self.ev_b, self.ev_a
        else:
            ev = self.ev_a
            for _ in range(steps):
                core.advance(self.a, ev.u_base, batch, out=self.b)
                core.evaluate(self.b, batch, out=ev)
                self.a, self.b = self.b, self.a


class NumpyRunner:
    """Steps the same states with the benchmark-only numpy prototype."""

    def __init__(self, batch: core.Batch, start: core.State):
        from numpy_prototype import Prototype  # benchmarks/ is sys.path[0] when run as a script

        self.proto, self.start = Prototype.from_batch(batch), start

    def reset(self) -> None:
        s = self.start
        self.k, self.pos, self.psi = s.k.copy(), s.pos.copy(), s.psi.copy()
        self.u = self.proto.evaluate(self.k, self.pos, self.psi)["u_base"]

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.k, self.pos, self.psi, ev = self.proto.step(self.k, self.pos, self.psi, self.u)
            self.u = ev["u_base"]


def measure(runner, bsz: int, seconds: float, repeats: int) -> list[float]:
    """Env-steps per second of ``repeats`` timed repeats of about ``seconds / repeats`` s each."""
    runner.reset()
    runner.run(3)  # warm-up: JIT compilation and first touch
    # calibrate: how many steps fill a repeat
    runner.reset()
    n, dt = 1, 0.0
    while dt < 0.05:
        runner.reset()
        t0 = time.perf_counter()
        runner.run(n)
        dt = time.perf_counter() - t0
        n = n * 2 if dt < 0.05 else n
    steps = max(1, int(n / dt * seconds / repeats))
    rates = []
    for _ in range(repeats):
        elapsed, done = 0.0, 0
        while done < steps:
            seg = min(SEGMENT, steps - done)
            runner.reset()  # untimed
            t0 = time.perf_counter()
            runner.run(seg)
            elapsed += time.perf_counter() - t0
            done += seg
        rates.append(done * bsz / elapsed)
    return rates


def arrays_mib(batch: core.Batch, state: core.State) -> float:
    """Memory of what a stepping loop holds: the batch constants, two states and two evaluations (MiB)."""
    ev = core.Evaluation.empty(batch)
    total = sum(getattr(batch, f.name).nbytes for f in fields(batch) if f.name != "n")
    total += 2 * sum(getattr(state, f.name).nbytes for f in fields(state))
    total += 2 * sum(getattr(ev, f.name).nbytes for f in fields(ev))
    return total / 2**20


def check_fused(batch: core.Batch, start: core.State) -> bool:
    """``core.step`` gives the same bits as ``advance`` then ``evaluate``."""
    ev0 = core.evaluate(start, batch)
    s1 = core.advance(start, ev0.u_base, batch)
    e1 = core.evaluate(s1, batch)
    s2, e2 = core.step(start, ev0.u_base, batch)
    pairs = [(getattr(x, f.name), getattr(y, f.name)) for x, y in ((s1, s2), (e1, e2)) for f in fields(x)]
    return all(np.array_equal(u, v, equal_nan=u.dtype.kind == "f") for u, v in pairs)


# --------------------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------------------
VARIANTS = (  # key, label, fused, numba threads (None: the default)
    ("split", "advance + evaluate", False, None),
    ("fused", "core.step", True, None),
    ("fused_1t", "core.step, 1 thread", True, 1),
)


def print_table(head: list[str], rows: list[list[str]], title: str) -> None:
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:  # plain text
        print(title)
        widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
        print("  ".join(h.rjust(w) for h, w in zip(head, widths, strict=True)))
        for r in rows:
            print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
        return
    table = Table(title=title)
    for h in head:
        table.add_column(h, justify="right")
    for r in rows:
        table.add_row(*r)
    Console(width=max(120, sum(len(h) for h in head) + 3 * len(head))).print(table)


def results_data(args, mach: dict, results: list[dict], extra: dict) -> dict:
    """What the block of docs/benchmarks.md shows (``benchmarks/tables.py`` formats it): each point's rates as
    their median and best."""
    rows = [{"B": r["B"], **{k: stats(v) for k, v in r.items() if k != "B"}} for r in results]
    cmd = " ".join(["python", "benchmarks/core.py", *map(shlex.quote, sys.argv[1:])])
    return {"command": f".venv/bin/{cmd}", "date": extra["date"], "machine": mach, "scenario": args.scenario,
            "seconds": args.seconds, "repeats": args.repeats, "numpy": args.numpy, "rows": rows,
            "extra": {k: v for k, v in extra.items() if k != "date"}}  # fmt: skip


HEADING = "## Core (controller + integration)"
SKELETON = f"""# Benchmarks

{HEADING}

{{block}}

## Gymnasium env throughput

(to come)

## Training throughput

(to come)
"""


def write_section(path: Path, block: str) -> None:
    """Replace this script's block between its markers; never touch the rest of the file. Without the
    markers, the section goes first (after the title), as ``HEADING``."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(SKELETON.format(block=block))
        return
    text = path.read_text()
    pat = re.compile(re.escape(BEGIN.split(" (")[0]) + r".*?" + re.escape(END), re.S)
    if pat.search(text):
        text = pat.sub(lambda _: block, text, count=1)
    elif HEADING + "\n" in text:
        text = text.replace(HEADING + "\n", f"{HEADING}\n\n{block}\n", 1)
    else:
        first = text.find("\n## ")
        section = f"{HEADING}\n\n{block}\n\n"
        text = (
            text.rstrip("\n") + "\n\n" + section
            if first < 0
            else text[: first + 1] + section + text[first + 1 :]
        )
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch-sizes", default="1,64,1024,4096", help="comma-separated B values")
    ap.add_argument("--seconds", type=float, default=5.0, help="timed seconds per point and variant")
    ap.add_argument(
        "--repeats", type=int, default=10, help="timed repeats per point (the median is reported)"
    )
    ap.add_argument("--scenario", default="envs/paper_exp1.toml")
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: numba's default)")
    ap.add_argument("--numpy", action=argparse.BooleanOptionalAction, default=True,
                    help="also time the benchmark-only numpy prototype")  # fmt: skip
    ap.add_argument("--out", type=Path, default=None, help="markdown file whose core section is (re)written")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # for numpy_prototype
    sizes = [int(x) for x in args.batch_sizes.split(",") if x.strip()]
    if args.threads:
        numba.set_num_threads(args.threads)
    os.chdir(ROOT)

    load_before = load_average()
    ticks_start = cpu_ticks()
    t_warm = time.perf_counter()
    # warm-up at both code paths (serial below core.PARALLEL_MIN_BATCH, parallel above)
    for bsz in (1, max(core.PARALLEL_MIN_BATCH, 2)):
        batch, st = spread_batch(args.scenario, bsz)
        for fused in (False, True):
            r = CoreRunner(batch, st, fused)
            r.reset()
            r.run(2)
    t_warm = time.perf_counter() - t_warm
    layer = numba.threading_layer()
    default_threads = numba.get_num_threads()
    rss_base = peak_rss_mib()
    mach = machine()
    print(f"{mach['cpu']}; {mach['usable_cpus']} usable CPUs; numpy {mach['numpy']}, numba {mach['numba']} "
          f"({mach['numba_threads']} threads, {layer}); load average {load_before}")  # fmt: skip

    results = []
    starts = {}
    for bsz in sizes:
        batch, st = spread_batch(args.scenario, bsz)
        starts[bsz] = (batch, st)
        res = {"B": bsz}
        for key, label, fused, threads in VARIANTS:
            if threads is not None and (threads >= default_threads or bsz < core.PARALLEL_MIN_BATCH):
                continue  # the same as the default (serial below PARALLEL_MIN_BATCH)
            numba.set_num_threads(threads or default_threads)
            res[key] = measure(CoreRunner(batch, st, fused), bsz, args.seconds, args.repeats)
            numba.set_num_threads(default_threads)
            print(f"B={bsz:>6}: {label:<22} {np.median(res[key]):>12,.0f} env-steps/s (median)")
        if "fused_1t" not in res and default_threads > 1:
            res["fused_1t"] = res["fused"]  # serial path: one thread anyway
        results.append(res)
    rss_core = peak_rss_mib()
    batch, st = starts[sizes[-1]]
    fused_same = check_fused(batch, st)
    batch_mib = arrays_mib(batch, st)
    extra = {"layer": layer, "load_before": load_before, "rss_base": rss_base, "rss_core": rss_core,
             "fused_same": fused_same,
        "batch_mib": batch_mib, "warmup_s": t_warm, "date": time.strftime("%Y-%m-%d %H:%M")}  # fmt: skip
    if args.numpy:
        from numpy_prototype import check

        extra["proto_diff"] = check(batch, st, core.evaluate(st, batch))
        for res in results:
            b, s = starts[res["B"]]
            res["numpy"] = measure(NumpyRunner(b, s), res["B"], args.seconds, args.repeats)
            print(f"B={res['B']:>6}: numpy prototype {np.median(res['numpy']):>12,.0f} env-steps/s")
        extra["rss_numpy"] = peak_rss_mib()
    extra["load_after"] = load_average()
    extra["others"] = others_cpus(ticks_start, cpu_ticks())

    data = results_data(args, mach, results, extra)
    head, rows = core_rows(data)
    print_table(head, rows, "core: env-steps per second, median repeat (best)")
    print(core_target_line(data).replace("**", ""))
    print(core_others_line(extra["others"], mach["logical_cpus"]).replace("**", ""))
    print(f"fused step bit-identical to advance+evaluate: {fused_same}; peak RSS {peak_rss_mib():.0f} MiB; "
          f"load average after {extra['load_after']}")  # fmt: skip
    if args.out is not None:
        out = args.out if args.out.is_absolute() else ROOT / args.out
        write_section(out, block("core", data))
        print(f"wrote {out} and {save('core', data, out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
