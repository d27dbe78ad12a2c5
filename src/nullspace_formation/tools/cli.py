"""The ``nsf`` command.

``nsf reproduce {exp1,exp2,fig12,all} --out DIR``: the paper's experiments (see
:mod:`nullspace_formation.tools.reproduce`): a progress bar over the simulation steps, the figures and
``DIR/summary.json``, then a summary table. ``nsf compile`` compiles the kernels ahead of time; ``nsf cache``
shows and checks (``--repair``: repairs, ``--prune``: cleans) the kernel cache. Further subcommands (``score``, ``train``, ``distill``) register in
:func:`build_parser` the same way: a subparser with ``set_defaults(func=...)`` returning an exit code.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from .. import __version__


def _fmt_windows(wins) -> str:
    if not wins:
        return "none"
    return "\n".join(f"{a:g}-{b:g}" for a, b in wins)


def _fmt_vec(v, angle_last: int) -> str:
    """Lengths in m with 3 decimals, the last ``angle_last`` values (rad) shown in degrees."""
    parts = []
    for i, x in enumerate(v):
        if i >= len(v) - angle_last:
            parts.append(f"{math.degrees(x):.1f}°")
        else:
            parts.append(f"{x:.3f}")
    return " ".join(parts)


def summary_tables(summary: dict):
    """The two rich tables printed at the end of ``nsf reproduce``."""
    from rich.table import Table

    n_ang = len(summary["_meta"]["shape_variables"]) - len(
        [v for v in summary["_meta"]["shape_variables"] if v.startswith("rho")]
    )
    runs = [k for k in summary if not k.startswith("_")]
    t1 = Table(title="Collisions (events), their pairs, min clearance, closest pair, phi > 0 windows",
               title_justify="left")  # fmt: skip
    t1.add_column("run", no_wrap=True)
    for col in ("coll.", "pairs @ t (s)", "min clear. (m)", "closest @ t", "phi>0 (s)"):
        t1.add_column(col, overflow="fold")
    for k in runs:
        d = summary[k]
        pairs = "\n".join(f"{e['pair']} @ {e['t_start_s']:g}" for e in d["collision_events"]) or "-"
        ca = d["closest_approach"]
        t1.add_row(k, str(d["collisions"]), pairs, f"{d['min_clearance_m']:+.3f}",
                   f"{ca['pair']}\n@ {ca['t_s']:g} s", _fmt_windows(d["phi_windows_s"]))  # fmt: skip
    tr = summary["_meta"]["transient_s"]
    sv = " ".join(v.split(" ")[0] for v in summary["_meta"]["shape_variables"])
    t2 = Table(title=f"Errors: shape ({sv}) in m, m, deg; posture (x_c y_c theta) in m, m, deg; "
                     f"peak over t >= {tr:g} s, final signed, rms whole run", title_justify="left")  # fmt: skip
    t2.add_column("run", no_wrap=True)
    for col in ("peak shape", "peak posture", "final shape", "final posture", "rms shape", "rms posture"):
        t2.add_column(col, overflow="fold")
    for k in runs:
        d = summary[k]
        t2.add_row(
            k, _fmt_vec(d["peak_shape_error"], n_ang), _fmt_vec(d["peak_posture_error"], 1),
            _fmt_vec(d["final_shape_error"], n_ang), _fmt_vec(d["final_posture_error"], 1),
            _fmt_vec(d["rms_shape_error"], n_ang), _fmt_vec(d["rms_posture_error"], 1),
        )  # fmt: skip
    return t1, t2


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from .reproduce import TARGETS, reproduce

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"nsf reproduce: error: --out {out} exists and is not a directory", file=sys.stderr)
        return 2
    console = Console()
    err = Console(stderr=True)
    runs = ", ".join(TARGETS[args.target])
    err.print(f"[bold]nsf reproduce {args.target}[/]: {runs} -> {out}/")
    try:
        if args.no_progress:
            res = reproduce(args.target, out)
        else:
            columns = (
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
            )
            with Progress(*columns, console=err, transient=False) as bar:
                tasks: dict[str, int] = {}

                def progress(label: str, done: int, total: int) -> None:
                    if label not in tasks:
                        unit = "figure groups" if label == "figures" else "steps"
                        tasks[label] = bar.add_task(f"{label} ({unit})", total=total)
                    bar.update(tasks[label], completed=done)

                res = reproduce(args.target, out, progress=progress)
    except OSError as exc:
        print(f"nsf reproduce: error: cannot write to {out}: {exc}", file=sys.stderr)
        return 1
    for table in summary_tables(res.summary):
        console.print(table)
    console.print(f"wrote {res.summary_path} and {len(res.figures)} figures to {out}/ "
                  f"(simulation {res.summary['_meta']['simulation_s']:.2f} s)")  # fmt: skip
    return 0


def _cmd_score(args: argparse.Namespace) -> int:
    # a policy of SB3 runs torch between the simulator's steps: with OpenMP's default policy its idle workers
    # spin on the cores the step needs (a choice policy's act took 307 us per env-step so on realistic, 12 us
    # with PASSIVE). Set before torch loads; a value the user set wins
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from ..scenarios.scenario import ScenarioError
    from .scoring import score

    try:
        score(args.policy, args.suite, episodes=args.episodes, seeds=args.seeds, out=args.out,
              show=not args.quiet, against=args.against)  # fmt: skip
    except (ScenarioError, ValueError, TypeError, FileNotFoundError) as exc:
        print(f"nsf score: error: {exc}", file=sys.stderr)
        return 2
    if args.out:
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    # as train.py: idle OpenMP workers of torch sleep (set before torch loads; a value the user set wins)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from .training import config_from_args, run_command

    try:
        cfg = config_from_args(args)
    except (ValueError, TypeError, FileNotFoundError) as exc:  # a ScenarioError is a ValueError
        print(f"nsf train: error: {exc}", file=sys.stderr)
        return 2
    return run_command(cfg, args, "nsf train")


def _cmd_distill(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as train.py, before torch loads
    from .distill import config_from_args, distill

    try:
        distill(config_from_args(args), progress=not args.no_progress)
    except (ValueError, TypeError, FileNotFoundError) as exc:  # a ScenarioError is a ValueError
        print(f"nsf distill: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _compile_paths(paths, force: bool) -> None:
    """Compile (or load) the kernels of ``paths`` into the kernel cache, with progress on stderr; ``force``:
    also where the markers say they are compiled (damaged files are set aside and compiled again)."""
    import time

    from ..rl.task import FormationTask
    from ..rl.warmup import describe, ensure_path_compiled, warm_up, write_marker
    from ..sim import runtime

    # the host's own kernels: the prebuilt ones (for any CPU of the platform) are not loaded
    runtime.use_prebuilt(False)
    for path in paths:
        t0 = time.perf_counter()
        if force:  # what the cache has is loaded, the rest compiled
            print(f"compiling {describe(path)} ...", file=sys.stderr, flush=True)
            with runtime.compile_lock(describe(path)):
                runtime.repair()
                before = dict(runtime.SOURCES)
                warm_up(path, FormationTask)
                write_marker(runtime.marker(path), time.perf_counter() - t0, before)
            done = True
        else:
            done = ensure_path_compiled(path, FormationTask,
                                        progress=lambda m: print(m + " ...", file=sys.stderr, flush=True))
        state = f"ready in {time.perf_counter() - t0:.1f} s" if done else "already compiled"
        print(f"  {path}: {state}", file=sys.stderr, flush=True)


def _cmd_compile(args: argparse.Namespace) -> int:
    from ..rl.warmup import PATHS
    from ..sim import runtime

    print(f"nsf compile: kernel cache {runtime.where_message()}", file=sys.stderr, flush=True)
    _compile_paths(list(PATHS) if args.path == "all" else [args.path], args.force)
    return 0


def _cmd_cache(args: argparse.Namespace) -> int:
    from ..sim import runtime

    if args.prune:
        try:
            gone = runtime.prune(keep=args.keep)
        except ValueError as exc:
            print(f"nsf cache: error: {exc}", file=sys.stderr)
            return 2
        for d in gone:
            print(f"deleted {d}")
        print(f"deleted {len(gone)} kernel directories of other versions")
        return 0
    if args.repair:
        return _repair_cache()
    cur = runtime.cache_root() / f"{runtime.KERNELS_PREFIX}{runtime.source_hash()}"
    print(f"cache root: {runtime.cache_root()}  (NSF_CACHE_DIR overrides it)")
    print(f"this version: {cur.name}")
    kd = runtime.kernel_dir()
    if kd.kind != "persistent":
        print(f"this process caches in {runtime.where_message(kd)}")
    dirs = runtime.kernel_dirs()
    if kd.kind != "persistent" and kd.path.is_dir():
        dirs = [kd.path, *dirs]
    if not dirs:
        print("no kernel directories yet (the first use compiles; `nsf compile` does it ahead of time)")
    damaged = []
    for d in dirs:
        marks = ", ".join(sorted(m.stem for m in d.glob("*.compiled"))) or "-"
        mine = "  <- this version" if d in (cur, kd.path) else ""
        print(f"  {d.name}  {runtime.dir_size(d) / 2**20:7.1f} MiB  compiled: {marks}{mine}")
        if d in (cur, kd.path):
            bad = runtime.check(d)
            aside = sorted(d.rglob("*.damaged"))
            for b in bad:
                print(f"    DAMAGED {b.path.relative_to(d)} ({b.kernel}): {b.reason}")
            if aside:
                print(f"    {len(aside)} damaged files set aside earlier (*.damaged); `nsf cache --repair` deletes them")
            damaged += bad
    if damaged:
        print(f"{len(damaged)} damaged cache files: `nsf cache --repair` sets them aside and compiles them again")
        return 1
    return 0


def _repair_cache() -> int:
    """Set the current kernel directory's damaged files aside, compile again the paths it had compiled, and
    delete the files set aside (now or earlier)."""
    from ..sim import runtime

    kd = runtime.kernel_dir()
    print(f"nsf cache --repair: kernel cache {runtime.where_message(kd)}", file=sys.stderr, flush=True)
    paths = sorted(m.stem for m in kd.path.glob("*.compiled") if m.stem in ("single", "vector"))
    with runtime.compile_lock("a repair of the kernel cache"):
        bad = runtime.repair(kd.path)
    for b in bad:
        print(f"set aside {b.path} ({b.kernel}): {b.reason}")
    if bad and paths:
        _compile_paths(paths, force=False)
    gone = 0
    for f in kd.path.rglob("*.damaged"):
        with contextlib.suppress(OSError):
            f.unlink()
            gone += 1
    print(f"{len(bad)} damaged cache files set aside" + (f", {', '.join(paths)} compiled again" if bad and paths else "")
          + f"; {gone} damaged files deleted")  # fmt: skip
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nsf", description="NullSpaceFormation: the paper's experiments, scoring and training.",
    )  # fmt: skip
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    rp = sub.add_parser(
        "reproduce", help="run the paper's experiments; write figures and summary.json",
        description="Run the paper's Experiments 1 and 2 and the Fig. 12 ablation under the analytical "
                    "baseline; write the figures (PNG) and DIR/summary.json, then print a summary table.",
    )  # fmt: skip
    rp.add_argument("target", choices=("exp1", "exp2", "fig12", "all"), help="which experiment(s)")
    rp.add_argument("--out", metavar="DIR", default="runs/reproduction",
                    help="output directory (default: runs/reproduction)")  # fmt: skip
    rp.add_argument("--no-progress", action="store_true", help="no progress bar")
    rp.set_defaults(func=_cmd_reproduce)
    sp = sub.add_parser(
        "score", help="score a policy against the analytical baseline on a seeded suite",
        description="Run a policy and the analytical baseline on the same seeded episodes of a suite "
                    "(envs/suites/NAME.toml) and print, per metric, both means, the paired difference with a "
                    "95%% bootstrap CI and a verdict. See docs/scoring.md.",
    )  # fmt: skip
    sp.add_argument("--policy", required=True, help="baseline, baseline_plus (controller fields as "
                    "baseline:obstacle_track=10), zero, random, planner (privileged MPPI; options as "
                    "planner:samples=16,horizon=15,..., see docs/scoring.md), PATH.zip (saved by train.py) or "
                    "PATH.npz (a choice policy saved by research/choice_student.py); PATH.zip:search=M or "
                    "PATH.npz:search=M: a choice policy searching its M best-ranked candidates with a model")
    sp.add_argument("--against", default="baseline", help="the policy compared with (any --policy value; "
                    "default baseline: the paper's controller)")
    sp.add_argument("--suite", required=True, help="paper, standard, realistic, large, or a suite TOML path")
    sp.add_argument("--episodes", type=int, default=None, help="episodes per suite entry (default: the suite's)")
    sp.add_argument("--seeds", default=None, metavar="START:COUNT",
                    help="scoring seeds (default 1000000:EPISODES; training and validation use lower seeds)")  # fmt: skip
    sp.add_argument("--out", metavar="FILE.json", default=None, help="write per-episode rows and the summary")
    sp.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    sp.set_defaults(func=_cmd_score)
    cp = sub.add_parser(
        "compile", help="compile the kernels into the kernel cache ahead of time",
        description="Compile (or load from the cache) every kernel that the single env and the large vector "
                    "env need, into the kernel cache (`nsf cache` shows where), under its file lock: run it "
                    "once after installing, e.g. in a container image or before starting many workers.",
    )  # fmt: skip
    cp.add_argument("path", nargs="?", default="all", choices=("all", "single", "vector"),
                    help="which kernels: the single env, the large vector env, or both (default)")  # fmt: skip
    cp.add_argument("--force", action="store_true", help="run even if the cache says they are compiled "
                    "(damaged cache files are set aside and compiled again)")  # fmt: skip
    cp.set_defaults(func=_cmd_compile)
    cap = sub.add_parser(
        "cache", help="show and check the kernel cache; --repair, --prune",
        description="Show the kernel cache directories (one per version of the package's sources) and their "
                    "sizes, and check the current one's files (exit 1 if some are damaged). The root is "
                    "$NSF_CACHE_DIR, else $NUMBA_CACHE_DIR/nullspace_formation, else the platform's user cache "
                    "directory.",
    )  # fmt: skip
    cap.add_argument("--prune", action="store_true", help="delete the directories of other source versions")
    cap.add_argument("--repair", action="store_true",
                     help="set the current version's damaged files aside and compile them again")  # fmt: skip
    cap.add_argument("--keep", type=int, default=1, metavar="N",
                     help="with --prune: keep this version's and the N-1 most recent others (default 1)")  # fmt: skip
    cap.set_defaults(func=_cmd_cache)
    from .training import add_arguments

    tp = sub.add_parser("train", help="train a policy, the choice recipe by default (same as train.py)",
                        description="train.py's recipes on the SB3 adapter: by default a choice policy from the "
                                    "observed planner, then MaskablePPO (see train.py --help).")  # fmt: skip
    add_arguments(tp)
    tp.set_defaults(func=_cmd_train)
    from .distill import add_arguments as add_distill_arguments

    dp = sub.add_parser("distill", help="imitate the privileged planner: behaviour cloning with DAgger",
                        description="A residual SB3 policy fitted to the planner's actions on training episodes, "
                                    "then on the states it visits itself (DAgger); see docs/training.md.")  # fmt: skip
    add_distill_arguments(dp)
    dp.set_defaults(func=_cmd_distill)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nsf`` console script; returns the exit code (argparse exits 2 on bad usage)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        print("\nnsf: error: a command is required (e.g. `nsf reproduce all --out runs/reproduction`)",
              file=sys.stderr)  # fmt: skip
        return 2
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
